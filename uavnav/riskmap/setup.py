"""The risk map of one flight: its settings, grid sizing, DEM prior and output sink.

``uavnav build-riskmap`` and ``benchmarks/bench_riskmap.py`` both build their map here,
so the benchmark scores the very grid and prior the command writes::

    config = RiskMapConfig(cell=2.0)
    sink = build_riskmap_sink(config, route=route, dem_path=dem, trajectory=traj_map,
                              crs=crs, outdir=outdir)
    ...  # sink.update(stamp, depth, var, K, T_map_cam, pose_cov) per frame; sink.close()

The grid covers, in order of precedence, ``bounds``, the route's corridor, or the flown
trajectory plus the camera's useful range (:mod:`uavnav.riskmap.grid_setup`); its
altitude axis spans the terrain to the highest flight altitude plus ``z_margin``. With a
DEM the prior follows the terrain (:mod:`uavnav.riskmap.prior`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from uavnav.errors import ConfigError, InputError
from uavnav.io.dem import dem_on_grid
from uavnav.riskmap.grid_setup import altitude_span, extent_around_route, extent_around_trajectory, make_grid
from uavnav.riskmap.model import SensorModel, probability_interval
from uavnav.riskmap.prior import HeightPrior, prior_from_dem

if TYPE_CHECKING:
    from uavnav.riskmap.map import RiskMap
    from uavnav.riskmap.sink import RiskMapSink


#: Cells larger than this (m) cannot hold a low-altitude obstacle map (a 1e6 m "cell" is a typo).
MAX_CELL_M = 100.0


def _check_bounds_see_the_flight(bounds, traj: np.ndarray, reach: float) -> None:
    """Refuse ``bounds`` that no camera position of the flight can see into (reach m)."""
    w, s, e, n = bounds
    x, y = traj[:, 0], traj[:, 1]
    dx = np.maximum(np.maximum(w - x, x - e), 0.0)
    dy = np.maximum(np.maximum(s - y, y - n), 0.0)
    if np.hypot(dx, dy).min() > reach:
        raise ConfigError("bounds", f"W,S,E,N = {w:.0f},{s:.0f},{e:.0f},{n:.0f} m does not overlap the "
                                    f"flight (x {x.min():.0f}..{x.max():.0f}, y {y.min():.0f}..{y.max():.0f} "
                                    f"m) within the camera's range of {reach:g} m")


@dataclass(frozen=True)
class RiskMapConfig:
    """Settings of the risk map (units: metres, seconds, probabilities).

    Attributes
    ----------
    cell : float
        Cubic cell size (m), axis-aligned in the planning CRS.
    corridor : float
        With a route: the grid covers its path widened by this many metres on each side.
    bounds : (W, S, E, N) or (W, S, E, N, ZMIN, ZMAX), optional
        Grid extent in the planning CRS (m; altitudes m AMSL); overrides the sizing from
        the route or trajectory.
    xi : float
        Obstacle-depth scale ξ of the sensor model (5) (m).
    prior : float
        Flat prior occupancy R0 without a DEM.
    prior_curve : (P_GROUND, P_HIGH, SCALE)
        With a DEM: the :class:`~uavnav.riskmap.prior.HeightPrior` above the terrain.
    p_clamp, r_clamp : (MIN, MAX)
        Clamps of the sensor model's probability and of the map's probability.
    max_range : float
        Useful camera range (m along the optical axis); the grid around a trajectory
        extends this far.
    sigma_max : float, optional
        Depth pixels with a larger standard deviation (m) are skipped. None: 4 with the
        DEM prior, 2 with a flat prior.
    z_margin : float
        The altitude axis extends this far (m) above the highest flight altitude.
    snapshot_every : float
        Seconds of log time between snapshots in ``riskmap.mcap`` (0: final only).
    footprint : bool
        Sensor model at 5 points of the cell's image footprint (else the centre pixel).
    footprint_rank : int
        The footprint's ``footprint_rank``-th largest sensor-model value is the cell's
        (1, 2 or 3; 0: their weighted mean; :class:`~uavnav.riskmap.model.SensorModel`).
    """

    cell: float = 2.0
    corridor: float = 150.0
    bounds: tuple[float, ...] | None = None
    xi: float = 3.0
    prior: float = 0.5
    prior_curve: tuple[float, float, float] = (0.40, 0.05, 15.0)
    p_clamp: tuple[float, float] = (0.02, 0.98)
    r_clamp: tuple[float, float] = (0.1192, 0.971)
    max_range: float = 150.0
    sigma_max: float | None = None
    z_margin: float = 20.0
    snapshot_every: float = 1.0
    footprint: bool = True
    footprint_rank: int = 2

    def __post_init__(self):
        probability_interval("r_clamp", self.r_clamp)
        if self.bounds is not None and len(self.bounds) not in (4, 6):
            raise ConfigError("bounds", f"need W,S,E,N or W,S,E,N,ZMIN,ZMAX, got {len(self.bounds)} numbers")
        if len(self.prior_curve) != 3:
            n = len(self.prior_curve)
            raise ConfigError("prior_curve", f"need P_GROUND,P_HIGH,SCALE, got {n} numbers")
        checks = (
            ("cell", 0 < self.cell <= MAX_CELL_M, f"must be in (0, {MAX_CELL_M:g}] m"),
            ("corridor", self.corridor >= 0, "must be >= 0 m"),
            ("prior", 0 < self.prior < 1, "must be in (0, 1)"),
            ("z_margin", self.z_margin >= 0, "must be >= 0 m"),
            ("snapshot_every", self.snapshot_every >= 0, "must be >= 0 s"),
        )
        for name, ok, reason in checks:
            if not ok:
                raise ConfigError(name, f"{reason}, got {getattr(self, name)}")
        self.sensor(dem=True)  # ξ, p_clamp, max_range, sigma_max, footprint_rank
        try:
            self.height_prior()
        except ConfigError as exc:  # a field of the curve: P_GROUND, P_HIGH or SCALE
            raise ConfigError("prior_curve", f"{exc.field.upper()} {exc.reason}") from None

    def sensor(self, dem: bool) -> SensorModel:
        """The map's sensor model; ``sigma_max`` None becomes 4 m with the DEM prior (``dem``), else 2 m."""
        sigma_max = self.sigma_max
        if sigma_max is None:
            sigma_max = 4.0 if dem else 2.0
        return SensorModel(
            xi=self.xi,
            p_clamp=self.p_clamp,
            sigma_max=sigma_max,
            max_range=self.max_range,
            footprint=self.footprint,
            footprint_rank=self.footprint_rank,
        )

    def height_prior(self) -> HeightPrior:
        """The prior above the terrain, from ``prior_curve``."""
        return HeightPrior(*self.prior_curve)


