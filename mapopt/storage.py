"""Writing files under a root directory without following links planted inside it.

Every file the library writes (run records, summaries, figures, checkpoints, the
lock of an output directory) goes through this module. The root (``--out``, a
checkpoint's directory) is the caller's choice and is opened as given; below it,
every directory is opened with ``O_NOFOLLOW`` relative to its parent's
descriptor, files are created with ``O_CREAT | O_EXCL | O_NOFOLLOW`` under a
random name and renamed into place through the same descriptor. So a symbolic
link planted anywhere below the root (a dangling one included) is refused rather
than followed, no file outside the root is opened for writing, and swapping a
directory for a link while a write is under way changes nothing: each step acts
on the descriptor it already holds. A rename replaces a directory entry, never
what a link or a second hard link points at, so a planted final name is replaced,
not written through. The one file opened in place, the lock, must be a regular
file with a single link.

>>> import tempfile
>>> root = Path(tempfile.mkdtemp())
>>> atomic_write(root / "a" / "b.txt", lambda f: f.write(b"hi"), root=root)
>>> (root / "a" / "b.txt").read_bytes()
b'hi'
>>> (root / "c").symlink_to(root / "a")
>>> atomic_write(root / "c" / "d.txt", lambda f: f.write(b"x"), root=root)
Traceback (most recent call last):
...
mapopt.storage.UnsafePathError: ... is a symbolic link; refusing to write through it
"""

from __future__ import annotations

import os
import secrets
import stat
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from mapopt.validation import invalid, invalid_type

__all__ = [
    "UnsafePathError",
    "as_path",
    "atomic_write",
    "file_mode",
    "make_directory",
    "open_lock_file",
]

_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC
_NEW_FILE_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC


class UnsafePathError(ValueError):
    """A path below a write root that is a link, not a directory, or leaves the root."""


