"""Exceptions raised by the library; the CLI turns them into one-line messages."""


class UavnavError(Exception):
    """Base class for errors caused by the user's input (bad file, bad option, no path)."""


class InputError(UavnavError):
    """An input file or argument is unreadable, inconsistent or out of range."""


class NoPathError(UavnavError):
    """A planner found no feasible path."""
