"""``uavnav build-riskmap`` (declared; implemented by its issue)."""

import click

from .options import not_implemented


@click.command("build-riskmap", context_settings={"ignore_unknown_options": True})
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def build_riskmap(args) -> None:
    """Not implemented yet."""
    not_implemented("build-riskmap")
