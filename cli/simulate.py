"""``uavnav simulate`` (declared; implemented by its issue)."""

import click

from .options import not_implemented


@click.command("simulate", context_settings={"ignore_unknown_options": True})
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def simulate(args) -> None:
    """Not implemented yet."""
    not_implemented("simulate")
