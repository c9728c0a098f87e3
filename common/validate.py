"""The one set of rules every TOML schema of pipebot checks its values with, and their one wording.

Config files (designer/config.py), scenarios (hil/contract/scenario_schema.py), their faults
(hil/contract/fault_schema.py) and sweep specs (hil/contract/sweep_schema.py) each raise their own error
class, with one line naming the key; what is checked, and how the line says it, is written here once:

* a table: ``where.key: unknown key (did you mean 'x'?)``, ``where: missing``, ``where: must be a table``;
* a number is an int or a float, never a bool, and finite as a float (an integer beyond the float range,
  ``10**400``, is not): ``must be a number``, ``must be finite``;
* a range is said as docs/config.md's range column says it: ``must be from -180 to 180``,
  ``must be > 0 and at most 600 s (10 minutes)``, ``must be >= 0``, and for an integer
  ``must be an integer from 0 to 1000``;
* a text is a string of bounded length, printable where it is shown in a line: ``must be a string``,
  ``must be at most 2000 characters``, ``must be printable characters``;
* a choice: ``must be one of a, b, got 'c'``;
* every value a message shows goes through :func:`pipebot.common.errors.shown` (a 5000-digit integer or a
  50 MB string cannot make the message the problem), every key through :func:`key_shown`.
"""
from __future__ import annotations

import difflib
import math
from typing import Any, Iterable, Sequence, TypeVar

from pipebot.common.errors import UserError, shown

T = TypeVar("T")


