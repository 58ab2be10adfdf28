"""``plan_global``: the strategic stage as one call — DEM in, route files out (docs/method.md §1).

The command ``uavnav plan-global`` parses its options into a :class:`GlobalPlanConfig` and a
:class:`GlobalPlanOutputs` and calls :func:`plan_global` once::

    config = GlobalPlanConfig(weights=(1, 0.5, 0.5), agl=60.0)
    result = plan_global("dem.tif", (-122.28, 37.32), (-122.27, 37.31), config,
                         GlobalPlanOutputs(route="route.geojson", qgc_plan="route.plan"))
    result.plan.route.alt_amsl      # waypoint altitudes, m AMSL (the DEM's vertical datum)

All outputs of a call are written as one :class:`~uavnav.fileio.OutputSet`: they appear
together, or (on any error) none of them does and existing files are left untouched.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import rasterio
from rasterio.warp import transform as warp_transform
from rasterio.warp import transform_bounds

from uavnav.clearance import SourceRaster
from uavnav.errors import ConfigError, InputError, NoPathError
from uavnav.fileio import OutputSet
from uavnav.geo import as_crs, crs_to_lonlat, crs_to_string
from uavnav.io.dem import Dem
from uavnav.io.missions import MissionPath, MissionSettings, corridor_fence, write_qgc_plan, write_wpl
from uavnav.io.route import route_to_geojson, write_gpkg, write_route
from uavnav.strategic.planner import DEFAULT_WEIGHTS, Plan, plan_route

MAX_WEIGHT = 1e6


@dataclass(frozen=True)
class GlobalPlanConfig:
    """Settings of the strategic planner (metres; weights dimensionless).

    Attributes
    ----------
    weights : (a1, a2, a3)
        Weights of eq. (1): distance, roughness, altitude; finite, in [0, 1e6], not all 0.
    level : int, optional
        Coarse planning level L (cells of 2^L DEM cells); default: ~500 cells a side.
    algorithm : {"astar", "dijkstra"}
        Exact search on each level.
    refine_to : int
        Finest level the coarse path is refined to (0 = the DEM's resolution).
    corridor : int
        Corridor half-width, in cells of the level being refined.
    agl : float
        Clearance above the highest terrain along each leg (m).
    climb_weight : float
        Weight of vertical metres in the distance term (1 = 3D length, 0 = planar).
    simplify : float, optional
        Waypoint simplification tolerance (m, Ramer–Douglas–Peucker).
    max_spacing : float
        Longest leg between waypoints (m).
    band, z_units, assume_crs, planning_crs
        How the DEM is read (see :class:`uavnav.io.dem.Dem`; band None: the only band).
    """

    weights: tuple[float, float, float] = DEFAULT_WEIGHTS
    level: int | None = None
    algorithm: str = "astar"
    refine_to: int = 0
    corridor: int = 3
    agl: float = 60.0
    climb_weight: float = 1.0
    simplify: float | None = None
    max_spacing: float = 500.0
    band: int | None = None
    z_units: str = "auto"
    assume_crs: str | None = None
    planning_crs: str | None = None

    def __post_init__(self):
        w = tuple(float(v) for v in self.weights)
        if len(w) != 3:
            raise ConfigError("weights", f"needs three values a1,a2,a3, got {len(w)}")
        if not all(math.isfinite(v) and 0 <= v <= MAX_WEIGHT for v in w):
            raise ConfigError("weights", f"must be finite, >= 0 and <= {MAX_WEIGHT:g}, got "
                                         + ",".join(f"{v:g}" for v in w))
        if sum(w) == 0:
            raise ConfigError("weights", "at least one weight must be > 0")
        object.__setattr__(self, "weights", w)

    def planner_kwargs(self) -> dict:
        """The keyword arguments of :func:`uavnav.strategic.planner.plan_route`."""
        return dict(weights=self.weights, level=self.level, algorithm=self.algorithm,
                    refine_to=self.refine_to, corridor=self.corridor, agl=self.agl,
                    climb_weight=self.climb_weight, simplify=self.simplify, max_spacing=self.max_spacing)


@dataclass(frozen=True)
class GlobalPlanOutputs:
    """Where :func:`plan_global` writes: the route (required) and optional mission / figure files."""

    route: str | os.PathLike
    qgc_plan: str | os.PathLike | None = None
    wpl: str | os.PathLike | None = None
    png: str | os.PathLike | None = None
    png_levels: tuple[int, ...] = field(default_factory=tuple)
    mission: MissionSettings = field(default_factory=MissionSettings)
    gpkg: str | os.PathLike | None = None
    geofence: bool = True  # the .plan carries the planning corridor as an inclusion geofence

    def paths(self) -> list[str | os.PathLike]:
        return [p for p in (self.png, self.qgc_plan, self.wpl, self.gpkg, self.route) if p]


@dataclass(frozen=True)
class GlobalPlanResult:
    """What a :func:`plan_global` call did (for the summary the command prints)."""

    plan: Plan
    planning_crs: str  # "EPSG:n" or WKT
    planning_crs_name: str
    reprojection: str | None  # why the DEM was reprojected for planning, or None
    dem_shape: tuple[int, int]  # (rows, cols) in the planning CRS
    dem_cell: tuple[float, float]  # (dx, dy) m
    z_units: str
    safety: RouteSafety
    written: list[str]


@dataclass(frozen=True)
class RouteSafety:
    """The route's clearance as measured on the source DEM (:mod:`uavnav.clearance`).

    ``leg_clearance`` (m) per leg after any raise; ``raised`` waypoints whose altitude was
    raised above the planner's; ``inserted`` waypoints added to keep legs off nodata cells.
    """

    leg_clearance: tuple[float, ...]
    raised: int
    inserted: int

    @property
    def min_clearance(self) -> float:
        return float(min(self.leg_clearance))


def _waypoint_indices(route) -> np.ndarray:
    """Index in ``route.path_xy`` of each waypoint (waypoints are vertices of the path)."""
    out, k = [], 0
    for w in route.xy:
        d = np.hypot(*(route.path_xy[k:] - w).T)
        k += int(np.argmin(d))
        out.append(k)
    return np.array(out)


def _split_off_nodata(route, src: SourceRaster) -> np.ndarray:
    """Insert path vertices as waypoints until no leg's track touches a nodata cell.

    A leg that does is split at the path vertex half-way between its ends and both halves are
    measured again (each round of splits in one batch). Returns, per waypoint of the result, its
    index among the original waypoints (-1 for an inserted one).
    """
    if route.path_xy is None:
        return np.arange(len(route.xy))
    idx = list(_waypoint_indices(route))
    orig = list(range(len(idx)))
    todo = list(range(len(idx) - 1))  # legs (idx[i], idx[i + 1]) still to measure
    stuck = []  # path index of legs on nodata that no split can fix
    inserted = 0
    while todo:
        a = np.array([idx[i] for i in todo])
        b = np.array([idx[i + 1] for i in todo])
        legs = src.segments(route.path_xy[a], route.path_xy[b], np.zeros(len(a)), route.crs)
        bad = [i for i, lg in zip(todo, legs, strict=True) if lg.nodata or lg.outside]
        stuck += [idx[i] for i in bad if idx[i + 1] - idx[i] < 2]
        # split the others from the back, so the positions of the earlier legs stay valid
        todo = []
        for i in sorted((i for i in bad if idx[i + 1] - idx[i] >= 2), reverse=True):
            idx.insert(i + 1, (idx[i] + idx[i + 1]) // 2)
            orig.insert(i + 1, -1)
            inserted += 1
            todo = [i, i + 1] + [t + 1 for t in todo]
    if stuck:
        x, y = route.path_xy[min(stuck)]
        raise NoPathError(f"the planned path passes next to nodata cells of {src.path} near x={x:.0f}, "
                          f"y={y:.0f} m ({route.crs}) that no straight leg can avoid")
    if inserted:
        route.xy = route.path_xy[idx].copy()
        route.waypoint_props = [route.waypoint_props[k] if k >= 0 else {} for k in orig]
    return np.array(orig)


def secure_route(route, dem_path, config: GlobalPlanConfig) -> RouteSafety:
    """Make every straight leg clear the *source* DEM by ``config.agl``, and say so measured.

    The planner computes altitudes on its own (possibly reprojected, resampled) model; here
    each leg is measured on the raster's own cells (:class:`uavnav.clearance.SourceRaster`):
    legs touching nodata are split at path vertices, and each waypoint is raised to ``agl``
    above the highest source cell of the legs that meet there — never lowered. The route's
    per-waypoint ``terrain_m`` (source cell under the waypoint), ``leg_max_terrain_m`` and
    ``min_clearance_m`` are then the measured values.
    """
    kw = dict(band=config.band, z_units=config.z_units, assume_crs=config.assume_crs)
    with SourceRaster(dem_path, **kw) as src:
        orig = _split_off_nodata(route, src)
        inserted = int(np.sum(orig < 0))
        n = len(route.xy)
        # an inserted waypoint gets just the altitude its legs need
        alt = np.where(orig >= 0, np.asarray(route.alt_amsl, float)[np.maximum(orig, 0)], -np.inf)
        legs = src.legs(route.xy, np.zeros(n), route.crs)
        leg_max = np.array([lg.max_terrain for lg in legs])
        need = np.full(n, -np.inf)
        need[:-1] = leg_max + config.agl
        need[1:] = np.maximum(need[1:], leg_max + config.agl)
        new_alt = np.maximum(alt, need)
        raised = int(np.sum((new_alt > alt + 1e-9) & (orig >= 0)))
        # the same cells at the final altitudes (the tracks did not move: their cells are cached)
        legs = src.legs(route.xy, new_alt, route.crs)
        if not all(lg.measured for lg in legs) or min(lg.clearance for lg in legs) < config.agl - 1e-6:
            raise RuntimeError(  # pragma: no cover
                "route clearance could not be established on the source DEM")
        route.alt_amsl = new_alt
        ground = src.terrain(route.xy, route.crs)
    props = route.waypoint_props if len(route.waypoint_props) == n else [{} for _ in range(n)]
    seg = np.hypot(*np.diff(route.xy, axis=0).T)
    for i in range(n):
        last = i == n - 1
        props[i].update({"terrain_m": round(float(ground[i]), 2),
                         "leg_length_m": 0.0 if last else round(float(seg[i]), 2),
                         "leg_max_terrain_m": None if last else round(legs[i].max_terrain, 2),
                         "min_clearance_m": None if last else round(legs[i].clearance, 2)})
    route.waypoint_props = props
    clearance = tuple(lg.clearance for lg in legs)
    route.props["min_clearance_m"] = round(min(clearance), 2)
    route.props["clearance_measured_on"] = "source DEM cells (every cell under each straight leg)"
    return RouteSafety(leg_clearance=clearance, raised=raised, inserted=inserted)


def _frame_name(coords_crs: str) -> tuple[str, str]:
    """(name of the user's frame, axis labels) for messages."""
    key = coords_crs.strip().lower()
    if key in ("dem", "raster", "native"):
        return "the DEM's CRS", "x,y"
    if as_crs(coords_crs) == as_crs("EPSG:4326"):
        return "WGS 84", "lon,lat"
    return coords_crs, "x,y"


def check_ends(dem_path, points: dict[str, tuple[float, float]], coords_crs: str, *, band: int | None = 1,
               assume_crs: str | None = None) -> None:
    """Refuse end points outside the raster or on its nodata, in the user's own terms.

    The message gives the point in the frame the user gave it (``coords_crs``), the DEM's
    extent in that same frame, and for nodata the row/column of the input file itself.
    """
    with rasterio.open(dem_path) as src:
        src_crs = as_crs(assume_crs) if assume_crs else src.crs
        if src_crs is None:
            return  # Dem refuses CRS-less rasters with its own message
        try:
            own = coords_crs.strip().lower() in ("dem", "raster", "native")
            user = src_crs if own else as_crs(coords_crs)
            frame, axes = _frame_name(coords_crs)
        except Exception:  # noqa: BLE001 - Dem.to_planning names a bad --coords-crs
            return
        try:
            w, s, e, n = transform_bounds(src_crs, user, *src.bounds, densify_pts=21)
        except Exception:  # noqa: BLE001 - the extent is only for the message
            w = s = e = n = float("nan")
        inv = ~src.transform
        for name, (x, y) in points.items():
            try:
                sx, sy = warp_transform(user, src_crs, [x], [y])
            except Exception:  # noqa: BLE001 - Dem.to_planning reports untransformable points
                continue
            col = math.floor(inv.a * sx[0] + inv.b * sy[0] + inv.c)
            row = math.floor(inv.d * sx[0] + inv.e * sy[0] + inv.f)
            d = 6 if axes == "lon,lat" else 1
            ax, ay = axes.split(",")
            where = f"{name} ({x:.{d}f}, {y:.{d}f}) ({axes}, {frame})"
            if not (0 <= row < src.height and 0 <= col < src.width):
                raise InputError(f"{where} is outside the DEM {dem_path}, which covers {ax} "
                                 f"{w:.{d}f}..{e:.{d}f}, {ay} {s:.{d}f}..{n:.{d}f}")
            v = src.read(band, window=rasterio.windows.Window(col, row, 1, 1), masked=True)
            if np.ma.getmaskarray(v)[0, 0] or not np.isfinite(float(v.astype(float).filled(np.nan)[0, 0])):
                raise InputError(f"{where} lies on a nodata cell of {dem_path} "
                                 f"(row {row}, col {col} of the file)")


def _reprojection_reason(dem: Dem, planning_crs: str | None) -> str | None:
    if not dem.reprojected:
        return None
    if planning_crs:
        return "planning CRS requested"
    if dem.src_crs.is_geographic:
        return "geographic raster"
    if dem.src_crs.is_projected and dem.src_crs.linear_units not in ("metre", "meter"):
        return f"raster CRS in {dem.src_crs.linear_units}"
    return "rotated/flipped raster"


def corridor_half_width(plan: Plan, config: GlobalPlanConfig, dem: Dem) -> float:
    """Half-width (m) of the planning corridor of the finest level: ``config.corridor`` cells of it."""
    return float(config.corridor * 2 ** plan.levels[-1].level * max(abs(dem.dx), abs(dem.dy)))


class _RowCounter:
    """Turns the planner's per-strip row increments into ``progress(done, total)`` calls."""

    def __init__(self, progress: Callable[[int, int], None], total: int):
        self.progress, self.total, self.done = progress, total, 0

    def __call__(self, rows: int) -> None:
        self.done += rows
        self.progress(self.done, self.total)


def plan_global(dem_path: str | os.PathLike, start: tuple[float, float], goal: tuple[float, float],
                config: GlobalPlanConfig, outputs: GlobalPlanOutputs, *, coords_crs: str = "EPSG:4326",
                progress: Callable[[int, int], None] | None = None) -> GlobalPlanResult:
    """Plan the strategic route over a DEM and write its files.

    Parameters
    ----------
    dem_path : path
        Any raster GDAL reads; geographic rasters are planned in their UTM zone.
    start, goal : (x, y)
        In ``coords_crs`` (default WGS 84 lon, lat in degrees; ``"dem"``: the raster's CRS).
    config : GlobalPlanConfig
    outputs : GlobalPlanOutputs
        Files to write, as one all-or-nothing set; none may be the DEM itself.
    progress : callable, optional
        ``progress(rows_done, rows_total)`` while the coarse model reads the DEM.

    Raises
    ------
    InputError, ConfigError, NoPathError
    """
    # The DEM is streamed (strips, then corridor tiles): a large GDAL block cache only costs
    # memory, so cap it unless the user chose one.
    env = {} if "GDAL_CACHEMAX" in os.environ else {"GDAL_CACHEMAX": 16}
    with OutputSet(inputs=[dem_path]) as out:
        for p in outputs.paths():
            out.check_target(p)
        # the coarse pass reads every cell: the heights' plausibility is checked on all of them there
        with rasterio.Env(**env), Dem(dem_path, band=config.band, assume_crs=config.assume_crs,
                                      z_units=config.z_units, planning_crs=config.planning_crs,
                                      check_heights=False) as dem:
            config = dataclasses.replace(config, band=dem.band)  # the band Dem chose, for the checks below
            pcrs = crs_to_string(dem.crs)
            wkt = dem.crs.to_wkt()
            pname = wkt.split('"')[1] if '"' in wkt else pcrs
            check_ends(dem_path, {"start": start, "goal": goal}, coords_crs, band=config.band,
                       assume_crs=config.assume_crs)
            xs, ys = dem.to_planning([start[0], goal[0]], [start[1], goal[1]], coords_crs)
            if not np.all(np.isfinite(np.r_[xs, ys])):
                raise InputError("start/goal could not be transformed into the DEM's CRS")
            rows = _RowCounter(progress, dem.height) if progress is not None else None
            plan = plan_route(dem, (xs[0], ys[0]), (xs[1], ys[1]), progress=rows, **config.planner_kwargs())
            r = plan.route
            r.props["planning_crs_name"] = pname
            safety = secure_route(r, dem_path, config)
            plan.stats["min_clearance_m"] = safety.min_clearance
            plan.stats["waypoints"] = len(r.xy)
            lon, lat = crs_to_lonlat(r.crs, r.xy[:, 0], r.xy[:, 1])
            if outputs.png:
                from uavnav.strategic.figure import plot_plan

                plot_plan(outputs.png, dem, plan, lod_levels=list(outputs.png_levels) or None)
            if outputs.qgc_plan or outputs.wpl:
                ground = np.array([w["terrain_m"] for w in r.waypoint_props], float)
                mission = MissionPath(lon=lon, lat=lat, alt_amsl=r.alt_amsl, home_amsl=float(ground[0]),
                                      terrain_amsl=ground)
                if outputs.qgc_plan:
                    fence = None
                    if outputs.geofence:
                        fence = corridor_fence(plan.path_xy, corridor_half_width(plan, config, dem), r.crs)
                    write_qgc_plan(outputs.qgc_plan, mission, outputs.mission, fence)
                if outputs.wpl:
                    write_wpl(outputs.wpl, mission, outputs.mission)
            write_route(outputs.route, r)
            if outputs.gpkg:
                write_gpkg(outputs.gpkg, route_to_geojson(r))
            return GlobalPlanResult(
                plan=plan, planning_crs=pcrs, planning_crs_name=pname,
                reprojection=_reprojection_reason(dem, config.planning_crs),
                dem_shape=(dem.height, dem.width), dem_cell=(dem.dx, dem.dy), z_units=dem.z_units,
                safety=safety,
                written=[str(p) for p in (outputs.route, outputs.gpkg, outputs.qgc_plan, outputs.wpl,
                                          outputs.png) if p])
