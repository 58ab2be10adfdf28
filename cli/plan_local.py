"""``uavnav plan-local``: the tactical planner (risk map + route -> local path and trajectory)."""

from __future__ import annotations

import click

from .options import (
    agl_opt,
    echo,
    floats_callback,
    geoid_offset_opt,
    gpkg_opt,
    handle_errors,
    mission_options,
    output_opt,
    png_opt,
    route_opt,
    verbosity_options,
)

#: library fields whose flag is not ``--field-name``
FLAGS = {"alpha": "--discount", "threshold": "--risk-threshold", "per": "--cost-form"}


@click.command("plan-local")
@verbosity_options
@click.argument("riskmap_path", metavar="RISKMAP", type=click.Path(dir_okay=False))
@route_opt("route.geojson from plan-global (waypoints with x, y in the planning CRS and alt_amsl_m).",
           required=True)
@output_opt
@click.option("--csv", "csv_path", type=click.Path(dir_okay=False), default=None,
              help="Also write the timed trajectory: t (s), x, y (m, planning CRS), z (m AMSL), "
                   "lat, lon (deg WGS 84), alt (m AMSL), speed (m/s).")
@click.option("--qgc-plan", type=click.Path(dir_okay=False), default=None,
              help="Also write a QGroundControl .plan of the trajectory's vertices (AMSL, absolute).")
@gpkg_opt
@png_opt
@click.option("--start", default=None, metavar="X,Y,Z | LON,LAT",
              callback=floats_callback((2, 3), "X,Y,Z (map frame, m) or LON,LAT (degrees)"),
              help="Start instead of the first waypoint: map-frame X,Y,Z (m, planning CRS, m AMSL) "
                   "or WGS 84 LON,LAT (degrees; altitude of the first waypoint).")
@click.option("--risk-threshold", type=float, default=0.8, show_default=True,
              help="Cells with occupancy probability R above this are never entered.")
@agl_opt(None, "Preferred height above ground, m (default: the route's agl_m, else 40).")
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
@geoid_offset_opt(None, "Geoid undulation N (m; ellipsoidal = AMSL + N). When known (this option, or the "
                 "route/risk map metadata) the GeoJSON LineString carries ellipsoidal heights as "
                 "RFC 7946 asks; otherwise it is 2D. AMSL altitudes are always in alt_amsl_m.")
@click.option("--dem", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Source DEM the trajectory's terrain clearance is measured on (its own cells; default: "
                   "the route's DEM, when that file exists).")
@click.option("--terrain-margin", type=float, default=None,
              help="m: every trajectory segment must clear the source DEM by this much (default: one "
                   "risk-map cell); a path that does not is refused.")
@click.option("--replay", type=click.Path(dir_okay=False), default=None,
              help="OUTDIR/riskmap.mcap: replan on every risk-map snapshot from the vehicle's position "
                   "then, warm-started; reports latency and where the plan changed.")
@mission_options(cruise_speed=False)
@handle_errors(flags=FLAGS)
def plan_local(riskmap_path, route_path, output, csv_path, qgc_plan, gpkg, png, start, risk_threshold, agl,
               cost_form, k_r, k_l, k_h, k_e, k_t, discount, slip, cruise_speed, max_accel,
               min_turn_radius, dt, geoid_offset, dem, terrain_margin, replay, mission) -> None:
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
    from uavnav.tactical import local_plan as lp

    config = lp.LocalPlanConfig(risk_threshold=risk_threshold, agl=agl, cost_form=cost_form, k_r=k_r,
                                k_l=k_l, k_h=k_h, k_e=k_e, k_t=k_t, discount=discount, slip=slip,
                                cruise_speed=cruise_speed, max_accel=max_accel,
                                min_turn_radius=min_turn_radius, dt=dt, geoid_offset=geoid_offset, dem=dem,
                                terrain_margin=terrain_margin)
    res = lp.plan_local(riskmap_path, route_path, config, start=start, output=output, csv_path=csv_path,
                        qgc_plan=qgc_plan, gpkg=gpkg, png=png, replay_path=replay, mission=mission,
                        log=lambda m: echo(f"plan-local: {m}"))
    spec, traj, s = res.spec, res.trajectory, res.summary
    lo, hi = res.height_above_ground
    echo(f"plan-local: {len(res.plans)} leg(s) on a {spec.nx}x{spec.ny}x{spec.nz} risk map of "
         f"{spec.cell:g} m cells; trajectory {traj.length:.0f} m (DP cells {res.discrete_length:.0f} m, "
         f"{len(res.cells)} cells -> {len(traj.vertices)} vertices), {traj.duration:.0f} s at <= "
         f"{cruise_speed:g} m/s; max risk crossed {res.max_risk:.3f} (threshold {risk_threshold:g}); "
         f"min clearance {res.min_clearance:.1f} m to cells above threshold; "
         + (f"terrain clearance {s['terrain_clearance_m']:.1f} m measured on "
            f"{s['terrain_clearance_measured_on']}; " if s["terrain_clearance_m"] is not None
            else "terrain clearance not measured (no --dem); ")
         + "height above ground "
         f"{lo:.0f}-{hi:.0f} m (preferred {res.agl:g}); solve {res.solve_time_s:.3f} s, {s['sweeps']} "
         f"sweeps, {s['cell_updates']} cell updates; {len(traj.stops)} stop-and-turn corners; "
         f"total {res.plan_time_s:.2f} s")
