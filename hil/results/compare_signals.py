"""One run against its baseline, part by part: the signals, the metrics, the checks, the frames.

Each function takes what the two run folders hold (A, then the baseline B) and returns plain dicts, as
compare.json writes them; ``"ok": False`` is a difference. :mod:`pipebot.hil.results.compare_runs` reads the
folders and pairs them; :mod:`pipebot.hil.results.compare_report` writes the tables and the figure.
"""
from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from pipebot.hil.contract.checks import verdict
from pipebot.hil.results.compare_tolerance import Tol

_LOG_LINE = re.compile(r"^\((\d+(?:\.\d+)?)\)\s+(\S+)\s+([0-9A-Fa-f]+)#(\S*)(?:\s+(\S+))?\s*$")
"""A candump log line as python-can's CanutilsLogWriter and hil/results/frame_lines.py write it."""


def allowed(tol: Tol, b: np.ndarray) -> np.ndarray:
    """``max(abs, rel * |b|)`` per sample: how far a sample may be from the baseline's."""
    return np.maximum(tol.abs, tol.rel * np.abs(b))


def _tube_distance(a: np.ndarray, tb: np.ndarray, b: np.ndarray, time_s: float) -> np.ndarray:
    """How far each ``a`` lies outside the band of ``b`` over ``[t - time_s, t + time_s]`` (0 inside it).

    The samples are evenly spaced (one per control period): the window is a number of samples, and the band
    its running minimum and maximum (scipy.ndimage, linear in the samples whatever the window).
    """
    from scipy.ndimage import maximum_filter1d, minimum_filter1d

    dt = float(np.median(np.diff(tb))) if len(tb) > 1 else 0.0
    k = int(math.floor(time_s / dt + 1e-9)) if dt > 0 else 0
    if k == 0:
        return np.abs(a - b)
    lo = minimum_filter1d(b, 2 * k + 1, mode="nearest")
    hi = maximum_filter1d(b, 2 * k + 1, mode="nearest")
    return np.maximum(0.0, np.maximum(lo - a, a - hi))


def compare_signal(name: str, t: np.ndarray, a: np.ndarray, tb: np.ndarray, b: np.ndarray, tol: Tol) -> dict[str, Any]:
    """One signal: its largest absolute and relative differences with their times, and the verdict.

    Parameters
    ----------
    name : str
        The column (``phi_rad``).
    t, a : ndarray
        Run A's time column and its samples.
    tb, b : ndarray
        The baseline's.
    tol : Tol
        The criterion: a sample passes when ``|a - b| <= max(abs, rel * |b|)`` (within the time tolerance).

    Returns
    -------
    dict
        ``max_abs`` and ``max_abs_t_s``, ``max_rel`` and ``max_rel_t_s`` (``inf`` where b is 0 and a is not),
        ``beyond`` (samples beyond tolerance), ``first_beyond_t_s``, ``samples`` (compared), ``length_a``,
        ``length_b`` and ``ok``: no sample beyond, and the same number of samples.
    """
    n = min(len(a), len(b))
    x, y = a[:n], b[:n]
    same = (x == y) | (np.isnan(x) & np.isnan(y))  # two NaN (or two equal infinities) are equal
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        d = np.where(same, 0.0, np.abs(x - y))
        d = np.where(np.isnan(d), np.inf, d)  # one side NaN: as far as can be
        r = np.where(d == 0, 0.0, d / np.abs(y))
    r = np.where(np.isnan(r), np.inf, r)
    with np.errstate(all="ignore"):  # NaN and infinities are told by the rows, not by warnings
        outside = d if not tol.time else np.where(same, 0.0, _tube_distance(x, tb[:n], y, tol.time))
        outside = np.where(np.isnan(outside), np.inf, outside)
        beyond = outside > np.where(np.isnan(y), 0.0, allowed(tol, y))
    out: dict[str, Any] = {"signal": name, "tolerance": tol.text(), "abs": tol.abs, "rel": tol.rel,
                           "time": tol.time, "samples": n, "length_a": len(a),
                           "length_b": len(b), "max_abs": 0.0, "max_abs_t_s": None, "max_rel": 0.0,
                           "max_rel_t_s": None, "beyond": int(beyond.sum()), "first_beyond_t_s": None}
    if n:
        i, j = int(np.argmax(d)), int(np.argmax(r))
        if d[i] > 0:
            out.update(max_abs=float(d[i]), max_abs_t_s=float(t[i]), max_rel=float(r[j]), max_rel_t_s=float(t[j]))
        if beyond.any():
            out["first_beyond_t_s"] = float(t[int(np.argmax(beyond))])
    out["ok"] = out["beyond"] == 0 and len(a) == len(b)
    return out


