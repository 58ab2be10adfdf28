"""Exceptions raised by the library; the CLI turns them into one-line messages.

Library errors speak of the library's own names: a bad setting raises
:class:`ConfigError` with the parameter's ``field`` name (``"xi"``, ``"agl"``), and the
command line maps that field to its flag (``--xi``, ``--agl``) in ``cli/options.py``.
"""


class UavnavError(Exception):
    """Base class for errors caused by the user's input (bad file, bad option, no path)."""


class InputError(UavnavError):
    """An input file or argument is unreadable, inconsistent or out of range."""


class ConfigError(InputError):
    """A bad setting: ``field`` names the library parameter, ``reason`` says why.

    ``str(exc)`` is ``"field: reason"``; the CLI prints the flag instead of the field.
    """

    def __init__(self, field: str, reason: str):
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


class NoPathError(UavnavError):
    """A planner found no feasible path."""
