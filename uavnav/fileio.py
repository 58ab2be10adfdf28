"""Atomic file output: each output is written to a temporary beside its target, then renamed.

An existing output is never half-overwritten: either the new file appears whole or the
old one is left untouched. Inside an :class:`OutputSet` (``with OutputSet(inputs=...)``)
the renames of every output the block writes wait for the block's end, so a command's
outputs appear together or not at all::

    with OutputSet(inputs=[dem_path]):
        write_route(route_path, route)      # temporaries only ...
        plot_plan(png_path, dem, plan)      # ... a failure here leaves no new file
    # both renamed here

The set is the one mechanism every command uses; writers simply call :func:`atomic_path`
(or :func:`atomic_open`), which joins the set active in the current context.
"""

from __future__ import annotations

import contextlib
import contextvars
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from uavnav.errors import InputError

#: Marker in every temporary's name (``.NAME.uavnavPID.XXXX.tmp.EXT``), also ignored by git.
TMP_MARK = ".tmp"

_ACTIVE: contextvars.ContextVar[OutputSet | None] = contextvars.ContextVar("uavnav_output_set",
                                                                           default=None)


def _same_file(a: Path, b: Path) -> bool:
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def remove_stale_temporaries(path: Path) -> list[Path]:
    """Remove this tool's temporaries for ``path`` left by runs that no longer exist.

    A temporary's name carries its writer's process id (``.STEM.uavnavPID.XXXX.tmp.EXT``);
    one whose process is gone (killed with SIGKILL, a power cut) is removed, one of a run
    still going (the same output written concurrently) is left alone.
    """
    removed = []
    for tmp in path.parent.glob(f".{glob_escape(path.stem)}.uavnav*.*{TMP_MARK}*"):
        pid = tmp.name[len(path.stem) + 1:].split(".")[1].removeprefix("uavnav")
        if pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            removed.append(tmp)
    return removed


def glob_escape(text: str) -> str:
    return "".join(f"[{c}]" if c in "*?[]" else c for c in text)


def _make_temporary(path: Path, suffix: str | None) -> Path:
    suffix = path.suffix if suffix is None else suffix
    if path.parent.is_dir():
        remove_stale_temporaries(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.uavnav{os.getpid()}.", suffix=f"{TMP_MARK}{suffix}",
                               dir=path.parent)
    os.close(fd)
    # mkstemp creates 0600; give the output the permissions a plain open() would.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    return Path(tmp)


def _remove_temporary(tmp: Path) -> None:
    with contextlib.suppress(FileNotFoundError):
        tmp.unlink()
    # GDAL may leave sidecars (.aux.xml, .ovr) next to the temporary file.
    for side in tmp.parent.glob(tmp.name + ".*"):
        with contextlib.suppress(FileNotFoundError):
            side.unlink()


def _check_parents(path: Path) -> None:
    """Refuse a target whose nearest existing ancestor is not a directory (found before any work)."""
    p = path.parent
    while not p.exists():
        p = p.parent
    if not p.is_dir():
        raise InputError(f"{path}: {p} is a file, not a directory")


def check_output(path: str | os.PathLike) -> Path:
    """Check a future output now (before the work that makes it): the active set's rules, or its parents."""
    outputs = _ACTIVE.get()
    if outputs is not None:
        return outputs.check_target(path)
    _check_parents(Path(path))
    return Path(path)


def _make_parents(path: Path) -> list[Path]:
    """Create ``path.parent`` and its missing ancestors; return those created, deepest first."""
    created = []
    p = path.parent
    while not p.exists():
        created.append(p)
        p = p.parent
    path.parent.mkdir(parents=True, exist_ok=True)
    return created


