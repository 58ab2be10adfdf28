"""``uavnav plan-local``: the tactical planner (risk map + route -> local path and trajectory)."""

from __future__ import annotations

import contextlib
import csv
import json
import time

import click

from uavnav.errors import InputError

from .options import echo, handle_errors, output_opt, png_opt


def _start(text: str | None):
    if text is None:
        return None
    try:
        v = tuple(float(a) for a in text.split(","))
    except ValueError:
        raise InputError(f"--start must be X,Y,Z (map frame, m) or LON,LAT (degrees), got {text!r}") from None
    if len(v) not in (2, 3):
        raise InputError(f"--start must be X,Y,Z (map frame, m) or LON,LAT (degrees), got {text!r}")
    return v


def _positive(name, value, allow_zero=True):
    import math

    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        raise InputError(f"--{name} must be {'>= 0' if allow_zero else '> 0'}, got {value}")


@click.command("plan-local")
@click.argument("riskmap_path", metavar="RISKMAP", type=click.Path(dir_okay=False))
@click.option("--route", "route_path", required=True, type=click.Path(dir_okay=False),
              help="route.geojson from plan-global (waypoints with x, y in the planning CRS and "
                   "alt_amsl_m).")
@output_opt
@click.option("--csv", "csv_path", type=click.Path(dir_okay=False), default=None,
              help="Also write the timed trajectory: t (s), x, y (m, planning CRS), z (m AMSL), "
                   "lat, lon (deg WGS 84), alt (m AMSL), speed (m/s).")
@click.option("--qgc-plan", type=click.Path(dir_okay=False), default=None,
              help="Also write a QGroundControl .plan of the trajectory's vertices (AMSL, absolute).")
@png_opt
@click.option("--start", default=None, metavar="X,Y,Z | LON,LAT",
              help="Start instead of the first waypoint: map-frame X,Y,Z (m, planning CRS, m AMSL) "
                   "or WGS 84 LON,LAT (degrees; altitude of the first waypoint).")
@click.option("--risk-threshold", type=float, default=0.8, show_default=True,
              help="Cells with occupancy probability R above this are never entered.")
@click.option("--agl", type=float, default=None,
              help="Preferred height above ground, m (default: the route's agl_m, else 40).")
@click.option("--cost-form", type=click.Choice(["metre", "cell"]), default="metre", show_default=True,
              help="How the per-cell terms (risk, altitude, gain, leg distance) are charged: per metre "
                   "flown (line integral, no bias between straight and diagonal moves) or once per "
                   "cell entered (the paper's literal k*f(s_j)).")
@click.option("--k-r", type=float, default=None,
              help="Risk weight: cost (metres of flight) per metre flown at R = 1 [default 5; "
                   "cell form: per cell entered, default 20].")
@click.option("--k-l", type=float, default=None,
              help="Length weight: cost per metre flown (dimensionless) [default 1].")
@click.option("--k-h", type=float, default=None,
              help="Altitude weight: cost per metre flown per metre of |height above ground - agl| "
                   "[default 0.05; cell form: per cell entered, default 0.5].")
@click.option("--k-e", type=float, default=None,
              help="Exploration gain (negative cost) per metre flown where R is near 0.5 "
                   "(|R-0.5| < 0.1) [default 0 = off]. With --discount 1 it must stay below the "
                   "other costs.")
@click.option("--k-t", type=float, default=None,
              help="Cost per metre flown per metre of distance from the strategic leg [default 0].")
@click.option("--discount", type=float, default=1.0, show_default=True,
              help="Discount alpha in (0, 1]; 1 = stochastic shortest path.")
@click.option("--slip", type=float, default=0.0, show_default=True,
              help="Probability that a move lands in a neighbour of its target cell (0 = deterministic). "
                   "The policy then keeps a margin from obstacles.")
@click.option("--cruise-speed", type=float, default=5.0, show_default=True, help="m/s.")
@click.option("--max-accel", type=float, default=2.0, show_default=True,
              help="m/s^2, along the path and laterally in turns.")
@click.option("--min-turn-radius", type=float, default=10.0, show_default=True,
              help="m; corners are rounded by arcs of this radius (curvature <= 1/R), or flown as "
                   "stop-and-turn where an arc does not fit.")
