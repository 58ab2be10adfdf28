"""The risk-map options of ``uavnav build-riskmap`` and the factory of its risk-map sink.

Wiring (in ``cli/build_riskmap.py``)::

    from .riskmap_options import make_riskmap_sink, riskmap_options

    @riskmap_options                       # adds --cell, --corridor, --bounds, --xi, ...
    def build_riskmap(..., riskmap_opts):  # receives them as one RiskMapOptions
        sink = make_riskmap_sink(riskmap_opts, route=route, dem_path=dem,
                                 trajectory=positions_map, crs=crs, outdir=outdir, png=png)
        ...  # sink.update(stamp, depth, var, K, T_map_cam, pose_cov) per frame; sink.close()
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import click
import numpy as np

from uavnav.errors import InputError


def _floats(n_allowed: tuple[int, ...], name: str):
    def parse(ctx, param, value):
        if value is None:
            return None
        try:
            vals = tuple(float(v) for v in str(value).split(","))
        except ValueError:
            raise click.BadParameter(
                f"expected {' or '.join(map(str, n_allowed))} comma-separated numbers", param_hint=name
            ) from None
        if len(vals) not in n_allowed:
            raise click.BadParameter(
                f"expected {' or '.join(map(str, n_allowed))} comma-separated numbers, got {len(vals)}",
                param_hint=name,
            )
        return vals

    return parse


@dataclass(frozen=True)
class RiskMapOptions:
    """Values of the risk-map options (units: metres, seconds, probabilities)."""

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


_OPTIONS = [
    click.option(
        "--cell",
        type=click.FloatRange(min=0.05),
        default=RiskMapOptions.cell,
        show_default=True,
        help="Risk-map cell size (m): cubic cells, axis-aligned in the planning CRS.",
    ),
    click.option(
        "--corridor",
        type=click.FloatRange(min=0),
        default=RiskMapOptions.corridor,
        show_default=True,
        help="With --route: the grid covers the route's path widened by this many metres on each side.",
    ),
    click.option(
        "--bounds",
        callback=_floats((4, 6), "--bounds"),
        default=None,
        metavar="W,S,E,N[,ZMIN,ZMAX]",
        help="Grid extent in the planning CRS (m; altitudes m AMSL); overrides --route/trajectory sizing.",
    ),
    click.option(
        "--xi",
        type=click.FloatRange(min=0, min_open=True),
        default=RiskMapOptions.xi,
        show_default=True,
        help="Obstacle-depth scale ξ of the sensor model, eq. (5) (m): typical thickness behind a "
        "visible surface.",
    ),
    click.option(
        "--prior",
        type=click.FloatRange(0, 1, min_open=True, max_open=True),
        default=RiskMapOptions.prior,
        show_default=True,
        help="Flat prior occupancy R0 without --dem (0.5 = no knowledge).",
    ),
    click.option(
        "--prior-curve",
        callback=_floats((3,), "--prior-curve"),
        default="0.40,0.05,15",
        show_default=True,
        metavar="P_GROUND,P_HIGH,SCALE",
        help="With --dem: prior above ground R0(h) = P_HIGH + (P_GROUND-P_HIGH)*exp(-h/SCALE), "
        "h = height above the DEM (m); 0.98 below the terrain.",
    ),
    click.option(
        "--p-clamp",
        callback=_floats((2,), "--p-clamp"),
        default="0.02,0.98",
        show_default=True,
        metavar="MIN,MAX",
        help="Clamp of the sensor model's probability per measurement.",
    ),
    click.option(
        "--r-clamp",
        callback=_floats((2,), "--r-clamp"),
        default="0.1192,0.971",
        show_default=True,
        metavar="MIN,MAX",
        help="Clamp of the map's probability (as OctoMap), so new obstacles are still detected.",
    ),
    click.option(
        "--max-range",
        type=click.FloatRange(min=1),
        default=RiskMapOptions.max_range,
        show_default=True,
        help="Useful camera range (m along the optical axis): farther cells are not updated, and the "
        "grid around a trajectory extends this far.",
    ),
    click.option(
        "--sigma-max",
        type=click.FloatRange(min=0, min_open=True),
        default=None,
        help="Skip depth pixels whose standard deviation exceeds this (m). Default: 4 with the DEM prior, "
        "2 with a flat --prior (beyond, a vague depth votes 'free' even on the surface).",
    ),
    click.option(
        "--z-margin",
        type=click.FloatRange(min=0),
        default=RiskMapOptions.z_margin,
        show_default=True,
        help="The altitude axis extends this far (m) above the highest flight altitude.",
    ),
    click.option(
        "--footprint/--centre-only",
        default=True,
        show_default=True,
        help="Compare each cell with the depth at 5 points of its image footprint widened by the "
        "pose uncertainty (sensor model averaged) or, --centre-only, at its centre pixel only "
        "(the paper's method: ~2-3x faster, misses more obstacles at depth edges).",
    ),
    click.option(
        "--snapshot-every",
        type=click.FloatRange(min=0),
        default=RiskMapOptions.snapshot_every,
        show_default=True,
        help="Seconds of log time between risk-map snapshots in OUTDIR/riskmap.mcap (0: final only).",
    ),
]
_NAMES = [
    "cell",
    "corridor",
    "bounds",
    "xi",
    "prior",
    "prior_curve",
    "p_clamp",
    "r_clamp",
    "max_range",
    "sigma_max",
    "z_margin",
    "snapshot_every",
    "footprint",
]


def riskmap_options(func):
    """Add the risk-map options; the command receives them as ``riskmap_opts: RiskMapOptions``."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        vals = {n: kwargs.pop(n) for n in _NAMES}
        for n in ("p_clamp", "r_clamp"):
            lo, hi = vals[n]
            if not 0 < lo < hi < 1:
                raise click.BadParameter(
                    f"need 0 < MIN < MAX < 1, got {lo},{hi}", param_hint="--" + n.replace("_", "-")
                )
        return func(*args, riskmap_opts=RiskMapOptions(**vals), **kwargs)

    for opt in reversed(_OPTIONS):
        wrapper = opt(wrapper)
    return wrapper