def compare_names(name: str, t: np.ndarray, a: Sequence[str], b: Sequence[str]) -> dict[str, Any]:
    """A column of names (the firmware's state, its reason): sample for sample equal, or where it first differs."""
    n = min(len(a), len(b))
    diff = [i for i in range(n) if a[i] != b[i]]
    return {"signal": name, "tolerance": "exact (names)", "samples": n, "length_a": len(a), "length_b": len(b),
            "beyond": len(diff), "first_beyond_t_s": float(t[diff[0]]) if diff else None,
            "first_a": a[diff[0]] if diff else None, "first_b": b[diff[0]] if diff else None,
            "ok": not diff and len(a) == len(b)}


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def compare_value(name: str, a: Any, b: Any, tol: Tol) -> dict[str, Any]:
    """One metric (or any value) side by side: numbers within ``tol`` of the baseline, the rest equal.

    A value missing on one side (``None``: the metric has no value in that run, such as a settling time of a
    run that never settles) differs from any number; two NaN are equal.
    """
    row: dict[str, Any] = {"name": name, "a": a, "b": b, "diff": None, "tolerance": tol.text()}
    if _number(a) and _number(b):
        fa, fb = float(a), float(b)
        if math.isnan(fa) or math.isnan(fb):
            row["ok"] = math.isnan(fa) and math.isnan(fb)
        else:
            row["diff"] = fa - fb
            row["ok"] = abs(fa - fb) <= max(tol.abs, tol.rel * abs(fb))
    else:
        row["ok"] = a == b
    return row


def compare_metrics(a: Mapping[str, Any], b: Mapping[str, Any], tol_of) -> list[dict[str, Any]]:
    """Every metric of either side, in A's order then B's: :func:`compare_value` with ``tol_of(name)``."""
    names = list(dict.fromkeys([*a, *b]))
    rows = []
    for name in names:
        row = compare_value(name, a.get(name), b.get(name), tol_of(name))
        if name not in a or name not in b:
            row.update(ok=False, only_in="a" if name in a else "b")
        rows.append(row)
    return rows


def check_verdict(check: Mapping[str, Any], judged: bool) -> str:
    """How a run's check came out: ``PASS``, ``FAIL``, ``KNOWN`` or ``XPASS`` (hil/contract/checks.py's one rule:
    the verdict metrics.json states, or the one its ``passed`` and ``known`` make), or ``not judged`` (the run
    stopped early)."""
    if not judged:
        return "not judged"
    stated = check.get("verdict")
    return stated if isinstance(stated, str) and stated else verdict(bool(check.get("passed")),
                                                                     str(check.get("known") or ""))


def compare_checks(a: Sequence[Mapping[str, Any]], b: Sequence[Mapping[str, Any]], judged_a: bool,
                   judged_b: bool) -> list[dict[str, Any]]:
    """Every check side by side by name: verdicts that differ, or a check on one side only, are differences."""
    by_a = {c.get("name"): c for c in a}
    by_b = {c.get("name"): c for c in b}
    rows = []
    for name in dict.fromkeys([*by_a, *by_b]):
        ca, cb = by_a.get(name), by_b.get(name)
        va = check_verdict(ca, judged_a) if ca is not None else "absent"
        vb = check_verdict(cb, judged_b) if cb is not None else "absent"
        rows.append({"name": name, "a": va, "b": vb, "measured_a": ca.get("measured") if ca else None,
                     "measured_b": cb.get("measured") if cb else None, "ok": va == vb})
    return rows


def read_frames(log: Path) -> Iterator[tuple[float, str, str, str]]:
    """``(timestamp, id, data, direction)`` of each line of a candump log (lines of another form are skipped)."""
    with open(log, errors="replace") as f:
        for line in f:
            m = _LOG_LINE.match(line)
            if m:
                yield float(m.group(1)), m.group(3).upper(), m.group(4).upper(), m.group(5) or ""


def _frame_text(frame: tuple[float, str, str, str] | None, t0: float) -> str | None:
    if frame is None:
        return None
    ts, can_id, data, direction = frame
    return f"t={ts - t0:.6f} s {can_id}#{data} {direction}".rstrip()


def compare_frames(log_a: Path, log_b: Path) -> dict[str, Any]:
    """The wire messages of two can.log files, frame by frame: id, data and direction (not the wall-clock
    timestamps, which date the run; their times from the first frame are shown for the first difference).

    Returns
    -------
    dict
        ``frames_a``, ``frames_b``, ``differing`` (frames that differ, and those beyond the shorter log),
        ``first_index`` (0-based), ``first_a`` and ``first_b`` (that frame of each side), ``ok``.
    """
    if not log_a.is_file() or not log_b.is_file():
        present = [s for s, p in (("a", log_a), ("b", log_b)) if p.is_file()]
        return {"frames_a": None, "frames_b": None, "differing": None, "first_index": None, "first_a": None,
                "first_b": None, "note": f"can.log only in {present[0].upper()}" if present else "no can.log",
                "ok": not present}
    fa, fb = list(read_frames(log_a)), list(read_frames(log_b))
    n = min(len(fa), len(fb))
    diff = [i for i in range(n) if fa[i][1:] != fb[i][1:]]
    differing = len(diff) + abs(len(fa) - len(fb))
    first = diff[0] if diff else (n if len(fa) != len(fb) else None)
    t0a, t0b = (fa[0][0] if fa else 0.0), (fb[0][0] if fb else 0.0)
    return {"frames_a": len(fa), "frames_b": len(fb), "differing": differing, "first_index": first,
            "first_a": _frame_text(fa[first] if first is not None and first < len(fa) else None, t0a),
            "first_b": _frame_text(fb[first] if first is not None and first < len(fb) else None, t0b),
            "ok": differing == 0}
