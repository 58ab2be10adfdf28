"""``uavnav plan-global``: the strategic planner (DEM -> route.geojson, .plan, .waypoints, png)."""

from __future__ import annotations

import os
import sys

import click

# The planner computes on one thread (OpenCV's filters are set to one, no BLAS call): the pool
# of worker threads OpenBLAS starts when numpy loads would only cost start-up time, on the
# 2 cores of a small machine a good part of it. Only when numpy is not loaded yet (the command
# run on its own) and the user has not chosen.
if "numpy" not in sys.modules:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from .options import (
    agl_opt,
    echo,
    floats_callback,
    gpkg_opt,
    handle_errors,
    mission_options,
    output_opt,
    png_opt,
    progress,
    verbosity_options,
)

_XY = floats_callback((2,), "X,Y, e.g. LON,LAT in degrees")


@click.command("plan-global")
@verbosity_options
@click.argument("dem_path", metavar="DEM", type=click.Path(dir_okay=False))
@click.option("--start", required=True, metavar="X,Y", callback=_XY,
              help="Start point, by default WGS 84 LON,LAT in degrees (see --coords-crs). "
                   "Both --start=-122.29,37.31 and --start -122.29,37.31 work.")
@click.option("--goal", required=True, metavar="X,Y", callback=_XY,
              help="Goal point, same convention as --start.")
@click.option("--coords-crs", default="EPSG:4326", show_default=True,
              help="CRS of --start/--goal: any EPSG code / WKT / PROJ string, or 'dem' for the "
                   "raster's own coordinates.")
@click.option("--weights", default="1,0.5,0.5", show_default=True, metavar="A1,A2,A3",
              callback=floats_callback((3,), "three weights a1,a2,a3"),
              help="Dimensionless weights of eq. (1): distance (3D metres), roughness (metres at "
                   "the raster's RMS roughness), altitude (metres at the highest terrain).")
@click.option("--level", type=int, default=None,
              help="Coarse planning level L (cells of 2^L DEM cells). Default: coarse grid ~500 "
                   "cells on its larger side.")
@click.option("--algorithm", type=click.Choice(["astar", "dijkstra"]), default="astar", show_default=True,
              help="Exact search on each level (A* uses an admissible straight-line heuristic).")
@click.option("--refine-to", type=int, default=0, show_default=True,
              help="Finest level the coarse path is refined to (0 = DEM resolution).")
@click.option("--corridor", type=int, default=3, show_default=True,
              help="Corridor half-width, in cells of the level being refined, around the projected path.")
@agl_opt(60.0, "Clearance in metres above the highest terrain along each leg (m).")
@click.option("--climb-weight", type=float, default=1.0, show_default=True,
              help="Weight of vertical metres in the distance term (1 = 3D length, 0 = planar).")
@click.option("--simplify", type=float, default=None,
              help="Waypoint simplification tolerance in metres (RDP). Default: two cell "
                   "diagonals of the final level, at least 20 m.")
@click.option("--max-spacing", type=float, default=500.0, show_default=True,
              help="Longest leg between waypoints, metres.")
@click.option("--band", type=int, default=None,
              help="Band holding the elevations (default: the only band; a multi-band raster or an "
                   "image needs it).")
@click.option("--z-units", type=click.Choice(["auto", "m", "ft", "us-ft"]), default="auto", show_default=True,
              help="Vertical units of the DEM (auto: from the raster's metadata, else metres).")
@click.option("--assume-crs", default=None,
              help="CRS to assume for a raster without a usable one (e.g. EPSG:32610).")
@click.option("--planning-crs", default=None,
              help="Projected CRS to plan in (default: the DEM's; the UTM zone for geographic DEMs).")
@output_opt
@click.option("--qgc-plan", type=click.Path(dir_okay=False), default=None,
              help="Also write a QGroundControl .plan: take-off at home (the ground at the start), cruise "
                   "speed, the waypoints, then --end (altitudes per --altitude-frame).")
@click.option("--wpl", type=click.Path(dir_okay=False), default=None,
              help="Also write the same mission as a 'QGC WPL 110' .waypoints file (home as item 0).")
@click.option("--geofence/--no-geofence", default=True, show_default=True,
              help="Put the planning corridor around the refined path (--corridor cells of the finest "
                   "level) in the --qgc-plan as an inclusion geofence.")