def make_riskmap_sink(
    options: RiskMapOptions,
    *,
    route=None,
    dem_path=None,
    trajectory=None,
    crs: str | None = None,
    outdir,
    png=None,
):
    """Build the grid, the prior and the :class:`~uavnav.riskmap_io.RiskMapSink`.

    Parameters
    ----------
    options : RiskMapOptions
        From :func:`riskmap_options`.
    route : uavnav.route.Route, optional
        Sizes the grid (corridor of ``options.corridor`` m) and gives flight altitudes.
    dem_path : path, optional
        DEM for the prior and the terrain per column (``riskmap_ground.tif``).
    trajectory : ndarray (M, 3), optional
        Flown positions in the map frame (x, y m in ``crs``, z m AMSL); sizes the grid
        without a route (plus ``options.max_range``).
    crs : str
        Planning CRS (the DEM's, or the local frame's without a DEM).
    outdir : path
        Output directory.
    png : path, optional
        The ``--png`` figure.
    """
    from uavnav.riskmap import (
        HeightPrior,
        RiskMap,
        altitude_span,
        extent_around_route,
        extent_around_trajectory,
        ground_from_dem,
        make_grid,
        prior_from_dem,
    )
    from uavnav.riskmap_io import RiskMapSink

    if crs is None:
        crs = route.crs if route is not None else None
    if crs is None:
        raise InputError("no planning CRS: give --dem or a log with a geodetic origin")
    traj = None if trajectory is None else np.asarray(trajectory, float).reshape(-1, 3)
    if options.bounds is not None:
        bounds = tuple(options.bounds[:4])
    elif route is not None:
        bounds = extent_around_route(route, options.corridor)
    elif traj is not None and len(traj):
        bounds = extent_around_trajectory(traj, options.max_range)
    else:
        raise InputError("cannot size the risk map: give --route, --bounds or a log with odometry")

    flight_z = []
    if traj is not None and len(traj):
        flight_z.append(traj[:, 2])
    if route is not None:
        flight_z.append(np.asarray(route.alt_amsl, float))
    flight_z = np.concatenate(flight_z) if flight_z else np.array([])

    spec2d = make_grid(crs, bounds, (0.0, options.cell), options.cell)
    ground = (
        ground_from_dem(spec2d, dem_path)
        if dem_path is not None
        else np.full((spec2d.ny, spec2d.nx), np.nan, np.float32)
    )
    if options.bounds is not None and len(options.bounds) == 6:
        z_span = tuple(options.bounds[4:])
    else:
        if flight_z.size == 0:
            raise InputError("no flight altitudes to size the altitude axis: give --bounds W,S,E,N,ZMIN,ZMAX")
        z_span = altitude_span(ground, flight_z, margin=options.z_margin, reach=options.max_range)
    spec = make_grid(crs, bounds, z_span, options.cell)
    if dem_path is not None:
        curve = HeightPrior(*options.prior_curve)
        prior = prior_from_dem(spec, ground, curve, flat=options.prior)
        prior_desc = curve.describe()
    else:
        prior = options.prior
        prior_desc = f"flat R0 = {options.prior:g} (no DEM)"
    sigma_max = options.sigma_max
    if sigma_max is None:
        sigma_max = 4.0 if dem_path is not None else 2.0
    rm = RiskMap(
        spec,
        prior,
        xi=options.xi,
        p_clamp=options.p_clamp,
        r_clamp=options.r_clamp,
        max_range=options.max_range,
        sigma_max=sigma_max,
        footprint=options.footprint,
    )
    tags = {"UAVNAV_PRIOR_MODEL": prior_desc, "UAVNAV_CELL_SIZE_M": f"{spec.cell:g}"}
    return RiskMapSink(rm, outdir, ground=ground, tags=tags, png=png, snapshot_every=options.snapshot_every)
