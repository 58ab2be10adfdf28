"""Options and helpers shared by the subcommands (defined once, like rasterio's ``options``)."""

from __future__ import annotations

import functools
import sys

import click

from uavnav.errors import UavnavError


def handle_errors(func):
    """Turn library errors into one-line ``click.ClickException`` messages (exit code 1)."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except click.ClickException:
            raise
        except UavnavError as exc:
            raise click.ClickException(str(exc)) from None
        except MemoryError:
            raise click.ClickException("out of memory; try a coarser level or a smaller area") from None
        except OSError as exc:
            raise click.ClickException(f"{exc.filename or ''}: {exc.strerror or exc}".lstrip(": ")) from None

    return wrapper


def not_implemented(name: str):
    raise click.ClickException(f"{name}: not implemented yet")


def echo(msg: str) -> None:
    """Messages and summaries go to stderr; stdout stays free for data."""
    click.echo(msg, err=True)


def progress(iterable=None, length=None, label=None):
    """A progress bar on stderr (hidden when stderr is not a terminal)."""
    return click.progressbar(iterable, length=length, label=label, file=sys.stderr,
                             show_eta=True, show_pos=True)


output_opt = click.option("-o", "--output", type=click.Path(dir_okay=False), required=True,
                          help="Output file (written atomically).")
png_opt = click.option("--png", type=click.Path(dir_okay=False), default=None,
                       help="Also write a figure (PNG) to this path.")
seed_opt = click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")
