"""Scoring a closed-loop flight against the truth, independently of what the loop believed.

Measured on the vehicle's *true* states (every integration step) against the world as given:

* **collisions**: the risk-map cells the vehicle entered that are truly occupied — any
  obstacle volume in the cell, or more than half of it under the terrain
  (:meth:`uavnav.sim.world.World.occupancy`, the truth's occupancy of the same grid);
* **clearance**: the smallest Euclidean distance from the flown positions to the true
  obstacle solids (boxes and cylinders, exact), and the lowest height above the true terrain;
* **path quality**: the flown length against the *shortest safe path with full knowledge*:
  the same tactical solver and objective (:func:`uavnav.tactical.legs.plan_legs`) and the
  same trajectory smoothing on the true occupancy (R = 1 in occupied cells, 0 elsewhere)
  inflated by the same safety margin, from the same start to the same goal;
* **detection**: per obstacle near the flight, the first time one of its truly occupied
  cells crossed the risk threshold in the loop's map, against the time the vehicle passed it
  (closest approach), and the fraction of its cells above the threshold by then;
* **straight route**: whether flying the strategic route blindly would have entered a truly
  occupied cell (what the loop was for).
"""

from __future__ import annotations

import numpy as np

from uavnav.errors import NoPathError
from uavnav.grid import GridSpec
from uavnav.loop.planning import inflate, smooth_geometry
from uavnav.sim.world import Box, World
from uavnav.tactical.legs import make_legs, plan_legs
from uavnav.tactical.objectives import PlanContext, cost_fields
from uavnav.tactical.trajectory import SafetyMap


def true_occupied(world: World, spec: GridSpec) -> tuple[np.ndarray, np.ndarray]:
    """(occupied, standing): (nz, ny, nx) bool of truly occupied cells, and of the cells more than
    half inside an obstacle and wholly above the terrain (what the camera can see of it)."""
    terr, obst = world.occupancy(spec)
    return (obst > 0) | (terr > 0.5), (obst > 0.5) & (terr == 0)


def distance_to_obstacle(o, p: np.ndarray) -> np.ndarray:
    """Euclidean distance (n,) m from points ``p`` (n, 3) map frame to the solid ``o`` (0 inside)."""
    p = np.asarray(p, float)
    dz = np.maximum(np.maximum(o.z_base - p[:, 2], p[:, 2] - o.z_top), 0.0)
    dx, dy = p[:, 0] - o.cx, p[:, 1] - o.cy
    if isinstance(o, Box):
        c, s = np.cos(o.yaw), np.sin(o.yaw)
        u, v = c * dx + s * dy, -s * dx + c * dy
        dh = np.hypot(np.maximum(np.abs(u) - o.hx, 0.0), np.maximum(np.abs(v) - o.hy, 0.0))
    else:
        dh = np.maximum(np.hypot(dx, dy) - o.r, 0.0)
    return np.hypot(dh, dz)


def cells_entered(spec: GridSpec, xyz: np.ndarray) -> np.ndarray:
    """Distinct cells (m, 3) (k, i, j) inside the grid that the points (n, 3) lie in, in order."""
    kij = spec.world_to_index(xyz)
    kij = kij[spec.contains_index(kij)]
    if not len(kij):
        return kij
    keep = np.concatenate([[True], np.any(np.diff(kij, axis=0) != 0, axis=1)])
    return kij[keep]


def densify(xyz: np.ndarray, step: float) -> np.ndarray:
    """The polyline (n, 3) resampled every ``step`` m or finer (vertices kept)."""
    out = [xyz[:1]]
    for a, b in zip(xyz[:-1], xyz[1:], strict=True):
        n = max(int(np.ceil(np.linalg.norm(b - a) / step)), 1)
        out.append(a + np.outer(np.arange(1, n + 1) / n, b - a))
    return np.concatenate(out)


def reference_path(
    occupied: np.ndarray,
    spec: GridSpec,
    ground: np.ndarray,
    waypoints: np.ndarray,
    objective_for_leg,
    config,
    margin: int,
) -> dict:
    """Shortest safe path with full knowledge: the loop's solver and smoothing on the true occupancy.

    Returns {"length_m", "discrete_length_m", "path" (n, 3) or None, "note"}.
    """
    risk = inflate(occupied.astype(np.float64), margin)
    ctx = PlanContext(risk, spec, ground)
    legs = make_legs(spec, waypoints)
    try:
        plans = plan_legs(ctx, legs, objective_for_leg, alpha=config.discount, slip=config.slip)
    except NoPathError as exc:
        return {"length_m": None, "discrete_length_m": None, "path": None, "note": str(exc)}
    geom, disc = [], 0.0
    for p in plans:
        pts = spec.index_to_world(p.cells)
        disc += float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
        f = cost_fields(objective_for_leg(p.leg), ctx)
        sm = SafetyMap(risk, spec, config.risk_threshold, ground, f.node, f.rate)
        geom.append(smooth_geometry(pts, sm, config))
    path = np.concatenate(geom)
    return {
        "length_m": float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))),
        "discrete_length_m": disc,
        "path": path,
        "note": "",
    }


