"""``uavnav plan-global`` (declared; implemented by its issue)."""

import click

from .options import not_implemented


@click.command("plan-global", context_settings={"ignore_unknown_options": True})
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def plan_global(args) -> None:
    """Not implemented yet."""
    not_implemented("plan-global")
