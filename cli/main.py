"""The ``uavnav`` command group (subcommands live one per module, like rasterio's ``rio``)."""

from __future__ import annotations

import importlib
import signal
import sys

import click

from uavnav import __version__

# name -> (module, function); imported only when the subcommand runs, so that one
# stage does not pay for the imports (numba, scipy, OpenCV) of the others.
_COMMANDS = {
    "plan-global": ("plan_global", "plan_global"),
    "build-riskmap": ("build_riskmap", "build_riskmap"),
    "plan-local": ("plan_local", "plan_local"),
    "simulate": ("simulate", "simulate"),
    "merge-riskmaps": ("merge_riskmaps", "merge_riskmaps"),
    "fly": ("fly", "fly"),
}


class LazyGroup(click.Group):
    """A click group whose subcommands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(_COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in _COMMANDS:
            return None
        module, attr = _COMMANDS[cmd_name]
        return getattr(importlib.import_module(f"{__package__}.{module}"), attr)

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        """Every failure is one ``Error:`` line on stderr: usage errors too (exit 1, not click's 2).

        SIGTERM is handled like Ctrl-C: the running command unwinds, so its output set is
        discarded (no new file, no temporary left) before the process exits 128 + signal.
        """
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        received = []

        def on_signal(signum, frame):
            received.append(signum)
            raise KeyboardInterrupt

        previous = signal.signal(signal.SIGTERM, on_signal)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click.exceptions.Exit as exc:
            sys.exit(exc.exit_code)
        except click.ClickException as exc:
            click.echo(f"Error: {_one_line(exc.format_message())}", err=True)
            sys.exit(1)
        except click.Abort:
            signum = received[0] if received else signal.SIGINT
            click.echo(f"Error: interrupted by {signal.Signals(signum).name}; no output was written",
                       err=True)
            sys.exit(128 + signum)
        finally:
            signal.signal(signal.SIGTERM, previous)
        sys.exit(rv if isinstance(rv, int) else 0)


def _one_line(msg: str) -> str:
    return " ".join(msg.split())


@click.group(cls=LazyGroup,
             context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="uavnav")
def cli() -> None:
    """Vision-based navigation for a UAV, as a batch tool over logged data.

    \b
    Stages (each reads the files the previous one wrote):
      plan-global    DEM.tif       -> route.geojson   strategic planner (wavelets + A*)
      build-riskmap  flight.mcap   -> riskmap.tif     depth with variance + Bayesian risk map
      plan-local     riskmap.tif   -> local.geojson   tactical planner (dynamic programming)
      simulate       (world, seed) -> dem.tif, flight.mcap, truth  synthetic data with truth
      merge-riskmaps OUTDIR ...    -> riskmap.tif     maps built separately, merged exactly
      fly            (world, route) -> flight.mcap, riskmap.tif, fly.json  closed loop in the simulator

    Units are metres, seconds and radians; map coordinates are in the DEM's projected
    CRS (x east, y north, z metres AMSL); lon/lat are WGS 84 degrees.
    """



if __name__ == "__main__":  # python -m uavnav.cli.main
    cli()
