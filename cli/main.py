"""The ``uavnav`` command group (subcommands live one per module, like rasterio's ``rio``)."""

from __future__ import annotations

import click

from uavnav import __version__

from .build_riskmap import build_riskmap
from .plan_global import plan_global
from .plan_local import plan_local
from .simulate import simulate


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="uavnav")
def cli() -> None:
    """Vision-based navigation for a UAV, as a batch tool over logged data.

    \b
    Stages (each reads the files the previous one wrote):
      plan-global    DEM.tif       -> route.geojson   strategic planner (wavelets + A*)
      build-riskmap  flight.mcap   -> riskmap.tif     depth with variance + Bayesian risk map
      plan-local     riskmap.tif   -> local.geojson   tactical planner (dynamic programming)
      simulate       (world, seed) -> dem.tif, flight.mcap, truth  synthetic data with truth

    Units are metres, seconds and radians; map coordinates are in the DEM's projected
    CRS (x east, y north, z metres AMSL); lon/lat are WGS 84 degrees.
    """


cli.add_command(plan_global)
cli.add_command(build_riskmap)
cli.add_command(plan_local)
cli.add_command(simulate)