@gpkg_opt
@png_opt
@click.option("--png-levels", default=None, metavar="J1,J2,...",
              callback=floats_callback(None, "levels J1,J2,..."),
              help="Add panels of the terrain at these levels of detail to the PNG (e.g. 0,2,4).")
@mission_options
@handle_errors
def plan_global(dem_path, start, goal, coords_crs, weights, level, algorithm, refine_to, corridor, agl,
                climb_weight, simplify, max_spacing, band, z_units, assume_crs, planning_crs, output,
                qgc_plan, wpl, geofence, gpkg, png, png_levels, mission) -> None:
    """Plan a strategic route over a DEM (paper §3, eq. 1).

    \b
    The DEM (GeoTIFF, SRTM .hgt, USGS .dem, ... any CRS) is turned into a pseudocoiflet
    (4,4) multiresolution model; the least-cost path is found exactly (A* or Dijkstra) on
    the coarse level, refined level by level inside a corridor, simplified into a few
    waypoints, and each waypoint gets an altitude --agl metres above the highest terrain
    of the legs meeting there. Nodata cells are impassable.

    \b
    Outputs: route.geojson (RFC 7946, WGS 84 lon/lat; per waypoint x/y in the planning
    CRS, alt_amsl_m = flight altitude in metres of the DEM's vertical datum (AMSL), leg
    length and minimum clearance), optional QGroundControl .plan / .waypoints and a PNG.
    Units: metres; geographic DEMs are planned in the UTM zone of their centre.
    """
    from uavnav.strategic.global_plan import GlobalPlanConfig, GlobalPlanOutputs
    from uavnav.strategic.global_plan import plan_global as run

    config = GlobalPlanConfig(weights=weights, level=level, algorithm=algorithm, refine_to=refine_to,
                              corridor=corridor, agl=agl, climb_weight=climb_weight, simplify=simplify,
                              max_spacing=max_spacing, band=band, z_units=z_units, assume_crs=assume_crs,
                              planning_crs=planning_crs)
    outputs = GlobalPlanOutputs(route=output, qgc_plan=qgc_plan, wpl=wpl, png=png,
                                png_levels=tuple(int(v) for v in png_levels or ()), mission=mission,
                                gpkg=gpkg, geofence=geofence)
    with progress(length=1, label="coarse model (DEM rows)", unit="rows") as bar:
        def tick(done, total):
            bar.length = total
            bar.update(done - bar.pos)

        res = run(dem_path, start, goal, config, outputs, coords_crs=coords_crs, progress=tick)
    if res.reprojection:
        why = "--planning-crs" if planning_crs else res.reprojection
        echo(f"plan-global: {why}; planning in {res.planning_crs} ({res.planning_crs_name}) at "
             f"{res.dem_cell[0]:.1f} x {res.dem_cell[1]:.1f} m cells")
    plan, r, st = res.plan, res.plan.route, res.plan.stats
    lv = ", ".join(f"L{x.level}: {x.cells} cells" for x in plan.levels)
    echo(
        f"plan-global: {res.dem_shape[1]}x{res.dem_shape[0]} DEM cells of {res.dem_cell[0]:.1f} x "
        f"{res.dem_cell[1]:.1f} m ({res.planning_crs}, z in {res.z_units}); planned on level {st['level']} "
        f"({st['coarse_shape'][1]}x{st['coarse_shape'][0]}) with {algorithm}, refined to level "
        f"{st['refine_to']} [{lv}]; {st['cells_searched']} cells searched, "
        f"{st['cells_expanded']} expanded. Path {st['path_length_m'] / 1000:.2f} km (planar "
        f"{st['planar_length_m'] / 1000:.2f} km), climb {st['climb_m']:.0f} m, max roughness "
        f"{st['max_roughness_m']:.1f} m RMS, cost {st['cost']:.0f} eq-m; {st['waypoints']} waypoints at "
        f"{r.alt_amsl.min():.0f}-{r.alt_amsl.max():.0f} m AMSL, min clearance {st['min_clearance_m']:.1f} m "
        f"(--agl {agl:g}; measured on the source DEM's cells{_fixes(res.safety)}); {st['time_s']:.2f} s. "
        "Wrote " + ", ".join(res.written) + "."
    )


def _fixes(safety) -> str:
    parts = []
    if safety.raised:
        parts.append(f"{safety.raised} waypoint(s) raised")
    if safety.inserted:
        parts.append(f"{safety.inserted} added to keep legs off nodata")
    return (": " + ", ".join(parts)) if parts else ""
