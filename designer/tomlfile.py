"""Parsing a TOML document and validating it, with one-line errors that name the source."""
from __future__ import annotations

import tomllib
from typing import Any, Callable, TypeVar

from designer.errors import UserError

T = TypeVar("T")


def parse_validated(text: str, source: str, validate: Callable[[dict[str, Any], str], T],
                    error: type[UserError]) -> T:
    """``validate(tomllib.loads(text), source)``; every failure is one ``error`` line prefixed by ``source``."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{source}: not valid TOML: {' '.join(str(exc).split())}") from None
    try:
        return validate(raw, source)
    except error as exc:
        raise error(f"{source}: {exc}") from None