def file_mode() -> int:
    """0o666 less the umask: the mode ``open`` would give a new file."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def _parts(root: Path, directory: Path) -> tuple[str, ...]:
    """The components of ``directory`` below ``root`` (lexically; ``..`` refused)."""
    try:
        rel = directory.relative_to(root)
    except ValueError:
        raise UnsafePathError(f"path {directory} is not inside root {root}") from None
    parts = rel.parts
    if any(p in ("..", "") for p in parts):
        raise UnsafePathError(f"path {directory} leaves root {root} ('..' in the path)")
    return tuple(p for p in parts if p != ".")


@contextmanager
def _directory_fd(root: Path, parts: tuple[str, ...], create: bool = True) -> Iterator[int]:
    """A descriptor of ``root/parts...``, each component below ``root`` a real directory.

    ``root`` itself is opened as given (it may be a link the user made on purpose) and
    created with its parents if missing.
    """
    if create:
        root.mkdir(parents=True, exist_ok=True)
    fd = os.open(root, _DIR_FLAGS)
    try:
        here = root
        for part in parts:
            here = here / part
            if create:
                try:
                    os.mkdir(part, 0o777, dir_fd=fd)
                except FileExistsError:
                    pass
            try:
                child = os.open(part, _DIR_FLAGS | os.O_NOFOLLOW, dir_fd=fd)
            except OSError as err:
                try:
                    info = os.stat(part, dir_fd=fd, follow_symlinks=False)
                except OSError:  # gone again (a race) or unreadable
                    raise UnsafePathError(
                        f"path {here} cannot be opened ({err.strerror})"
                    ) from None
                if stat.S_ISLNK(info.st_mode):
                    raise UnsafePathError(
                        f"path {here} is a symbolic link; refusing to write through it"
                    ) from None
                raise UnsafePathError(f"path {here} is not a directory ({err.strerror})") from None
            os.close(fd)
            fd = child
        yield fd
    finally:
        os.close(fd)


def as_path(name: str, value: Any) -> Path:
    """``value`` (a ``str`` or ``os.PathLike``, not empty) as a :class:`~pathlib.Path`; a
    ``TypeError`` naming ``name`` for another type, a ``ValueError`` for an empty path
    (``Path("")`` would silently mean the working directory).

    >>> as_path("out_dir", "runs")
    PosixPath('runs')
    >>> as_path("out_dir", 1.5)
    Traceback (most recent call last):
    ...
    TypeError: out_dir=1.5 is invalid: must be a path (a str or os.PathLike)
    """
    if not isinstance(name, str) or not name:
        raise invalid_type("name", name, "the argument's name (a non-empty str)")
    if not isinstance(value, str | os.PathLike):
        raise invalid_type(name, value, "a path (a str or os.PathLike)")
    text = os.fspath(value)
    if not isinstance(text, str):  # a bytes path
        raise invalid_type(name, value, "a path (a str or os.PathLike of str)")
    if text == "" or "\x00" in text:
        raise invalid(name, value, "a non-empty path without NUL characters")
    return Path(text)


def _split(path: Any, root: Any) -> tuple[Path, Path, tuple[str, ...]]:
    """(path, base, parts): the checked path, the directory the walk starts from (``root``,
    default the path's own directory) and the components between them."""
    path = as_path("path", path)
    if path.name in ("", ".", ".."):
        raise UnsafePathError(f"path {path} does not name a file")
    base = path.parent if root is None else as_path("root", root)
    return path, base, _parts(base, path.parent)


def make_directory(path: str | os.PathLike, root: str | os.PathLike | None = None) -> Path:
    """Create the directory ``path`` (and those between ``root`` and it), refusing links
    below ``root`` (default: only ``path``'s last component is checked)."""
    path = as_path("path", path)
    base = path.parent if root is None else as_path("root", root)
    parts = _parts(base, path)
    with _directory_fd(base, parts):
        pass
    return path


def atomic_write(
    path: str | os.PathLike,
    write: Callable[[IO[Any]], None],
    binary: bool = True,
    *,
    root: str | os.PathLike | None = None,
) -> None:
    """Write ``path`` through ``write(file)`` into a new temporary file beside it, then
    rename it into place: a reader sees the old file or the whole new one, never a part.

    ``root``: the directory the write must stay in (default ``path``'s own directory);
    the directories between it and ``path`` are created, and a link among them, or at
    the temporary's name, raises :class:`UnsafePathError`.
    """
    if not callable(write):
        raise TypeError(f"write={write!r} is invalid: must be a callable taking the open file")
    if not isinstance(binary, bool):
        raise TypeError(f"binary={binary!r} is invalid: must be True or False")
    path, base, parts = _split(path, root)
    with _directory_fd(base, parts) as dir_fd:
        tmp, fd = _new_temporary(path, dir_fd)
        try:
            mode = "wb" if binary else "w"
            with os.fdopen(fd, mode, **({} if binary else {"newline": ""})) as f:
                write(f)
                f.flush()
                os.fsync(f.fileno())  # on disk before the rename: a crash leaves old or new
            try:
                os.replace(tmp, path.name, src_dir_fd=dir_fd, dst_dir_fd=dir_fd)
            except (IsADirectoryError, NotADirectoryError) as err:
                # a directory planted at the final name cannot be replaced by a file
                raise UnsafePathError(f"path {path} cannot be replaced ({err.strerror})") from None
        except BaseException:
            try:
                os.unlink(tmp, dir_fd=dir_fd)
            except FileNotFoundError:
                pass
            raise


TEMPORARY_TRIES = 100
"""Random temporary names tried before giving up (each is refused only if it exists)."""


def _new_temporary(path: Path, dir_fd: int) -> tuple[str, int]:
    """(name, descriptor) of a new file beside ``path``: a random name opened with
    ``O_CREAT | O_EXCL | O_NOFOLLOW``, so an existing entry (a planted link above all)
    is never opened; another name is drawn when one exists, as ``mkstemp`` does."""
    for _ in range(TEMPORARY_TRIES):
        tmp = f".{path.name}.{secrets.token_hex(8)}.tmp"
        try:
            return tmp, os.open(tmp, _NEW_FILE_FLAGS, file_mode(), dir_fd=dir_fd)
        except FileExistsError:
            continue
    raise UnsafePathError(
        f"no free temporary name beside path {path} after {TEMPORARY_TRIES} tries; "
        "refusing to write"
    )


def open_lock_file(path: str | os.PathLike, root: str | os.PathLike | None = None) -> int:
    """A read-write descriptor of ``path`` (created if missing, not inherited by children),
    refused unless it is a regular file with one link: a symbolic link (dangling or not)
    or a second hard link would let a write to the lock reach another file."""
    path, base, parts = _split(path, root)
    with _directory_fd(base, parts) as dir_fd:
        # O_NONBLOCK: a FIFO planted there must not hang the open (refused below)
        flags = os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK
        try:
            fd = os.open(path.name, flags, file_mode(), dir_fd=dir_fd)
        except OSError as err:
            try:
                info = os.stat(path.name, dir_fd=dir_fd, follow_symlinks=False)
            except OSError:
                raise UnsafePathError(f"path {path} cannot be opened ({err.strerror})") from None
            if stat.S_ISLNK(info.st_mode):
                raise UnsafePathError(
                    f"path {path} is a symbolic link; refusing to write through it"
                ) from None
            raise UnsafePathError(f"path {path} cannot be opened ({err.strerror})") from None
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1:
        os.close(fd)
        what = "not a regular file" if not stat.S_ISREG(info.st_mode) else "a hard link"
        raise UnsafePathError(f"path {path} is {what}; refusing to write through it")
    return fd
