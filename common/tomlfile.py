"""Reading a TOML document from a file and validating it, with one-line errors that name the source.

Everything here may be fed a stranger's file: a directory, a device, a FIFO, 50 MB of junk, bytes that are not
UTF-8, arrays nested a thousand deep. Each of those is one ``error`` line naming the file, never a traceback.
"""
from __future__ import annotations

import os
import stat
import tomllib
from pathlib import Path
from typing import Any, Callable, TypeVar

from pipebot.common.errors import UserError

T = TypeVar("T")


def read_text(path: str | Path, what: str, error: type[UserError], max_bytes: int, missing: str = "") -> str:
    """The UTF-8 text of a regular file of at most ``max_bytes`` bytes.

    Parameters
    ----------
    path : str or Path
        The file.
    what : str
        What it should be, for messages ("config file", "scenario file").
    error : type of UserError
        The exception raised, with one line naming ``path`` and the problem.
    max_bytes : int
        Larger files are refused before they are read (the read itself is bounded too, so a file that grows
        while it is read, or a device that reports size 0, cannot exceed it).
    missing : str
        Appended to the message for a file that does not exist (a hint such as how to start one).

    Returns
    -------
    str

    Raises
    ------
    error
        Missing, not a regular file (a directory, a FIFO that would block the open, a device), unreadable,
        larger than ``max_bytes`` or not UTF-8 (TOML is UTF-8 by definition).
    """
    p = Path(path)
    name = _short(p)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise error(f"{name}: no such {what}{missing}") from None
    except (OSError, ValueError) as exc:  # ValueError: an embedded NUL; OSError: a name too long, a loop ...
        raise error(f"{name}: cannot read the {what} ({_reason(exc)})") from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{name}: is a directory, not a {what}")
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{name}: is not a regular file (a device, FIFO or socket), not a {what}")
    if st.st_size > max_bytes:
        raise error(f"{name}: {_size(st.st_size)} is too large for a {what} (at most {_size(max_bytes)})")
    try:
        with open(p, "rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as exc:
        raise error(f"{name}: cannot read the {what} ({_reason(exc)})") from None
    if len(data) > max_bytes:
        raise error(f"{name}: more than {_size(max_bytes)}, too large for a {what}")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{name}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); "
                    f"a TOML file is UTF-8") from None


def parse_validated(text: str, source: str, validate: Callable[[dict[str, Any], str], T],
                    error: type[UserError]) -> T:
    """``validate(tomllib.loads(text), source)``; every failure is one ``error`` line prefixed by ``source``.

    tomllib parses nested arrays and inline tables by recursion: a document nested about 300 deep or more
    exhausts Python's stack and raises RecursionError, which is caught here and told as one line.
    """
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{source}: not valid TOML: {' '.join(str(exc).split())}") from None
    except ValueError as exc:  # int() inside tomllib refuses literals of over 4300 digits (sys.get_int_max_str_digits)
        what = "an integer literal of more than 4300 digits" if "digits" in str(exc) else " ".join(str(exc).split())
        raise error(f"{source}: not valid here: {what}") from None
    except RecursionError:
        raise error(f"{source}: not valid here: arrays or inline tables nested too deep for the TOML parser") from None
    try:
        return validate(raw, source)
    except error as exc:
        raise error(f"{source}: {exc}") from None


def _reason(exc: BaseException) -> str:
    return getattr(exc, "strerror", None) or exc.__class__.__name__


def _size(n: int) -> str:
    return f"{n / 2**20:.3g} MiB" if n >= 2**20 else f"{n} bytes"


def _short(p: Path, limit: int = 80) -> str:
    """A path for a message, cut to ``limit`` characters (a 5,000-character name would swamp the line)."""
    s = repr(str(p))[1:-1]
    return s if len(s) <= limit else s[:limit - 3] + "..."
