"""Options and helpers shared by the subcommands (defined once, like rasterio's ``options``)."""

from __future__ import annotations

import functools
import re
import sys
import time
from collections.abc import Callable, Mapping

import click

from uavnav.errors import ConfigError, UavnavError


def flag_for(field: str, flags: Mapping[str, str] | None = None) -> str:
    """The command-line flag of a library field: ``flags[field]`` or ``--field-name``."""
    if flags and field in flags:
        return flags[field]
    return "--" + field.replace("_", "-")


def handle_errors(func: Callable | None = None, *, flags: Mapping[str, str] | None = None):
    """Turn library errors into one-line ``click.ClickException`` messages (exit code 1).

    A :class:`~uavnav.errors.ConfigError` names a library field; the message names the
    command's flag for it (``flags`` maps the fields whose flag is not ``--field-name``).
    Use bare (``@handle_errors``) or with a mapping (``@handle_errors(flags={...})``).
    """
    if func is None:
        return functools.partial(handle_errors, flags=flags)

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except click.ClickException:
            raise
        except ConfigError as exc:
            raise click.ClickException(f"{flag_for(exc.field, flags)}: {exc.reason}") from None
        except UavnavError as exc:
            raise click.ClickException(str(exc)) from None
        except MemoryError:
            raise click.ClickException("out of memory; try a coarser level or a smaller area") from None
        except OSError as exc:
            msg = f"{exc.filename or ''}: {exc.strerror or exc}".lstrip(": ")
            raise click.ClickException(user_paths(msg)) from None

    return wrapper


_TEMPORARY = re.compile(r"\.([^/\s]+?)\.uavnav\d+\.[^./\s]+\.tmp(\.[^/\s:]+)?")


def user_paths(msg: str) -> str:
    """Name the user's output, never its temporary (``.riskmap.uavnav1.ab.tmp.tif`` -> ``riskmap.tif``)."""
    return _TEMPORARY.sub(lambda m: m.group(1) + (m.group(2) or ""), msg)


QUIET, NORMAL, VERBOSE = 0, 1, 2
_VERBOSITY_KEY = "uavnav.verbosity"


def verbosity() -> int:
    """The running command's verbosity (:data:`QUIET`, :data:`NORMAL`, :data:`VERBOSE`), from its context."""
    ctx = click.get_current_context(silent=True)
    return NORMAL if ctx is None else ctx.find_root().meta.get(_VERBOSITY_KEY, NORMAL)


def verbosity_options(func):
    """``-q/--quiet`` and ``-v/--verbose`` for a command (one line per command module).

    Quiet: no progress and no summaries, only warnings and the ``Error:`` line. Verbose:
    progress lines every second instead of every 5 s when stderr is not a terminal.
    """

    @functools.wraps(func)
    def wrapper(*args, quiet: bool, verbose: bool, **kwargs):
        if quiet and verbose:
            raise click.UsageError("-q/--quiet and -v/--verbose exclude each other")
        level = QUIET if quiet else VERBOSE if verbose else NORMAL
        click.get_current_context().find_root().meta[_VERBOSITY_KEY] = level
        return func(*args, **kwargs)

    wrapper = click.option("-v", "--verbose", is_flag=True,
                           help="More progress lines (every second when stderr is not a terminal).")(wrapper)
    return click.option("-q", "--quiet", is_flag=True,
                        help="No progress and no summary on stderr; warnings and errors only.")(wrapper)


def echo(msg: str) -> None:
    """Messages and summaries go to stderr (with -q only warnings); stdout stays free for data."""
    if verbosity() > QUIET or msg.startswith("warning"):
        click.echo(msg, err=True)


class LineProgress:
    """Progress for logs (stderr not a terminal): a line every ``every`` s with the items done,
    the rate and the ETA, and one at the end; the interface of ``click.progressbar``."""

    def __init__(self, iterable=None, length=None, label=None, every: float = 5.0, unit: str = "frames",
                 file=None, clock=time.monotonic):
        self.iterable = iterable
        self.length = length if length is not None else (len(iterable) if hasattr(iterable, "__len__")
                                                          else None)
        self.label = label or "progress"
        self.every, self.unit, self.file, self.clock = every, unit, file or sys.stderr, clock
        self.pos = 0
        self._t0 = self._last = clock()

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is None and self.pos:
            self._line(final=True)

    def __iter__(self):
        for item in self.iterable:
            yield item
            self.update(1)

    def update(self, n: int = 1) -> None:
        self.pos += n
        now = self.clock()
        if now - self._last >= self.every:
            self._last = now
            self._line()

    def _line(self, final: bool = False) -> None:
        dt = max(self.clock() - self._t0, 1e-9)
        rate = self.pos / dt
        total = f"/{self.length}" if self.length else ""
        parts = [f"{self.label}: {self.pos}{total} {self.unit}", f"{rate:.1f} {self.unit}/s"]
        if final:
            parts.append(f"done in {dt:.1f} s")
        elif self.length and rate > 0:
            parts.append(f"ETA {max(self.length - self.pos, 0) / rate:.0f} s")
        print(", ".join(parts), file=self.file, flush=True)


class _NoProgress(LineProgress):
    def _line(self, final: bool = False) -> None:
        pass


