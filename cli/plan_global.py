"""``uavnav plan-global``: the strategic planner (DEM -> route.geojson, .plan, .waypoints, png)."""

from __future__ import annotations

import sys

import click

from uavnav.errors import InputError

from .options import echo, handle_errors, output_opt, png_opt, progress


def _pair(text: str, name: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--{name} must be X,Y (e.g. LON,LAT in degrees), got {text!r}") from None
    return a, b


def _floats(text: str, name: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--{name} must be comma-separated numbers, got {text!r}") from None


@click.command("plan-global")
@click.argument("dem_path", metavar="DEM", type=click.Path(dir_okay=False))
@click.option("--start", required=True, metavar="X,Y",
              help="Start point, by default WGS 84 LON,LAT in degrees (see --coords-crs). "
                   "Both --start=-122.29,37.31 and --start -122.29,37.31 work.")
@click.option("--goal", required=True, metavar="X,Y", help="Goal point, same convention as --start.")
@click.option("--coords-crs", default="EPSG:4326", show_default=True,
              help="CRS of --start/--goal: any EPSG code / WKT / PROJ string, or 'dem' for the "
                   "raster's own coordinates.")
@click.option("--weights", default="1,0.5,0.5", show_default=True, metavar="A1,A2,A3",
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
@click.option("--agl", type=float, default=60.0, show_default=True,
              help="Clearance in metres above the highest terrain along each leg.")
@click.option("--climb-weight", type=float, default=1.0, show_default=True,
              help="Weight of vertical metres in the distance term (1 = 3D length, 0 = planar).")
@click.option("--simplify", type=float, default=None,
              help="Waypoint simplification tolerance in metres (RDP). Default: two cell "
                   "diagonals of the final level, at least 20 m.")
@click.option("--max-spacing", type=float, default=500.0, show_default=True,
              help="Longest leg between waypoints, metres.")
@click.option("--band", type=int, default=1, show_default=True, help="Band holding the elevations.")
@click.option("--z-units", type=click.Choice(["auto", "m", "ft", "us-ft"]), default="auto", show_default=True,
              help="Vertical units of the DEM (auto: from the raster's metadata, else metres).")
@click.option("--assume-crs", default=None,
              help="CRS to assume for a raster without a usable one (e.g. EPSG:32610).")
@click.option("--planning-crs", default=None,
              help="Projected CRS to plan in (default: the DEM's; the UTM zone for geographic DEMs).")
@output_opt
@click.option("--qgc-plan", type=click.Path(dir_okay=False), default=None,
              help="Also write a QGroundControl .plan (AMSL altitudes, absolute mode).")
@click.option("--wpl", type=click.Path(dir_okay=False), default=None,
              help="Also write a 'QGC WPL 110' .waypoints file (home as item 0).")
@png_opt
@click.option("--png-levels", default=None, metavar="J1,J2,...",
              help="Add panels of the terrain at these levels of detail to the PNG (e.g. 0,2,4).")
@handle_errors
def plan_global(dem_path, start, goal, coords_crs, weights, level, algorithm, refine_to, corridor, agl,
                climb_weight, simplify, max_spacing, band, z_units, assume_crs, planning_crs, output,
                qgc_plan, wpl, png, png_levels) -> None:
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
    import numpy as np

    from uavnav.geo import crs_to_lonlat
    from uavnav.io.dem import Dem
    from uavnav.io.missions import write_qgc_plan, write_wpl
    from uavnav.io.route import write_route
    from uavnav.strategic.planner import plan_route

    sx, sy = _pair(start, "start")
    gx, gy = _pair(goal, "goal")
    wts = _floats(weights, "weights")
    if len(wts) != 3:
        raise InputError(f"--weights needs three values a1,a2,a3, got {weights!r}")
    for v in wts:
        if not np.isfinite(v) or v < 0 or v > 1e6:
            raise InputError(f"--weights must be finite, >= 0 and <= 1e6, got {weights!r}")
    if sum(wts) == 0:
        raise InputError("--weights: at least one weight must be > 0")
    lod = list(_floats(png_levels, "png-levels")) if png_levels else None
    # The DEM is streamed (strips, then corridor tiles): a large GDAL block cache only costs
    # memory, so cap it unless the user chose one.
    import os

    import rasterio

    env = {} if "GDAL_CACHEMAX" in os.environ else {"GDAL_CACHEMAX": 16}
    with rasterio.Env(**env), Dem(dem_path, band=band, assume_crs=assume_crs, z_units=z_units,
                                  planning_crs=planning_crs) as dem:
        from uavnav.geo import crs_to_string

        pcrs = crs_to_string(dem.crs)
        pname = dem.crs.to_wkt().split('"')[1] if '"' in dem.crs.to_wkt() else pcrs
        if dem.reprojected:
            if planning_crs:
                why = "--planning-crs"
            elif dem.src_crs.is_geographic:
                why = "geographic raster"
            elif dem.src_crs.is_projected and dem.src_crs.linear_units not in ("metre", "meter"):
                why = f"raster CRS in {dem.src_crs.linear_units}"
            else:
                why = "rotated/flipped raster"
            echo(f"plan-global: {why}; planning in {pcrs} ({pname}) at {dem.dx:.1f} x {dem.dy:.1f} m cells")
        xs, ys = dem.to_planning([sx, gx], [sy, gy], coords_crs)
        if not np.all(np.isfinite(np.r_[xs, ys])):
            raise InputError("--start/--goal could not be transformed into the DEM's CRS")
        kw = dict(weights=wts, level=level, algorithm=algorithm, refine_to=refine_to, corridor=corridor,
                  agl=agl, climb_weight=climb_weight, simplify=simplify, max_spacing=max_spacing)
        if sys.stderr.isatty():  # the bar only where a person watches (no stray label in logs)
            with progress(length=dem.height, label="coarse model (DEM rows)") as bar:
                plan = plan_route(dem, (xs[0], ys[0]), (xs[1], ys[1]), progress=bar.update, **kw)
        else:
            plan = plan_route(dem, (xs[0], ys[0]), (xs[1], ys[1]), **kw)
        r = plan.route
        r.props["planning_crs_name"] = pname
        lon, lat = crs_to_lonlat(r.crs, r.xy[:, 0], r.xy[:, 1])
        # Each file is written atomically; if a later one fails, the ones this run created
        # are removed again, so a failed run leaves no new output behind.
        created = []

        def _mark(p):
            if p and not os.path.exists(p):
                created.append(p)

        try:
            if png:
                from uavnav.strategic.figure import plot_plan

                _mark(png)
                plot_plan(png, dem, plan, lod_levels=[int(v) for v in lod] if lod else None)
            if qgc_plan:
                _mark(qgc_plan)
                write_qgc_plan(qgc_plan, lon, lat, r.alt_amsl)
            if wpl:
                _mark(wpl)
                write_wpl(wpl, lon, lat, r.alt_amsl)
            write_route(output, r)
        except BaseException:
            for p in created:
                if os.path.exists(p):
                    os.unlink(p)
            raise
    st = plan.stats
    lv = ", ".join(f"L{x.level}: {x.cells} cells" for x in plan.levels)
    echo(
        f"plan-global: {dem.width}x{dem.height} DEM cells of {dem.dx:.1f} x {dem.dy:.1f} m ({pcrs}, "
        f"z in {dem.z_units}); planned on level {st['level']} "
        f"({st['coarse_shape'][1]}x{st['coarse_shape'][0]}) with {algorithm}, refined to level "
        f"{st['refine_to']} [{lv}]; {st['cells_searched']} cells searched, "
        f"{st['cells_expanded']} expanded. Path {st['path_length_m'] / 1000:.2f} km (planar "
        f"{st['planar_length_m'] / 1000:.2f} km), climb {st['climb_m']:.0f} m, max roughness "
        f"{st['max_roughness_m']:.1f} m RMS, cost {st['cost']:.0f} eq-m; {st['waypoints']} waypoints at "
        f"{r.alt_amsl.min():.0f}-{r.alt_amsl.max():.0f} m AMSL, min clearance {st['min_clearance_m']:.1f} m "
        f"(--agl {agl:g}); {st['time_s']:.2f} s. Wrote {output}"
        + "".join(f", {p}" for p in (qgc_plan, wpl, png) if p) + "."
    )
