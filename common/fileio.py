"""Files in folders the user names: written whole, never through a link, read only when regular.

An output folder (``-o``) or a run folder someone else can write to may hold a symbolic link (or a hard link)
where pipebot writes or reads, say ``metrics.json -> ~/.bashrc`` or ``x.png -> /etc/passwd`` (issue 17).
Hence:

- :func:`write_atomic` writes a temporary file in the folder (created new, ``O_EXCL``: never a link) and
  renames it over the name: a link at the name is replaced, its target untouched, and a reader never
  sees half a file;
- :func:`open_new` is for files written as a run goes (trajectories, CAN logs, frame logs): whatever is at
  the name (a file, a link) is removed and a new file created with ``O_EXCL | O_NOFOLLOW``;
- :func:`read_regular` opens with ``O_NOFOLLOW | O_NONBLOCK``, reads only a regular file (not a FIFO, a
  device such as /dev/zero, a folder) and at most a stated size;
- :func:`writable_folder` makes an output folder and proves it can be written, so that a read-only mount
  or a path under a file is one line (:class:`~pipebot.common.errors.UserError`, exit 2) before any work,
  not a traceback and exit 1 (which CI reads as "a check failed").

Only the last component of a path is protected: the folders above it are the ones the user named.
"""
from __future__ import annotations

import os
import secrets
import stat
import tempfile
from pathlib import Path
from typing import IO, Any

from pipebot.common.errors import UserError

_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)


class NotARegularFile(OSError):
    """A path that is a link, a device, a FIFO or a folder, or a file larger than the reader allows."""


def write_atomic(path: Path, text: str | bytes) -> None:
    """Write ``text`` to ``path`` through a new temporary file in its folder and a rename.

    A symbolic or hard link at ``path`` is replaced by the new file (its target is not written); the folder
    is created if missing. The file gets mode 0666 less the umask, as ``open`` would give it.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = text.encode() if isinstance(text, str) else bytes(text)
    fd, tmp = _new_temporary(path)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _new_temporary(path: Path) -> tuple[int, Path]:
    """A file created now beside ``path`` (``O_EXCL | O_NOFOLLOW``, mode 0666 less the umask, as ``open``
    gives; not ``mkstemp``'s 0600, and no change of the process-wide umask, which threads share)."""
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW | _CLOEXEC, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(17, "no free temporary name", str(path))


def open_new(path: Path, mode: str = "w", **kwargs: Any) -> IO:
    """``open(path, mode)`` for writing, on a file created now: never through a link placed at ``path``.

    Whatever is at ``path`` and is not a folder (a file, a symbolic or hard link) is removed first, then the
    file is created with ``O_CREAT | O_EXCL | O_NOFOLLOW``: if something takes the name in between, this fails
    (``FileExistsError``) instead of writing through it.

    Parameters
    ----------
    mode : str
        ``"w"`` or ``"wb"``; ``kwargs`` go to ``os.fdopen`` (``newline``, ``buffering``, ...).
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"open_new writes a new file: mode {mode!r} is not 'w' or 'wb'")
    path = Path(path)
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        pass
    else:
        if stat.S_ISDIR(st.st_mode):
            raise IsADirectoryError(21, "Is a directory", str(path))
        os.unlink(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW | _CLOEXEC, 0o666)
    try:
        return os.fdopen(fd, mode, **kwargs)
    except BaseException:
        os.close(fd)
        raise


def read_regular(path: Path, max_bytes: int) -> bytes:
    """The bytes of ``path`` if it is a regular file (not a link) of at most ``max_bytes``.

    Raises
    ------
    NotARegularFile
        A symbolic link, a device, a FIFO, a socket or a folder at ``path``, or a file over ``max_bytes``
        (the message says which, in a few words).
    OSError
        The file cannot be opened or read (missing, no permission).
    """
    try:
        fd = os.open(path, os.O_RDONLY | _NOFOLLOW | os.O_NONBLOCK | _CLOEXEC)
    except OSError as exc:
        if os.path.islink(path):  # ELOOP from O_NOFOLLOW
            raise NotARegularFile(exc.errno, "a symbolic link, not read", str(path)) from None
        raise
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(f.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise NotARegularFile(0, "not a regular file, not read", str(path))
        if st.st_size > max_bytes:
            raise NotARegularFile(0, f"{st.st_size} bytes, over the {max_bytes} read here", str(path))
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:  # it grew after the fstat
        raise NotARegularFile(0, f"over the {max_bytes} bytes read here", str(path))
    return data


def cannot_write(path: Path, exc: OSError, what: str = "the run folder", flag: str = "-o") -> UserError:
    """The one line for an output that cannot be written: ``cannot write WHAT PATH: REASON; choose another with -o``."""
    reason = exc.strerror or exc.__class__.__name__
    return UserError(f"cannot write {what} {path}: {reason}; choose another with {flag}")


def writable_folder(folder: Path, what: str = "the run folder", flag: str = "-o") -> Path:
    """Make ``folder`` (and its parents) and prove it can be written: a file is created in it and removed.

    Raises
    ------
    UserError
        ``cannot write the run folder X: Read-only file system; choose another with -o`` (a read-only mount,
        a path under a file, no permission, a full disk).
    """
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".pipebot-write-probe.", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise cannot_write(folder, exc, what, flag) from None
    return folder