class OutputSet:
    """The outputs of one run, renamed onto their targets together when the run succeeds.

    Parameters
    ----------
    inputs : iterable of paths
        The run's input files: an output that is one of them is refused
        (:class:`~uavnav.errors.InputError`) before anything is written.

    Use it as a context manager: on a normal exit every temporary is renamed onto its
    target (:meth:`commit`); on any exception, ``KeyboardInterrupt`` or ``SystemExit``
    included, every temporary is removed and the directories the set created are
    removed again (:meth:`abort`), so existing outputs stay byte-identical.
    """

    def __init__(self, inputs: Iterable[str | os.PathLike] = ()):
        self._inputs = [Path(p) for p in inputs if p is not None]
        self._pending: list[tuple[Path, Path]] = []  # (temporary, target)
        self._created_dirs: list[Path] = []
        self._token: contextvars.Token | None = None
        self._done = False

    def check_target(self, path: str | os.PathLike) -> Path:
        """Refuse an output that is an input of the run, or an output given twice."""
        path = Path(path)
        for p in self._inputs:
            if _same_file(path, p):
                raise InputError(f"{path}: the output would overwrite the input {p}")
        for _, target in self._pending:
            if _same_file(path, target):
                raise InputError(f"{path}: given more than once as an output")
        if path.is_dir():
            raise InputError(f"{path}: is a directory, expected a file name")
        _check_parents(path)
        return path

    def reserve(self, path: str | os.PathLike, suffix: str | None = None) -> Path:
        """A new temporary for ``path``, renamed onto it by :meth:`commit`."""
        if self._done:
            raise RuntimeError("output set already committed or aborted")
        path = self.check_target(path)
        self._created_dirs.extend(_make_parents(path))
        tmp = _make_temporary(path, suffix)
        self._pending.append((tmp, path))
        return tmp

    def discard(self, tmp: Path) -> None:
        """Drop one reserved temporary (its writer failed; the set will abort anyway)."""
        self._pending = [(t, p) for t, p in self._pending if t != tmp]
        _remove_temporary(tmp)

    @property
    def targets(self) -> list[Path]:
        return [p for _, p in self._pending]

    def commit(self) -> None:
        """Rename every temporary onto its target."""
        self._done = True
        for tmp, path in self._pending:
            os.replace(tmp, path)
        self._pending = []

    def abort(self) -> None:
        """Remove every temporary and the (empty) directories the set created."""
        self._done = True
        for tmp, _ in self._pending:
            _remove_temporary(tmp)
        self._pending = []
        for d in self._created_dirs:
            with contextlib.suppress(OSError):
                d.rmdir()

    def __enter__(self) -> OutputSet:
        self._token = _ACTIVE.set(self)
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        _ACTIVE.reset(self._token)
        if exc_type is None:
            self.commit()
        else:
            self.abort()
        return False


def active_output_set() -> OutputSet | None:
    """The :class:`OutputSet` of the current context, if any."""
    return _ACTIVE.get()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path in the target's directory; it becomes ``path`` on success.

    The temporary keeps the target's extension (drivers such as GDAL pick the format from
    it). Inside an :class:`OutputSet` the rename waits for the set's commit; otherwise it
    happens when the block ends. On an exception the temporary is removed and ``path`` is
    left as it was.
    """
    outputs = _ACTIVE.get()
    path = Path(path)
    if outputs is not None:
        tmp = outputs.reserve(path, suffix)
        try:
            yield tmp
        except BaseException:
            outputs.discard(tmp)
            raise
        return
    created = _make_parents(path)
    tmp = _make_temporary(path, suffix)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        _remove_temporary(tmp)
        for d in created:
            with contextlib.suppress(OSError):
                d.rmdir()
        raise


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", **kwargs) -> Iterator:
    """Open a temporary file for writing; it replaces ``path`` only if the block succeeds."""
    with atomic_path(path) as tmp, open(tmp, mode, **kwargs) as fh:
        yield fh


class AtomicSink:
    """Base of the per-frame sinks whose outputs are atomic: complete on :meth:`close`, or absent.

    Subclasses open their outputs on ``self._stack`` (an :class:`contextlib.ExitStack`,
    e.g. with :meth:`_open_output`), write per frame, and implement :meth:`close`, which
    finishes them and ends with ``self._stack.close()`` (the renames, or, inside an
    :class:`OutputSet`, their hand-over to the set). :meth:`abort`, or leaving a ``with``
    block on an exception, discards every output instead.
    """

    def __init__(self):
        self._stack = contextlib.ExitStack()
        self._closed = False

    def _open_output(self, path, mode: str = "wb"):
        """A file handle on a temporary beside ``path``; renamed onto it when the stack closes."""
        return self._stack.enter_context(atomic_open(path, mode))

    def close(self):
        raise NotImplementedError

    def abort(self) -> None:
        """Discard the partial outputs (nothing is written)."""
        if not self._closed:
            self._closed = True
            err = RuntimeError("aborted")
            self._stack.__exit__(RuntimeError, err, None)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False