def detection_table(
    world: World,
    spec: GridSpec,
    standing: np.ndarray,
    first_above: np.ndarray,
    flown_t: np.ndarray,
    flown_xyz: np.ndarray,
    near: float = 30.0,
) -> list[dict]:
    """Per obstacle within ``near`` m of the flight: detection time vs passing time (module docstring).

    Only the obstacle's ``standing`` cells (more than half its volume, above the terrain) at the
    altitudes flown +- ``near`` count.
    """
    out = []
    zc = spec.z_centers()
    zlo, zhi = flown_xyz[:, 2].min() - near, flown_xyz[:, 2].max() + near
    xs, ys = spec.x_centers(), spec.y_centers()
    for n, o in enumerate(world.obstacles):
        d = distance_to_obstacle(o, flown_xyz)
        i_pass = int(np.argmin(d))
        if d[i_pass] > near:
            continue
        rad = o.footprint_radius() + spec.cell
        inside_xy = np.hypot(xs[None, :] - o.cx, ys[:, None] - o.cy) <= rad
        mask = standing & inside_xy[None] & ((zc >= zlo) & (zc <= zhi))[:, None, None]
        if not mask.any():
            continue
        t_cells = first_above[mask]
        t_pass = float(flown_t[i_pass])
        t_det = float(t_cells.min()) if np.isfinite(t_cells).any() else None
        out.append(
            {
                "obstacle": n,
                "kind": o.kind,
                "closest_m": round(float(d[i_pass]), 2),
                "cells": int(mask.sum()),
                "t_detected_s": None if t_det is None else round(t_det, 2),
                "t_passed_s": round(t_pass, 2),
                "lead_s": None if t_det is None else round(t_pass - t_det, 2),
                "detected_by_pass": round(float(np.mean(t_cells <= t_pass)), 3),
            }
        )
    return out


def score(run, occupied: np.ndarray, standing: np.ndarray) -> dict:
    """The figures of the module docstring for a :class:`uavnav.loop.run.LoopRun`."""
    spec = run.planner.spec
    world = run.world.world
    xyz, t = run.flown.positions, run.flown.t
    entered = cells_entered(spec, xyz)
    hits = entered[occupied[tuple(entered.T)]] if len(entered) else entered
    clear = min((float(distance_to_obstacle(o, xyz).min()) for o in world.obstacles), default=np.inf)
    hag = float(np.min(xyz[:, 2] - world.terrain.height(xyz[:, 0], xyz[:, 1])))
    route = run.world.route.xyz
    straight = cells_entered(spec, densify(route, 0.25 * spec.cell))
    straight_hits = int(occupied[tuple(straight.T)].sum()) if len(straight) else 0
    cfg = run.planner.config
    ref = reference_path(
        occupied,
        spec,
        run.ground,
        np.vstack([xyz[0], route[1:]]),
        run.planner.objective,
        cfg,
        run.config.margin_cells,
    )
    flown_len = run.flown.length()
    lat = np.array([p.latency_s for p in run.plans])
    onboard = np.array([f.seconds["onboard"] for f in run.frames])
    total = np.array([sum(v for k, v in f.seconds.items() if k != "onboard") for f in run.frames])
    goal_err = float(np.linalg.norm(xyz[-1] - run.planner.goal))
    return {
        "outcome": run.outcome,
        "flight_time_s": round(float(t[-1]), 2),
        "goal_error_m": round(goal_err, 2),
        "collisions": {
            "occupied_cells_entered": int(len(hits)),
            "cells": [[int(v) for v in c] for c in hits[:20]],
            "min_clearance_m": None if not np.isfinite(clear) else round(clear, 2),
            "min_clearance_cells": None if not np.isfinite(clear) else round(clear / spec.cell, 2),
            "min_height_above_ground_m": round(hag, 2),
            "straight_route_occupied_cells": straight_hits,
        },
        "path": {
            "flown_length_m": round(flown_len, 2),
            "reference_length_m": _r(ref["length_m"]),
            "reference_discrete_length_m": _r(ref["discrete_length_m"]),
            "ratio": None if not ref["length_m"] else round(flown_len / ref["length_m"], 4),
            "reference_note": ref["note"],
        },
        "replans": {
            "count": len(run.plans),
            "changed": int(sum(p.event.changed for p in run.plans)),
            "by_trigger": {k: sum(p.trigger == k for p in run.plans) for k in ("start", "map", "timer")},
            "no_path": int(sum(p.path is None for p in run.plans)),
            "latency_median_ms": _ms(np.median(lat)) if lat.size else None,
            "latency_p95_ms": _ms(np.percentile(lat, 95)) if lat.size else None,
            "latency_max_ms": _ms(lat.max()) if lat.size else None,
        },
        "timing": {
            "frames": len(run.frames),
            "skipped_frames": run.skipped,
            "camera_period_ms": _ms(1 / run.rate),
            "onboard_median_ms": _ms(np.median(onboard)),
            "onboard_p95_ms": _ms(np.percentile(onboard, 95)),
            "per_frame_ms": {
                k: _ms(np.mean([f.seconds[k] for f in run.frames]))
                for k in ("render", "depth", "map", "plan")
            },
            "onboard_frames_per_s": round(len(onboard) / max(onboard.sum(), 1e-9), 2),
            "loop_frames_per_s": round(len(total) / max(run.wall_seconds, 1e-9), 2),
            "realtime_factor": round(float(t[-1]) / max(run.wall_seconds, 1e-9), 3),
            "onboard_realtime_factor": round(float(t[-1]) / max(onboard.sum(), 1e-9), 3),
            "wall_s": round(run.wall_seconds, 2),
        },
        "detection": detection_table(world, spec, standing, run.first_above, t, xyz),
        "reference_path": ref["path"],
    }


def _r(v):
    return None if v is None else round(float(v), 2)


def _ms(v) -> float:
    return round(1e3 * float(v), 2)
