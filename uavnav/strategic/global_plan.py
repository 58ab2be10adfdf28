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

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import rasterio

from uavnav.errors import ConfigError, InputError
from uavnav.fileio import OutputSet
from uavnav.geo import crs_to_lonlat, crs_to_string
from uavnav.io.dem import Dem
from uavnav.io.missions import write_qgc_plan, write_wpl
from uavnav.io.route import write_route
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
        How the DEM is read (see :class:`uavnav.io.dem.Dem`).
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
    band: int = 1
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

    def paths(self) -> list[str | os.PathLike]:
        return [p for p in (self.png, self.qgc_plan, self.wpl, self.route) if p]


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
    written: list[str]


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
        with rasterio.Env(**env), Dem(dem_path, band=config.band, assume_crs=config.assume_crs,
                                      z_units=config.z_units, planning_crs=config.planning_crs) as dem:
            pcrs = crs_to_string(dem.crs)
            wkt = dem.crs.to_wkt()
            pname = wkt.split('"')[1] if '"' in wkt else pcrs
            xs, ys = dem.to_planning([start[0], goal[0]], [start[1], goal[1]], coords_crs)
            if not np.all(np.isfinite(np.r_[xs, ys])):
                raise InputError("start/goal could not be transformed into the DEM's CRS")
            rows = _RowCounter(progress, dem.height) if progress is not None else None
            plan = plan_route(dem, (xs[0], ys[0]), (xs[1], ys[1]), progress=rows, **config.planner_kwargs())
            r = plan.route
            r.props["planning_crs_name"] = pname
            lon, lat = crs_to_lonlat(r.crs, r.xy[:, 0], r.xy[:, 1])
            if outputs.png:
                from uavnav.strategic.figure import plot_plan

                plot_plan(outputs.png, dem, plan, lod_levels=list(outputs.png_levels) or None)
            if outputs.qgc_plan:
                write_qgc_plan(outputs.qgc_plan, lon, lat, r.alt_amsl)
            if outputs.wpl:
                write_wpl(outputs.wpl, lon, lat, r.alt_amsl)
            write_route(outputs.route, r)
            return GlobalPlanResult(
                plan=plan, planning_crs=pcrs, planning_crs_name=pname,
                reprojection=_reprojection_reason(dem, config.planning_crs),
                dem_shape=(dem.height, dem.width), dem_cell=(dem.dx, dem.dy), z_units=dem.z_units,
                written=[str(p) for p in (outputs.route, outputs.qgc_plan, outputs.wpl, outputs.png) if p])
