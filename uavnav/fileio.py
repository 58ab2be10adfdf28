"""Atomic file output: write to a temporary file beside the target, then rename.

An existing output is never half-overwritten: either the new file appears whole
or the old one is left untouched.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path in the target's directory; rename it onto ``path`` on success.

    The temporary file keeps the target's extension (drivers such as GDAL pick the
    format from it). On an exception the temporary file is removed and ``path`` is
    left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = path.suffix if suffix is None else suffix
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{suffix}", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    # mkstemp creates 0600; give the output the permissions a plain open() would.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        # GDAL may leave sidecars (.aux.xml) next to the temporary file.
        for side in path.parent.glob(tmp_path.name + ".*"):
            with contextlib.suppress(FileNotFoundError):
                side.unlink()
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
    finishes them and ends with ``self._stack.close()`` (the renames). :meth:`abort`, or
    leaving a ``with`` block on an exception, discards every output instead.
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