@click.option("--dt", type=float, default=0.5, show_default=True, help="Trajectory sample period, s.")
@click.option("--geoid-offset", type=float, default=None,
              help="Geoid undulation N (m; ellipsoidal = AMSL + N). When known (this option, or the "
                   "route/risk map metadata) the GeoJSON LineString carries ellipsoidal heights as "
                   "RFC 7946 asks; otherwise it is 2D. AMSL altitudes are always in alt_amsl_m.")
@click.option("--replay", type=click.Path(dir_okay=False), default=None,
              help="OUTDIR/riskmap.mcap: replan on every risk-map snapshot from the vehicle's position "
                   "then, warm-started; reports latency and where the plan changed.")
@handle_errors
def plan_local(riskmap_path, route_path, output, csv_path, qgc_plan, png, start, risk_threshold, agl,
               cost_form, k_r, k_l, k_h, k_e, k_t, discount, slip, cruise_speed, max_accel,
               min_turn_radius, dt, geoid_offset, replay) -> None:
    """Plan the local path between the route's waypoints on the risk map (paper §4).

    \b
    Dynamic programming over the 26-connected voxel grid of RISKMAP (riskmap.tif with its
    _prior and _ground files): cost per move = k_l |s_j - s_i| + the line integral along
    the move of k_r R + k_h |height above ground - agl| - k_e gain(R ~ 0.5) + k_t distance
    to the strategic leg (or, --cost-form cell, those terms once per cell entered as in the
    paper); cells with R above --risk-threshold are never entered; value iteration
    (Gauss-Seidel, alternating sweeps) to Bellman's equation; greedy policy; one leg per
    pair of consecutive waypoints inside the map (clipped at its edges). The cells are then
    shortcut (line of sight on the risk map, never dearer than the cells they replace),
    rounded with arcs of --min-turn-radius and timed at --cruise-speed.

    \b
    Outputs: -o local.geojson (WGS 84 path + waypoints with x, y in the planning CRS and
    alt_amsl_m; the discrete cells), --csv, --qgc-plan, --png, and a summary on stderr.
    Frames: map x = easting, y = northing (m) in the risk map's CRS, z = m AMSL.
    """
    import numpy as np

    from uavnav.geo import as_crs, crs_to_lonlat, lonlat_to_crs
    from uavnav.io.riskmap_tif import read_riskmap
    from uavnav.io.route import read_route
    from uavnav.tactical import solver as T
    from uavnav.tactical.trajectory import SafetyMap, smooth_path

    w = dict(T.DEFAULT_WEIGHTS[cost_form])
    for name, v in (("k_r", k_r), ("k_l", k_l), ("k_h", k_h), ("k_e", k_e), ("k_t", k_t)):
        if v is not None:
            _positive(name.replace("_", "-"), v)
            w[name] = v
    k_r, k_l, k_h, k_e, k_t = (w[n] for n in ("k_r", "k_l", "k_h", "k_e", "k_t"))
    for name, v in (("cruise-speed", cruise_speed), ("max-accel", max_accel),
                    ("min-turn-radius", min_turn_radius), ("dt", dt)):
        _positive(name, v, allow_zero=False)
    if not 0 < risk_threshold <= 1:
        raise InputError(f"--risk-threshold must be in (0, 1], got {risk_threshold}")
    if not 0 < discount <= 1:
        raise InputError(f"--discount must be in (0, 1], got {discount}")
    if not 0 <= slip < 1:
        raise InputError(f"--slip must be in [0, 1), got {slip}")
    st = _start(start)

    data = read_riskmap(riskmap_path)
    spec = data.spec
    route = read_route(route_path)
    xy = route.xy
    if as_crs(route.crs) != as_crs(spec.crs):
        lon, lat = crs_to_lonlat(route.crs, xy[:, 0], xy[:, 1])
        xy = np.column_stack(lonlat_to_crs(spec.crs, lon, lat))
        echo(f"plan-local: route waypoints transformed from {route.crs} to the risk map's {spec.crs}")
    wps = np.column_stack([xy, route.alt_amsl])
    start_xyz = None
    if st is not None:
        if len(st) == 3:
            start_xyz = np.array(st)
        else:
            x, y = lonlat_to_crs(spec.crs, [st[0]], [st[1]])
            start_xyz = np.array([x[0], y[0], wps[0, 2]])
    if geoid_offset is None:
        for src in (route.props, data.tags):
            for key in ("geoid_offset_m", "geoid_offset", "UAVNAV_GEOID_OFFSET"):
                if key in src:
                    try:
                        geoid_offset = float(src[key])
                    except (TypeError, ValueError):
                        pass
    ground = data.ground
    ground_src = "DEM (riskmap_ground.tif)"
    if not np.isfinite(ground).any():
        ground = T.ground_from_prior(data.prior, spec)
        ground_src = "the prior (top of the cells with R0 > 0.5)"
    else:
        ground = np.where(np.isfinite(ground), ground, T.ground_from_prior(data.prior, spec))

    if agl is None:
        agl = float(route.props.get("agl_m", 40.0))
        room = spec.z_top - float(np.nanmedian(ground)) - spec.cell
        if agl > room:
            echo(f"plan-local: the route's agl {agl:g} m is above the risk map's top over the median "
                 f"ground; preferring {room:.0f} m above ground (set --agl to choose)")
            agl = max(room, spec.cell)
    _positive("agl", agl)
    legs = T.make_legs(spec, wps, start_xyz)
    for leg in legs:
        for note in leg.notes:
            echo(f"plan-local: {note}")
    ctx = T.PlanContext(np.asarray(data.risk, float), spec, ground)

    def objective_for_leg(leg):
        return T.tactical_objective(threshold=risk_threshold, agl=agl, k_r=k_r, k_l=k_l, k_h=k_h,
                                    k_e=k_e, k_t=k_t, leg=(leg.start_xyz, leg.goal_xyz), per=cost_form)

    t0 = time.perf_counter()
    plans = T.plan_legs(ctx, legs, objective_for_leg, alpha=discount, slip=slip, keep_fields=bool(k_t))
    solve_time = sum(p.solve_time for p in plans)
    for p in plans:
        if not p.converged:
            raise InputError(f"leg {p.leg.index}: value iteration did not converge")
    cells = [plans[0].cells]
    keep = []
    for p in plans[1:]:
        keep.append(sum(len(c) for c in cells) - 1)
        c = p.cells
        if tuple(c[0]) == tuple(cells[-1][-1]):
            c = c[1:]
        cells.append(c)
    cells = np.concatenate(cells)
    pts = spec.index_to_world(cells)
    sm = SafetyMap(ctx.risk, spec, risk_threshold, ground)
    if k_t:
        # the leg-distance term differs per leg: shortcut each leg under its own costs
        ranges = [sm.with_costs(p.fields.node, p.fields.rate) for p in plans]
    else:
        # identical costs on every leg: the shortcut may smooth across the waypoints
        ranges, keep = None, []
        f0 = objective_for_leg(plans[0].leg).fields(ctx)
        sm = sm.with_costs(f0.node, f0.rate)
    traj = smooth_path(pts, sm, min_turn_radius=min_turn_radius, cruise_speed=cruise_speed,
                       max_accel=max_accel, dt=dt, keep=keep, range_maps=ranges)
    plan_time = time.perf_counter() - t0

    # safety figures along the flown curve
    gk = spec.world_to_index(traj.geometry)
    inside = spec.contains_index(gk)
    gi = tuple(gk[inside].T)
    max_risk = float(ctx.risk[gi].max())
    clear = float(sm.clearance[gi].min()) - 0.5 * spec.cell
    discrete_len = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    hag = traj.geometry[:, 2] - ground[np.clip(gk[:, 1], 0, spec.ny - 1), np.clip(gk[:, 2], 0, spec.nx - 1)]

    events = []
    if replay:
        events = _replay(replay, legs, objective_for_leg, ground, discount, slip, spec)

    lon, lat = crs_to_lonlat(spec.crs, traj.xyz[:, 0], traj.xyz[:, 1])
    vlon, vlat = crs_to_lonlat(spec.crs, traj.vertices[:, 0], traj.vertices[:, 1])
    clon, clat = crs_to_lonlat(spec.crs, pts[:, 0], pts[:, 1])
    summary = {
        "length_m": round(traj.length, 2),
        "discrete_length_m": round(discrete_len, 2),
        "duration_s": round(traj.duration, 2),
        "max_risk_crossed": round(max_risk, 4),
        "min_clearance_m": round(clear, 2) if np.isfinite(clear) else None,
        "solve_time_s": round(solve_time, 4),
        "sweeps": int(sum(p.sweeps for p in plans)),
        "cell_updates": int(sum(p.updates for p in plans)),
        "stops": len(traj.stops),
        "legs_planned": [p.leg.index for p in plans],
        "cost": round(sum(p.cost for p in plans), 3),
    }
    params = dict(risk_threshold=risk_threshold, agl_m=agl, cost_form=cost_form, k_r=k_r, k_l=k_l,
                  k_h=k_h, k_e=k_e, k_t=k_t,
                  discount=discount, slip=slip, cruise_speed_mps=cruise_speed, max_accel_mps2=max_accel,
                  min_turn_radius_m=min_turn_radius, dt_s=dt, ground=ground_src)

    doc = _geojson(spec, traj, lon, lat, vlon, vlat, clon, clat, cells, pts, ctx.risk, geoid_offset,
                   summary, params, legs, events)
    from uavnav.fileio import atomic_path
    from uavnav.io.missions import MissionPath, MissionSettings, write_qgc_plan

    # every output goes to a temporary file first; all are renamed together only if all succeed
    with contextlib.ExitStack() as stack:
        tmp = {name: stack.enter_context(atomic_path(p)) for name, p in
               (("png", png), ("csv", csv_path), ("plan", qgc_plan), ("json", output)) if p}
        if png:
            from uavnav.tactical.figure import plot_local

            plot_local(tmp["png"], ctx.risk, spec, ground, risk_threshold, wps, pts, traj.geometry, agl,
                       title=f"plan-local: {traj.length:.0f} m, max R crossed {max_risk:.2f}, "
                             f"min clearance {clear:.1f} m, {len(traj.stops)} stop-and-turn corners")
        if csv_path:
            with open(tmp["csv"], "w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(["t", "x", "y", "z", "lat", "lon", "alt", "speed"])
                for n in range(len(traj.t)):
                    w.writerow([f"{traj.t[n]:.3f}", f"{traj.xyz[n, 0]:.3f}", f"{traj.xyz[n, 1]:.3f}",
                                f"{traj.xyz[n, 2]:.3f}", f"{lat[n]:.8f}", f"{lon[n]:.8f}",
                                f"{traj.xyz[n, 2]:.3f}", f"{traj.speed[n]:.3f}"])
        if qgc_plan:
            vk = np.clip(spec.world_to_index(traj.vertices), 0, np.array(spec.shape) - 1)
            vground = ground[vk[:, 1], vk[:, 2]]
            path = MissionPath(lon=vlon, lat=vlat, alt_amsl=traj.vertices[:, 2], home_amsl=float(vground[0]),
                               terrain_amsl=vground)
            write_qgc_plan(tmp["plan"], path, MissionSettings(cruise_speed=cruise_speed))
        with open(tmp["json"], "w") as fh:
            json.dump(doc, fh, indent=1)
            fh.write("\n")

    echo(f"plan-local: {len(plans)} leg(s) on a {spec.nx}x{spec.ny}x{spec.nz} risk map of {spec.cell:g} m "
         f"cells; trajectory {traj.length:.0f} m (DP cells {discrete_len:.0f} m, {len(cells)} cells -> "
         f"{len(traj.vertices)} vertices), {traj.duration:.0f} s at <= {cruise_speed:g} m/s; max risk "
         f"crossed {max_risk:.3f} (threshold {risk_threshold:g}); min clearance {clear:.1f} m to cells above "
         f"threshold; height above ground {np.nanmin(hag):.0f}-{np.nanmax(hag):.0f} m (preferred {agl:g}); "
         f"solve {solve_time:.3f} s, {summary['sweeps']} sweeps, {summary['cell_updates']} cell updates; "
         f"{len(traj.stops)} stop-and-turn corners; total {plan_time:.2f} s")


def _replay(path, legs, objective_for_leg, ground, alpha, slip, spec):
    """Replan on each snapshot of riskmap.mcap; print one line per snapshot."""
    import importlib.util

    import numpy as np

    from uavnav.tactical import solver as T

    if importlib.util.find_spec("uavnav.io.riskmap_mcap") is None:
        raise InputError("--replay: not available (uavnav.riskmap_io is missing)")
    from uavnav.io.riskmap_mcap import iter_snapshots

    rp = None
    out = []
    t_first = None
    for snap in iter_snapshots(path):
        t_first = snap.t if t_first is None else t_first
        if not np.all(np.isfinite(snap.position)):
            echo(f"plan-local: replay t={snap.t:.2f} s: no vehicle position yet, skipped")
            continue
        if rp is None:
            if snap.spec != spec:
                legs = T.make_legs(snap.spec, np.array([legs[0].start_xyz] + [leg.goal_xyz for leg in legs]))
            rp = T.Replanner(legs, objective_for_leg, ground if snap.spec == spec else
                             np.full(snap.spec.shape[1:], np.nan), alpha=alpha, slip=slip)
        ev = rp.step(snap.t, snap.risk.astype(float), snap.spec, snap.position)
        where = ""
        if ev.changed and ev.diverge_xyz is not None:
            x, y, z = ev.diverge_xyz
            where = f", plan changed at ({x:.1f}, {y:.1f}, {z:.1f} m AMSL)"
        elif ev.cells is not None and ev.warm:
            where = ", plan unchanged"
        echo(f"plan-local: replay t={snap.t:.2f} s (+{snap.t - t_first:.2f}) leg {ev.leg}: "
             f"{ev.latency_s * 1e3:.1f} ms "
             f"({'warm' if ev.warm else 'cold'}, {ev.sweeps} sweeps, {ev.updates} updates), cost "
             f"{ev.cost:.1f}{where}{'; ' + ev.note if ev.note else ''}")
        out.append({"t": round(ev.t, 3), "leg": ev.leg, "latency_s": round(ev.latency_s, 5),
                    "warm": ev.warm, "sweeps": ev.sweeps, "updates": ev.updates, "changed": ev.changed,
                    "changed_at_xyz": None if ev.diverge_xyz is None else [round(float(v), 2) for v in
                                                                          ev.diverge_xyz],
                    "cost": None if not np.isfinite(ev.cost) else round(ev.cost, 3), "note": ev.note})
    if rp is None:
        echo(f"plan-local: replay: no usable snapshot in {path}")
    return out


def _geojson(spec, traj, lon, lat, vlon, vlat, clon, clat, cells, pts, risk, geoid, summary, params, legs,
             events):
    """local.geojson: the trajectory ("path"), its vertices ("waypoint", route schema) and the cells."""
    def r(v, n=3):
        return [round(float(a), n) for a in v]

    if geoid is not None:
        coords = [[round(float(a), 8), round(float(b), 8), round(float(z + geoid), 2)]
                  for a, b, z in zip(lon, lat, traj.xyz[:, 2], strict=True)]
    else:
        coords = [[round(float(a), 8), round(float(b), 8)] for a, b in zip(lon, lat, strict=True)]
    feats = [{
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": coords},
        "properties": {"kind": "path", "x": r(traj.xyz[:, 0]), "y": r(traj.xyz[:, 1]),
                       "alt_amsl_m": r(traj.xyz[:, 2], 2), "t_s": r(traj.t), "speed_mps": r(traj.speed)},
    }]
    stops = set(traj.stops)
    for n in range(len(traj.vertices)):
        feats.append({
            "type": "Feature",
            "geometry": {"type": "Point",
                         "coordinates": [round(float(vlon[n]), 8), round(float(vlat[n]), 8)]},
            "properties": {"kind": "waypoint", "index": n, "x": round(float(traj.vertices[n, 0]), 3),
                           "y": round(float(traj.vertices[n, 1]), 3),
                           "alt_amsl_m": round(float(traj.vertices[n, 2]), 3), "stop_and_turn": n in stops},
        })
    feats.append({
        "type": "Feature",
        "geometry": {"type": "MultiPoint",
                     "coordinates": [[round(float(a), 8), round(float(b), 8)] for a, b in zip(clon, clat,
                                                                                          strict=True)]},
        "properties": {"kind": "cells", "k": cells[:, 0].tolist(), "i": cells[:, 1].tolist(),
                       "j": cells[:, 2].tolist(), "x": r(pts[:, 0]), "y": r(pts[:, 1]),
                       "alt_amsl_m": r(pts[:, 2], 2), "risk": r(risk[tuple(cells.T)], 4)},
    })
    props = {
        "crs": spec.crs,
        "vertical_datum": "orthometric (DEM heights, metres AMSL)",
        "coordinates_height": ("ellipsoidal = AMSL + geoid_offset_m" if geoid is not None else "none (2D)"),
        "geoid_offset_m": geoid,
        "grid": {"west": spec.west, "north": spec.north, "z_bottom": spec.z_bottom, "cell": spec.cell,
                 "nx": spec.nx, "ny": spec.ny, "nz": spec.nz},
        "summary": summary,
        "parameters": params,
        "notes": [n for leg in legs for n in leg.notes],
        "generator": "uavnav plan-local",
    }
    if events:
        props["replans"] = events
    return {"type": "FeatureCollection", "properties": props, "features": feats}
