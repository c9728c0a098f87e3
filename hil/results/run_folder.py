"""Run folder names made from scenario names: a name never chooses a path.

A scenario file is someone else's text. Its ``name`` is shown to the user as written, but the folder a run writes
to under ``runs/`` is built from :func:`safe_slug` of it, which holds only ``[A-Za-z0-9._-]``, never starts with
a dot or a dash (no ``..``, no hidden folder, no option-like name), is never empty and is bounded in length: a
name of ``x/../../../../tmp/somewhere`` cannot climb out of ``runs/``, a NUL cannot reach ``mkdir``, and 300
characters cannot exceed the file system's 255-byte name limit.
"""
from __future__ import annotations

import hashlib
import re
import time
from pathlib import Path

from pipebot.common.fileio import writable_folder

MAX_SLUG_CHARS = 64
"""At most this many characters: with a time stamp and a transport the folder name stays far below 255 bytes."""

_UNSAFE = re.compile(r"(?:[^A-Za-z0-9._-]|\.\.+)+")  # two dots or more are unsafe too: no ".." anywhere


def safe_slug(name: str, max_chars: int = MAX_SLUG_CHARS) -> str:
    """A file-name-safe form of ``name``: one path component, never ``.`` or ``..``, never absolute.

    Parameters
    ----------
    name : str
        Any text (a scenario's name).
    max_chars : int
        Length bound, at least 16.

    Returns
    -------
    str
        ``name`` itself when it is already safe and short enough; otherwise every run of other characters becomes
        ``-``, leading dots and dashes go, and the result is cut to fit with 8 hex digits of the SHA-256 of
        ``name`` appended, so that two different names never share a folder by being cleaned alike.
    """
    if max_chars < 16:
        raise ValueError(f"max_chars must be at least 16, got {max_chars}")
    slug = re.sub("-{2,}", "-", _UNSAFE.sub("-", name)).lstrip(".-").rstrip("-")
    if slug == name and 0 < len(slug) <= max_chars:
        return slug
    tag = hashlib.sha256(name.encode("utf-8", "surrogatepass")).hexdigest()[:8]
    head = slug[:max_chars - len(tag) - 1].rstrip("-.")
    return f"{head}-{tag}" if head else f"run-{tag}"


def default_run_folder(name: str, transport: str, root: str | Path = "runs") -> Path:
    """``root/<YYYYmmdd-HHMMSS>-<safe name>-<transport>``: where ``pipebot hil`` writes a run without ``-o``."""
    return Path(root) / f"{time.strftime('%Y%m%d-%H%M%S')}-{safe_slug(name)}-{safe_slug(transport)}"


def make_run_folder(folder: str | Path, what: str = "the run folder", flag: str = "-o") -> Path:
    """``folder`` made (with its parents) and proved writable, before a run or a table starts.

    Raises
    ------
    UserError
        ``cannot write the run folder X: Read-only file system; choose another with -o``: one line and exit 2,
        as ``design``, ``generate`` and ``build`` say it, not a traceback and exit 1 (which CI reads as a
        failed check).
    """
    return writable_folder(Path(folder), what, flag)
