"""File helpers shared by the harness and the figures: strict JSON and a lock.

Writes go through :mod:`mapopt.storage` (``as_path``, ``atomic_write`` and ``file_mode``
are re-exported here), which refuses links planted below the output directory.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from mapopt.storage import UnsafePathError, as_path, atomic_write, file_mode, open_lock_file

__all__ = [
    "DirectoryBusy",
    "DirectoryLock",
    "UnsafePathError",
    "as_path",
    "atomic_write",
    "dumps_json",
    "file_mode",
    "loads_json",
]


def dumps_json(data: Any, **kwargs: Any) -> str:
    """``json.dumps`` for results: strict JSON (NaN and infinities refused, not written).

    A value that does not exist is written as ``null`` by its producer; a
    non-finite float reaching this point is a bug and raises ``ValueError``.
    """
    return json.dumps(data, allow_nan=False, **kwargs)


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"{name} is not valid JSON")


def loads_json(text: str) -> Any:
    """``json.loads`` that refuses the non-standard ``NaN``, ``Infinity`` and ``-Infinity``."""
    return json.loads(text, parse_constant=_refuse_constant)


class DirectoryBusy(ValueError):
    """Another process holds the lock of an output directory."""


class DirectoryLock:
    """One writer per directory: an exclusive ``flock`` on ``DIR/.lock``.

    The lock is taken without waiting: a second writer gets
    :class:`DirectoryBusy` naming the directory and the holder's process id.
    It is released by :meth:`release` (or leaving the ``with`` block) and by
    the operating system when the holding process ends, however it ends
    (``kill -9`` included), so a stale ``.lock`` file never blocks anyone.
    The file descriptor is not inherited by child processes. ``DIR/.lock`` must be a
    regular file with one link (:func:`mapopt.storage.open_lock_file`): anything else
    raises :class:`~mapopt.storage.UnsafePathError` (a ``ValueError``) and is left as it is.
    """

    NAME = ".lock"

    def __init__(self, directory: str | os.PathLike, root: str | os.PathLike | None = None) -> None:
        self.directory = Path(directory)
        self.path = self.directory / self.NAME
        # the walk to the lock starts here: no link below it is followed
        self.root = self.directory if root is None else Path(root)
        self._fd: int | None = None

    def acquire(self) -> DirectoryLock:
        """Take the lock or raise :class:`DirectoryBusy`; returns ``self``."""
        import fcntl

        if self._fd is not None:
            raise RuntimeError(f"{self.path} is already held by this lock")
        # a link (dangling or not) or a hard link at DIR/.lock is refused, not truncated
        fd = open_lock_file(self.path, root=self.root)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            raise DirectoryBusy(
                f"{self.directory} is being written by another process (pid {holder}); "
                "wait until it has finished or use another output directory"
            ) from None
        except BaseException:
            os.close(fd)
            raise
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        """Let the next writer in (the ``.lock`` file stays; it holds no state)."""
        import fcntl

        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    def __enter__(self) -> DirectoryLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()