@dataclass
class FlightRiskMap:
    """A fresh risk map for one flight, ready for :class:`~uavnav.riskmap.sink.RiskMapSink`."""

    map: RiskMap  # grid (``map.spec``), prior and sensor-model settings
    ground: np.ndarray  # (ny, nx) float32 terrain m AMSL per column, NaN without a DEM
    tags: dict  # GeoTIFF tags describing the prior and the cell size


def build_riskmap(
    config: RiskMapConfig,
    *,
    route=None,
    dem_path=None,
    trajectory=None,
    crs: str | None = None,
) -> FlightRiskMap:
    """Size the grid, build the prior and the :class:`~uavnav.riskmap.map.RiskMap`.

    Parameters
    ----------
    config : RiskMapConfig
    route : uavnav.io.route.Route, optional
        Sizes the grid (corridor of ``config.corridor`` m) and gives flight altitudes.
    dem_path : path, optional
        DEM for the prior (:func:`~uavnav.riskmap.prior.prior_from_dem`) and the terrain per column.
    trajectory : ndarray (M, 3), optional
        Flown positions in the map frame (x, y m in ``crs``, z m AMSL); sizes the grid
        without a route (plus ``config.max_range``) and gives flight altitudes.
    crs : str, optional
        Planning CRS (the DEM's, or the local frame's without a DEM); default the route's.

    Raises
    ------
    InputError
        No CRS, nothing to size the grid or its altitude axis with, or a grid too large.
    """
    # imported here: the CLI builds a RiskMapConfig without paying for numba
    from uavnav.riskmap.map import RiskMap

    if crs is None:
        crs = route.crs if route is not None else None
    if crs is None:
        raise InputError("no planning CRS: give a DEM, a route or a log with a geodetic origin")
    traj = None if trajectory is None else np.asarray(trajectory, float).reshape(-1, 3)
    if config.bounds is not None:
        bounds = tuple(config.bounds[:4])
        if traj is not None and len(traj):
            _check_bounds_see_the_flight(bounds, traj, config.max_range)
    elif route is not None:
        bounds = extent_around_route(route, config.corridor)
    elif traj is not None and len(traj):
        bounds = extent_around_trajectory(traj, config.max_range)
    else:
        raise InputError("cannot size the risk map: give a route, bounds or a trajectory "
                         "(a log with odometry)")

    flight_z = []
    if traj is not None and len(traj):
        flight_z.append(traj[:, 2])
    if route is not None:
        flight_z.append(np.asarray(route.alt_amsl, float))
    flight_z = np.concatenate(flight_z) if flight_z else np.array([])

    spec2d = make_grid(crs, bounds, (0.0, config.cell), config.cell)
    ground = (
        dem_on_grid(dem_path, spec2d.crs, spec2d.transform, (spec2d.ny, spec2d.nx))
        if dem_path is not None
        else np.full((spec2d.ny, spec2d.nx), np.nan, np.float32)
    )
    if config.bounds is not None and len(config.bounds) == 6:
        z_span = tuple(config.bounds[4:])
    else:
        if flight_z.size == 0:
            raise ConfigError("bounds", "no flight altitudes to size the altitude axis: "
                              "give W,S,E,N,ZMIN,ZMAX")
        z_span = altitude_span(ground, flight_z, margin=config.z_margin, reach=config.max_range)
    spec = make_grid(crs, bounds, z_span, config.cell)
    if dem_path is not None:
        curve = config.height_prior()
        prior = prior_from_dem(spec, ground, curve, flat=config.prior)
        prior_desc = curve.describe()
    else:
        prior = config.prior
        prior_desc = f"flat R0 = {config.prior:g} (no DEM)"
    rm = RiskMap(spec, prior, sensor=config.sensor(dem=dem_path is not None), r_clamp=config.r_clamp)
    tags = {"UAVNAV_PRIOR_MODEL": prior_desc, "UAVNAV_CELL_SIZE_M": f"{spec.cell:g}"}
    return FlightRiskMap(map=rm, ground=ground, tags=tags)


def build_riskmap_sink(
    config: RiskMapConfig,
    *,
    route=None,
    dem_path=None,
    trajectory=None,
    crs: str | None = None,
    outdir,
    png=None,
) -> RiskMapSink:
    """:func:`build_riskmap`, wrapped in the :class:`~uavnav.riskmap.sink.RiskMapSink` writing ``outdir``.

    ``png``: optional path of the figure (:func:`~uavnav.riskmap.figure.plot_riskmap`).
    The sink writes ``riskmap.mcap`` with a snapshot every ``config.snapshot_every`` s.
    """
    from uavnav.riskmap.sink import RiskMapSink

    built = build_riskmap(config, route=route, dem_path=dem_path, trajectory=trajectory, crs=crs)
    return RiskMapSink(
        built.map, outdir, ground=built.ground, tags=built.tags, png=png, snapshot_every=config.snapshot_every
    )
