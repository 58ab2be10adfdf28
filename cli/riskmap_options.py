"""The risk-map options of ``uavnav build-riskmap``, gathered into one ``RiskMapConfig``.

Click option declarations and error conversion only: the settings, their validation and
the grid / prior / sink factory are in :mod:`uavnav.riskmap.setup`. Each option is named
after its :class:`~uavnav.riskmap.setup.RiskMapConfig` field (``--p-clamp`` ->
``p_clamp``), so a :class:`~uavnav.errors.ConfigError` on a field becomes a one-line
error naming the flag (:func:`handle_errors`, exit code 1).

Wiring (in ``cli/build_riskmap.py``)::

    from uavnav.riskmap.setup import build_riskmap_sink
    from .riskmap_options import riskmap_options

    @riskmap_options                       # adds --cell, --corridor, --bounds, --xi, ...
    def build_riskmap(..., riskmap_opts):  # receives them as one RiskMapConfig
        sink = build_riskmap_sink(riskmap_opts, route=route, dem_path=dem,
                                  trajectory=positions_map, crs=crs, outdir=outdir, png=png)
        ...  # sink.update(stamp, depth, var, K, T_map_cam, pose_cov) per frame; sink.close()
"""

from __future__ import annotations

import functools

import click

from uavnav.riskmap.setup import RiskMapConfig

from .options import floats_callback, handle_errors

_OPTIONS = [
    click.option(
        "--cell",
        type=click.FloatRange(min=0.05),
        default=RiskMapConfig.cell,
        show_default=True,
        help="Risk-map cell size (m): cubic cells, axis-aligned in the planning CRS.",
    ),
    click.option(
        "--corridor",
        type=click.FloatRange(min=0),
        default=RiskMapConfig.corridor,
        show_default=True,
        help="With --route: the grid covers the route's path widened by this many metres on each side.",
    ),
    click.option(
        "--bounds",
        callback=floats_callback((4, 6), "W,S,E,N[,ZMIN,ZMAX]"),
        default=None,
        metavar="W,S,E,N[,ZMIN,ZMAX]",
        help="Grid extent in the planning CRS (m; altitudes m AMSL); overrides --route/trajectory sizing.",
    ),
    click.option(
        "--xi",
        type=click.FloatRange(min=0, min_open=True),
        default=RiskMapConfig.xi,
        show_default=True,
        help="Obstacle-depth scale ξ of the sensor model (5) (m): typical thickness behind a "
        "visible surface.",
    ),
    click.option(
        "--prior",
        type=click.FloatRange(0, 1, min_open=True, max_open=True),
        default=RiskMapConfig.prior,
        show_default=True,
        help="Flat prior occupancy R0 without --dem (0.5 = no knowledge).",
    ),
    click.option(
        "--prior-curve",
        callback=floats_callback((3,), "P_GROUND,P_HIGH,SCALE"),
        default="0.40,0.05,15",
        show_default=True,
        metavar="P_GROUND,P_HIGH,SCALE",
        help="With --dem: prior above ground R0(h) = P_HIGH + (P_GROUND-P_HIGH)*exp(-h/SCALE), "
        "h = height above the DEM (m); 0.98 below the terrain.",
    ),
    click.option(
        "--p-clamp",
        callback=floats_callback((2,), "MIN,MAX"),
        default="0.02,0.98",
        show_default=True,
        metavar="MIN,MAX",
        help="Clamp of the sensor model's probability per measurement.",
    ),
    click.option(
        "--r-clamp",
        callback=floats_callback((2,), "MIN,MAX"),
        default="0.1192,0.971",
        show_default=True,
        metavar="MIN,MAX",
        help="Clamp of the map's probability (as OctoMap), so new obstacles are still detected.",
    ),
    click.option(
        "--max-range",
        type=click.FloatRange(min=1),
        default=RiskMapConfig.max_range,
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
        default=RiskMapConfig.z_margin,
        show_default=True,
        help="The altitude axis extends this far (m) above the highest flight altitude.",
    ),
    click.option(
        "--footprint/--centre-only",
        default=True,
        show_default=True,
        help="Compare each cell with the depth at 5 points of its image footprint widened by the "
        "pose uncertainty (the centre and 4 around it) or, --centre-only, at its centre pixel only "
        "(the paper's method: ~2-3x faster, misses more obstacles at depth edges).",
    ),
    click.option(
        "--footprint-rank",
        type=click.IntRange(0, 3),
        default=RiskMapConfig.footprint_rank,
        show_default=True,
        help="With --footprint: the cell takes the RANK-th largest of its 5 sensor-model values "
        "(1: its most occupied ray; 2: two rays must agree, so one pixel of foreground depth "
        "bled across an occlusion edge cannot mark a free cell; 0: their weighted mean).",
    ),
    click.option(
        "--snapshot-every",
        type=click.FloatRange(min=0),
        default=RiskMapConfig.snapshot_every,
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
    "footprint_rank",
]


@handle_errors
def _make_config(**values) -> RiskMapConfig:
    """The config, with the command line's errors: a bad field exits 1 with one line naming its flag."""
    return RiskMapConfig(**values)


def riskmap_options(func):
    """Add the risk-map options; the command receives them as ``riskmap_opts: RiskMapConfig``."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        vals = {n: kwargs.pop(n) for n in _NAMES}
        return func(*args, riskmap_opts=_make_config(**vals), **kwargs)

    for opt in reversed(_OPTIONS):
        wrapper = opt(wrapper)
    return wrapper