def suggest(name: str, choices: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``choices``, or ``""``."""
    close = difflib.get_close_matches(name, list(choices), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def key_shown(key: str) -> str:
    """A key as the file spells it, or its bounded repr when it is long or holds control characters."""
    return key if key.isprintable() and len(key) <= 60 else shown(key)


def _figure(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def span(lo: float | None = None, hi: float | None = None, *, low_open: bool = False, integer: bool = False,
         unit: str = "", why: str = "") -> str:
    """What a range accepts, as a message says it after "must be".

    Parameters
    ----------
    lo, hi : float or int, optional
        The bounds; None for none on that side. ``hi`` is always inclusive.
    low_open : bool
        ``lo`` itself is refused (``> lo`` rather than ``>= lo``).
    integer : bool
        The value is an integer: said so (``an integer from 0 to 1000``).
    unit : str
        Written after the range (``m/s``, ``s``, ``characters``).
    why : str
        The bound's reason, in parentheses after it.

    Returns
    -------
    str
        ``from lo to hi``, ``> lo and at most hi``, ``>= lo``, ``> lo`` or ``at most hi``, with the unit and the
        reason.
    """
    if lo is not None and hi is not None:
        text = f"> {_figure(lo)} and at most {_figure(hi)}" if low_open else f"from {_figure(lo)} to {_figure(hi)}"
    elif lo is not None:
        text = f"{'>' if low_open else '>='} {_figure(lo)}"
    elif hi is not None:
        text = f"at most {_figure(hi)}"
    else:
        text = "any value"
    text = f"an integer {text}" if integer else text
    return text + (f" {unit}" if unit else "") + (f" ({why})" if why else "")


def range_problem(x: float, lo: float | None = None, hi: float | None = None, *, low_open: bool = False,
                  integer: bool = False, unit: str = "", why: str = "") -> str | None:
    """None when ``x`` lies in the range, else ``must be <the range>`` (:func:`span` takes the same arguments)."""
    inside = (lo is None or (x > lo if low_open else x >= lo)) and (hi is None or x <= hi)
    return None if inside else "must be " + span(lo, hi, low_open=low_open, integer=integer, unit=unit, why=why)


def choice_problem(value: Any, choices: Sequence[Any]) -> str | None:
    """None when ``value`` is one of ``choices``, else ``must be one of a, b``."""
    return None if value in tuple(choices) else "must be one of " + ", ".join(map(str, choices))


class Validator:
    """The rules above, raising ``error`` (a :class:`UserError`) with one line that starts with the key.

    Parameters
    ----------
    error : type
        The error class of the file kind (``ScenarioError``, ``SpecError``, ``ConfigError``, ...).
    """

    def __init__(self, error: type[UserError]) -> None:
        self.error = error

    # --- tables ---------------------------------------------------------------

    def known(self, where: str, table: dict[str, Any], allowed: Iterable[str]) -> None:
        """Every key of ``table`` is one of ``allowed``; else ``where.key: unknown key (did you mean ...)``."""
        allowed = list(allowed)
        for key in table:
            if key not in allowed:
                full = f"{where}.{key_shown(key)}" if where else key_shown(key)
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

    # --- numbers --------------------------------------------------------------

    def number(self, where: str, value: Any, lo: float | None = None, hi: float | None = None, *,
               low_open: bool = False, unit: str = "", why: str = "") -> float:
        """``value`` as a finite float within the range (:func:`span`'s arguments; no bounds: any finite).

        Raises
        ------
        error
            Not a number (a bool, a string, a date ...), not finite (nan, inf, an integer beyond the float
            range), or outside the range.
        """
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(f"{where}: must be a number, got {shown(value)}")
        try:
            x = float(value)
        except OverflowError:  # an integer beyond the float range (10**400)
            raise self.error(f"{where}: must be finite, got {shown(value)} (beyond the float range)") from None
        if not math.isfinite(x):
            raise self.error(f"{where}: must be finite, got {shown(value)}")
        problem = range_problem(x, lo, hi, low_open=low_open, unit=unit, why=why)
        if problem:
            raise self.error(f"{where}: {problem}, got {shown(x)}")
        return x

    def numbers(self, where: str, value: Any, n: int, lo: float | None = None,
                hi: float | None = None) -> tuple[float, ...]:
        """A list of exactly ``n`` numbers, each as :meth:`number` checks it."""
        if not isinstance(value, list) or len(value) != n:
            raise self.error(f"{where}: must be a list of {n} numbers, got {shown(value)}")
        return tuple(self.number(where, v, lo, hi) for v in value)

    def integer(self, where: str, value: Any, lo: int | None = None, hi: int | None = None, *,
                why: str = "") -> int:
        """``value`` when it is an integer (not a bool, not a float such as 4.0) from ``lo`` to ``hi``.

        Raises
        ------
        error
            Not an integer, or outside ``[lo, hi]``.
        """
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(f"{where}: must be an integer, got {shown(value)}")
        problem = range_problem(value, lo, hi, integer=True, why=why)
        if problem:
            raise self.error(f"{where}: {problem}, got {shown(value)}")
        return value

    def boolean(self, where: str, value: Any) -> bool:
        """``value`` when it is true or false."""
        if not isinstance(value, bool):
            raise self.error(f"{where}: must be true or false, got {shown(value)}")
        return value

    # --- text -----------------------------------------------------------------

    def string(self, where: str, value: Any) -> str:
        """``value`` when it is a string."""
        if not isinstance(value, str):
            raise self.error(f"{where}: must be a string, got {shown(value)}")
        return value

    def text(self, where: str, value: Any, max_chars: int, *, min_chars: int = 0, printable: bool = False) -> str:
        """A string of ``min_chars`` to ``max_chars`` characters; with ``printable``, no NUL, newline or escape
        to garble the line it is shown in."""
        text = self.string(where, value)
        if not min_chars <= len(text) <= max_chars:
            raise self.error(f"{where}: must be {span(min_chars or None, max_chars, unit='characters')}, "
                             f"got {len(text)}")
        if printable and not text.isprintable():
            raise self.error(f"{where}: must be printable characters, got {shown(text)}")
        return text

    def one_of(self, where: str, value: T, choices: Sequence[Any]) -> T:
        """``value`` when it is one of ``choices``; else ``where: must be one of a, b, got ...``."""
        problem = choice_problem(value, choices)
        if problem:
            raise self.error(f"{where}: {problem}, got {shown(value)}")
        return value
