"""The table checks every TOML schema of pipebot makes, one line naming the key.

Config files (designer/config.py), scenarios (hil/robot/scenario.py) and sweep
specs (hil/sweep/spec.py) each raise their own error class; the wording of an
unknown, missing or mistyped key is the same in all of them.
"""
from __future__ import annotations

import difflib
from typing import Any, Iterable

from pipebot.common.errors import UserError, shown


def suggest(name: str, choices: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``choices``, or ``""``."""
    close = difflib.get_close_matches(name, list(choices), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


class TableChecks:
    """Checks of a parsed TOML table that raise ``error`` (a :class:`UserError`) with one line.

    Parameters
    ----------
    error : type
        The error class of the file kind (``ScenarioError``, ``SpecError``, ...).
    """

    def __init__(self, error: type[UserError]) -> None:
        self.error = error

    def known(self, where: str, table: dict[str, Any], allowed: Iterable[str]) -> None:
        """Every key of ``table`` is one of ``allowed``; else ``where.key: unknown key (did you mean ...)``."""
        allowed = list(allowed)
        for key in table:
            if key not in allowed:
                shown_key = key if key.isprintable() and len(key) <= 60 else shown(key)
                full = f"{where}.{shown_key}" if where else shown_key
                raise self.error(f"{full}: unknown key{suggest(key, allowed)}")

    def required(self, where: str, table: dict[str, Any], key: str | None = None) -> Any:
        """``table[key]`` (``key`` defaults to ``where``); else ``where: missing``."""
        key = key or where
        if key not in table:
            raise self.error(f"{where}: missing")
        return table[key]

    def table(self, where: str, value: Any) -> dict[str, Any]:
        """``value`` when it is a table; else ``where: must be a table, got ...``."""
        if not isinstance(value, dict):
            raise self.error(f"{where}: must be a table, got {shown(value)}")
        return value
