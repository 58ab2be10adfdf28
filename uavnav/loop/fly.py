"""``fly()``: the closed loop as one call — world + route in, flight, map, score and files out.

Writes, in ``outdir``, all in one :class:`~uavnav.fileio.OutputSet` (together or not at all):

* ``flight.mcap`` — the flight log in the format ``uavnav simulate`` writes
  (:func:`uavnav.sim.logwriter.write_ros2_log`: the processed camera frames, CameraInfo,
  GPS and IMU simulated along the *flown* states, the odometry the loop used, /tf_static,
  /odom/origin) plus ``/plan/path`` (``nav_msgs/msg/Path``, frame ``odom`` = ENU): the
  planned path of every replan at its time; ``build-riskmap`` and Foxglove read it;
* ``riskmap.tif`` (+ ``riskmap_prior.tif``, ``riskmap_ground.tif``, ``riskmap.mcap``): the
  map at the end, by the risk-map sink of ``build-riskmap``;
* ``fly.json`` — the score (:mod:`uavnav.loop.score`), the settings, and per replan its
  time, trigger, latency and outcome;
* ``--png`` — plan and side views (:mod:`uavnav.loop.figure`).
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from uavnav.errors import InputError
from uavnav.fileio import OutputSet, atomic_open
from uavnav.geo import crs_to_lonlat, crs_to_string, lonlat_to_crs
from uavnav.io.dem import write_dem
from uavnav.io.route import Route, read_route
from uavnav.loop.config import FlyConfig
from uavnav.loop.run import EPOCH_S, LoopRun, run_loop
from uavnav.loop.score import score, true_occupied
from uavnav.riskmap.setup import RiskMapConfig, build_riskmap_sink
from uavnav.sim.flight import EnuRotations, SensorNoise, simulate_sensors
from uavnav.sim.logwriter import LogInputs, write_ros2_log
from uavnav.sim.obstacle_scenarios import FlightWorld
from uavnav.sim.truth import Truth

TOPIC_PLAN = "/plan/path"


def world_from_truth(truth_path, route_path) -> FlightWorld:
    """The world of a ``*.truth.npz`` (terrain, obstacles, camera, noise) and a ``route.geojson``."""
    truth = Truth.load(truth_path)
    route = read_route(route_path)
    if len(route.xy) < 2:
        raise InputError(f"{route_path}: the route needs at least two waypoints")
    crs = crs_to_string(truth.world.crs)
    if crs_to_string(route.crs) != crs:
        lon, lat = crs_to_lonlat(route.crs, route.xy[:, 0], route.xy[:, 1])
        route = Route(
            crs,
            np.column_stack(lonlat_to_crs(crs, lon, lat)),
            route.alt_amsl,
            None,
            route.waypoint_props,
            route.props,
        )
    hf = truth.world.terrain
    if not np.all(hf.contains(route.xy[:, 0], route.xy[:, 1])):
        raise InputError(f"{route_path}: the route leaves the world of {truth_path}")
    known = {f.name for f in dataclasses.fields(SensorNoise)}
    noise = SensorNoise(**{k: float(v) for k, v in truth.noise.items() if k in known})
    agl = float(route.props.get("agl_m", truth.noise.get("agl", 25.0)))
    return FlightWorld(
        name=Path(truth_path).name.removesuffix(".truth.npz"),
        world=truth.world,
        route=route,
        origin=truth.origin,
        camera=truth.camera,
        T_base_cam=truth.T_base_cam,
        rate=float(truth.noise.get("camera_rate", 10.0)),
        noise=noise,
        agl=agl,
        description=f"world {truth_path}, route {route_path}",
        scene_params=truth.scene_params,
    )


def _sensors(run: LoopRun):
    """GPS and IMU along the flown states; the odometry the loop used (same error draws)."""
    fw, flown, odom = run.world, run.flown, run.odometry
    enu_rot = EnuRotations(fw.origin, flown)
    sens = simulate_sensors(
        flown, fw.origin, fw.noise, np.random.default_rng([run.config.seed, 3]), enu_rot
    ).until(flown.duration)
    k = np.minimum(np.round(sens.odom_t * odom.rate).astype(int), len(odom.err_pos) - 1)
    r_true = enu_rot(sens.odom_t) * flown.rotation(sens.odom_t)
    pos = fw.origin.map_to_enu(flown.position(sens.odom_t)) + odom.err_pos[k]
    quat = (Rotation.from_euler("ZYX", odom.err_att[k]) * r_true).as_quat()
    return dataclasses.replace(sens, odom_pos=pos, odom_quat=quat, odom_err_pos=odom.err_pos[k])


def _plan_messages(run: LoopRun) -> list:
    out = []
    for p in run.plans:
        if p.path is None:
            continue
        pts = p.path[:: max(1, len(p.path) // 400)]
        enu = run.world.origin.map_to_enu(pts)
        ns = int(round((EPOCH_S + p.t) * 1e9))
        stamp = {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}
        poses = [
            {
                "header": {"stamp": stamp, "frame_id": "odom"},
                "pose": {
                    "position": {"x": float(e[0]), "y": float(e[1]), "z": float(e[2])},
                    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                },
            }
            for e in enu
        ]
        out.append(
            (
                ns,
                TOPIC_PLAN,
                "nav_msgs/msg/Path",
                {"header": {"stamp": stamp, "frame_id": "odom"}, "poses": poses},
            )
        )
    return out


def write_flight_log(path, run: LoopRun) -> None:
    """``flight.mcap``: the loop's frames and sensors in ``uavnav simulate``'s format, plus /plan/path."""
    fw = run.world
    inp = LogInputs(
        epoch_ns=EPOCH_S * 1_000_000_000,
        camera_t=np.array([f.t for f in run.frames]),
        images=np.stack([f.image for f in run.frames]),
        camera=fw.camera,
        T_base_cam=fw.T_base_cam,
        sensors=_sensors(run),
        origin=fw.origin,
    )
    meta = {
        "source": "uavnav fly (closed loop)",
        "crs": crs_to_string(fw.world.crs),
        "geoid_offset_m": fw.origin.geoid_offset,
        "agl_m": fw.agl,
        "world": fw.name,
        "noise": json.dumps(fw.noise.as_dict(), sort_keys=True),
        "plan_topic": TOPIC_PLAN,
    }
    write_ros2_log(path, inp, metadata=meta, extra=_plan_messages(run))


def _record(run: LoopRun, sc: dict) -> dict:
    fw = run.world
    doc = {k: v for k, v in sc.items() if k != "reference_path"}
    doc["world"] = {
        "name": fw.name,
        "seed": fw.seed,
        "description": fw.description,
        "crs": crs_to_string(fw.world.crs),
        "obstacles": len(fw.world.obstacles),
        "agl_m": fw.agl,
        "camera_rate_hz": run.rate,
        "image": [fw.camera.width, fw.camera.height],
    }
    doc["settings"] = {k: v for k, v in dataclasses.asdict(run.config).items()}
    doc["motion_sigma_m_rad"] = list(run.motion_sigma)
    doc["grid"] = dataclasses.asdict(run.planner.spec)
    doc["replan_events"] = [
        {
            "t": round(p.t, 3),
            "trigger": p.trigger,
            "latency_ms": round(1e3 * p.latency_s, 2),
            "warm": p.event.warm,
            "changed": p.event.changed,
            "sweeps": p.event.sweeps,
            "updates": p.event.updates,
            "leg": p.event.leg,
            "cost": None if not np.isfinite(p.event.cost) else round(p.event.cost, 2),
            "note": p.event.note,
        }
        for p in run.plans
    ]
    return doc


@dataclasses.dataclass
class FlyResult:
    """What :func:`fly` did: the run, its score (``fly.json``'s content) and the files written."""

    run: LoopRun
    score: dict
    files: list[Path]

    def lines(self) -> list[str]:
        """The one-screen summary."""
        s, fw = self.score, self.run.world
        c, p, r, tm = s["collisions"], s["path"], s["replans"], s["timing"]
        ratio = "n/a" if p["ratio"] is None else f"{p['ratio']:.3f}"
        out = [
            f"{fw.name}: {fw.description}; {len(fw.world.obstacles)} obstacles",
            f"outcome: {s['outcome']} after {s['flight_time_s']:.1f} s, "
            f"{s['goal_error_m']:.1f} m from the goal",
            f"collisions: {c['occupied_cells_entered']} truly occupied cells entered; min clearance to "
            f"obstacles {c['min_clearance_m']} m ({c['min_clearance_cells']} cells), min height above "
            f"ground {c['min_height_above_ground_m']:.1f} m; the straight route enters "
            f"{c['straight_route_occupied_cells']} occupied cells",
            f"path: flown {p['flown_length_m']:.1f} m, shortest safe path with full knowledge "
            f"{p['reference_length_m']} m: ratio {ratio}",
            f"replans: {r['count']} ({r['by_trigger']['map']} on the map, {r['by_trigger']['timer']} on the "
            f"timer, {r['changed']} changed the plan, {r['no_path']} without a path); latency median "
            f"{r['latency_median_ms']} ms, 95th percentile {r['latency_p95_ms']} ms",
            f"frames: {tm['frames']} ({tm['skipped_frames']} skipped); on board {tm['onboard_median_ms']} ms "
            f"median / {tm['onboard_p95_ms']} ms p95 per frame vs the camera period "
            f"{tm['camera_period_ms']} ms "
            f"(x{tm['onboard_realtime_factor']} real time); whole loop {tm['loop_frames_per_s']} frames/s "
            f"(x{tm['realtime_factor']} real time, rendering {tm['per_frame_ms']['render']} ms/frame)",
        ]
        for d in s["detection"]:
            when = (
                "never above the threshold"
                if d["t_detected_s"] is None
                else (f"first above the threshold at {d['t_detected_s']:.1f} s, {d['lead_s']:.1f} s before")
            )
            out.append(
                f"  obstacle {d['obstacle']} ({d['kind']}, closest {d['closest_m']:.1f} m): {when} "
                f"passing it at {d['t_passed_s']:.1f} s; {100 * d['detected_by_pass']:.0f}% of its "
                f"{d['cells']} cells by then"
            )
        out += [f"wrote {f}" for f in self.files]
        return out


def fly(
    fw: FlightWorld,
    config: FlyConfig | None = None,
    outdir=".",
    *,
    png=None,
    inputs=(),
    on_frame: Callable[[float], None] | None = None,
) -> FlyResult:
    """Fly ``fw``'s route in closed loop and write the outputs of the module docstring into ``outdir``.

    ``inputs``: the files the world came from (no output may overwrite them). Raises
    InputError / ConfigError / NoPathError from the stages (a route outside the map, ...).
    """
    config = config or FlyConfig()
    out = Path(outdir)
    rcfg = RiskMapConfig(
        cell=config.cell, corridor=config.corridor, z_margin=config.z_margin, snapshot_every=1.0
    )
    files = [out / "flight.mcap", out / "riskmap.tif", out / "fly.json"] + ([Path(png)] if png else [])
    with tempfile.TemporaryDirectory(prefix="uavnav-fly-") as tmp:
        dem = Path(tmp) / "dem.tif"  # the world's terrain: the DEM the map's prior is built from
        write_dem(dem, fw.world.terrain)
        with OutputSet(inputs=list(inputs)):
            sink = build_riskmap_sink(
                rcfg, route=fw.route, dem_path=str(dem), crs=crs_to_string(fw.world.crs), outdir=out
            )
            with sink:
                run = run_loop(fw, config, sink, on_frame)
            occupied, obst = true_occupied(fw.world, sink.spec)
            sc = score(run, occupied, obst)
            write_flight_log(out / "flight.mcap", run)
            with atomic_open(out / "fly.json", "w") as fh:
                json.dump(_record(run, sc), fh, indent=1)
            if png:
                from uavnav.loop.figure import plot_flight

                plot_flight(png, run, occupied, sc)
    return FlyResult(run, sc, files)