def progress(iterable=None, length=None, label=None, unit: str = "frames"):
    """Progress on stderr: a bar with ETA on a terminal, else :class:`LineProgress` lines
    (every 5 s, every 1 s with -v); nothing with -q. Use as a context manager."""
    level = verbosity()
    if level == QUIET:
        return _NoProgress(iterable, length, label)
    if sys.stderr.isatty():
        return click.progressbar(iterable, length=length, label=label, file=sys.stderr,
                                 show_eta=True, show_pos=True)
    return LineProgress(iterable, length, label, every=1.0 if level == VERBOSE else 5.0, unit=unit)


def parse_floats(text: str | None, flag: str, counts: tuple[int, ...] | None = None,
                 what: str | None = None) -> tuple[float, ...] | None:
    """``"1,2.5,3"`` -> ``(1.0, 2.5, 3.0)``; ``counts`` lists the allowed lengths."""
    if text is None:
        return None
    n = "" if counts is None else " or ".join(str(c) for c in counts) + " "
    expected = f"must be {n}comma-separated numbers" + (f" ({what})" if what else "")
    try:
        vals = tuple(float(v) for v in str(text).split(","))
    except ValueError:
        raise click.BadParameter(f"{expected}, got {text!r}", param_hint=flag) from None
    if counts is not None and len(vals) not in counts:
        raise click.BadParameter(f"{expected}, got {text!r}", param_hint=flag)
    return vals


def floats_callback(counts: tuple[int, ...] | None = None, what: str | None = None):
    """A click callback parsing a comma-separated list of numbers (see :func:`parse_floats`)."""

    def callback(ctx, param, value):
        return parse_floats(value, "--" + param.name.replace("_", "-"), counts, what)

    return callback


output_opt = click.option("-o", "--output", type=click.Path(dir_okay=False), required=True,
                          help="Output file (written atomically).")
png_opt = click.option("--png", type=click.Path(dir_okay=False), default=None,
                       help="Also write a figure (PNG) to this path.")
gpkg_opt = click.option("--gpkg", type=click.Path(dir_okay=False), default=None,
                        help="Also write the GeoJSON's features as a GeoPackage: one named layer per kind "
                             "(path, waypoint, path_vertex, ...), WGS 84, one type per field.")
seed_opt = click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")


def agl_opt(default: float | None, help: str, type=float):
    """``--agl``: height above ground level, metres (each command says above what)."""
    return click.option("--agl", type=type, default=default, show_default=default is not None, help=help)


def geoid_offset_opt(default: float | None, help: str):
    """``--geoid-offset N``: geoid undulation, metres (ellipsoidal height = orthometric + N)."""
    return click.option("--geoid-offset", type=float, default=default, show_default=default is not None,
                        metavar="N", help=help)


def route_opt(help: str, required: bool = False, exists: bool = False):
    """``--route route.geojson`` (from plan-global), passed as ``route_path``."""
    return click.option("--route", "route_path", required=required,
                        type=click.Path(exists=exists, dir_okay=False), default=None, help=help)


def mission_options(func=None, *, cruise_speed: bool = True):
    """``--firmware``, ``--vehicle``, ``--altitude-frame``, ``--end`` (and ``--cruise-speed``) of a mission.

    The command receives them as ``mission: MissionSettings`` (see :mod:`uavnav.io.missions`).
    ``cruise_speed=False``: the command declares ``--cruise-speed`` itself (and passes it on).
    """
    if func is None:
        return functools.partial(mission_options, cruise_speed=cruise_speed)
    from uavnav.io.missions import ENDS, FIRMWARE, QGC_ALT_MODE, VEHICLE

    names = ["firmware", "vehicle", "altitude_frame", "end"] + (["cruise_speed"] if cruise_speed else [])

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        from uavnav.io.missions import MissionSettings

        vals = {n: kwargs.pop(n) for n in names}
        if not cruise_speed:
            vals["cruise_speed"] = kwargs["cruise_speed"]
        return func(*args, mission=MissionSettings(**vals), **kwargs)

    opts = [
        click.option("--firmware", type=click.Choice(list(FIRMWARE)), default="px4", show_default=True,
                     help="Autopilot the mission files are for (.plan firmwareType)."),
        click.option("--vehicle", type=click.Choice(list(VEHICLE)), default="multirotor", show_default=True,
                     help="Vehicle class (.plan vehicleType; VTOL take-off/landing items for vtol)."),
        click.option("--altitude-frame", type=click.Choice(list(QGC_ALT_MODE)), default="amsl",
                     show_default=True,
                     help="Mission altitudes: amsl (absolute, MAV_FRAME_GLOBAL), relative (above home = "
                          "the ground at the start) or terrain (above the DEM under each item, like QGC)."),
        click.option("--end", type=click.Choice(list(ENDS)), default="rtl", show_default=True,
                     help="Last mission item: return to launch, land at the goal, or loiter there."),
    ]
    if cruise_speed:
        opts.append(click.option("--cruise-speed", type=float, default=10.0, show_default=True,
                                 help="Cruise speed written to the mission (DO_CHANGE_SPEED), m/s."))
    for opt in reversed(opts):
        wrapper = opt(wrapper)
    return wrapper
