"""``pipebot compare A B``: two pipebot folders side by side, B the baseline, and a verdict against tolerances.

Folders of one kind are compared:

- two **run** folders (``pipebot hil -o``, the plug-in's runs): every signal of trajectories.csv, every metric
  and check of metrics.json, the frames of can.log (:mod:`pipebot.hil.results.compare_signals`);
- two **reproduce** or two **faults** folders: their runs (``runs/<scenario>-<transport>/``) paired by name,
  each pair as two run folders;
- two **sweep** folders: their grid points (results.parquet's rows) paired by the values of the swept keys,
  each pair's metrics, checks, outcome and error compared.

A run or grid point on one side only is a difference. The tolerances are
:mod:`pipebot.hil.results.compare_tolerance`'s (exact by default). Everything a folder holds is someone else's
file: one that is missing, not JSON or not as pipebot writes it is a :class:`CompareError` line.
"""
from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipebot.common.errors import UserError
from pipebot.hil.results import compare_signals as cs
from pipebot.hil.results.compare_tolerance import Tolerances
from pipebot.hil.results.recorder import COLUMNS, NUMERIC_COLUMNS

KINDS = (("reproduction.json", "reproduce"), ("faults.json", "faults"), ("summary.json", "sweep"),
         ("metrics.json", "run"))
"""The file that makes a folder a pipebot folder of each kind, looked for in this order."""
MAX_JSON_BYTES = 64 << 20
"""metrics.json and summary.json are kilobytes (a sweep's summary holds its designs): 64 MiB is refused."""
RUN_INFO = ("scenario", "transport", "mode", "design_hash", "steps", "error")
"""What metrics.json says of a run besides its metrics: shown; ``steps`` and ``error`` must be equal."""
MUST_AGREE = ("steps", "error")
SWEEP_INFO = ("outcome", "passed", "error", "steps")
"""A sweep row's columns that must be equal (``steps`` also as a number)."""
SWEEP_SKIP = ("run_id", "index", "design", "seed", "rerun", "states", "headroom_signal", "stayed_in_run")


class CompareError(UserError):
    """A folder ``pipebot compare`` cannot read (missing, not a pipebot folder, not as pipebot writes it)."""


@dataclass
class Pair:
    """One pair: a run of A and its baseline in B (or a sweep's grid point on each side)."""

    name: str
    a: str | None
    b: str | None
    info: list[dict[str, Any]] = field(default_factory=list)
    signals: list[dict[str, Any]] = field(default_factory=list)
    metrics: list[dict[str, Any]] = field(default_factory=list)
    checks: list[dict[str, Any]] = field(default_factory=list)
    frames: dict[str, Any] | None = None
    arrays: tuple[dict[str, np.ndarray], dict[str, np.ndarray]] | None = field(default=None, repr=False)
    """The two trajectories (for the figure; not in compare.json)."""

    @property
    def only_in(self) -> str | None:
        """``a`` or ``b`` for a run on one side only."""
        return "b" if self.a is None else "a" if self.b is None else None

    @property
    def differences(self) -> int:
        """The rows that differ beyond tolerance (a pair on one side only is one)."""
        if self.only_in:
            return 1
        rows = [*self.info, *self.signals, *self.metrics, *self.checks, *([self.frames] if self.frames else [])]
        return sum(1 for r in rows if not r.get("ok", True))

    def to_dict(self) -> dict[str, Any]:
        """The pair as compare.json holds it (without the trajectories)."""
        return {"name": self.name, "a": self.a, "b": self.b, "only_in": self.only_in, "differences": self.differences,
                "info": self.info, "signals": self.signals, "metrics": self.metrics, "checks": self.checks,
                "frames": self.frames}


@dataclass
class Comparison:
    """Everything ``pipebot compare`` found; :attr:`ok` is its verdict (exit status 0)."""

    kind: str
    a: Path
    b: Path
    tolerances: Tolerances
    pairs: list[Pair]
    notes: list[str] = field(default_factory=list)

    @property
    def differences(self) -> int:
        """The rows that differ beyond tolerance, over every pair."""
        return sum(p.differences for p in self.pairs)

    @property
    def ok(self) -> bool:
        """Within tolerance: no pair differs."""
        return self.differences == 0

    def to_dict(self) -> dict[str, Any]:
        """compare.json: the verdict, the tolerances, every pair with every row."""
        return {"kind": self.kind, "a": str(self.a), "b": str(self.b), "baseline": str(self.b),
                "verdict": "within tolerance" if self.ok else "beyond tolerance", "differences": self.differences,
                "pairs_differing": sum(1 for p in self.pairs if p.differences),
                "only_in_a": [p.name for p in self.pairs if p.only_in == "a"],
                "only_in_b": [p.name for p in self.pairs if p.only_in == "b"],
                "tolerances": self.tolerances.to_dict(), "notes": self.notes,
                "pairs": [p.to_dict() for p in self.pairs]}


def kind_of(folder: Path) -> str:
    """``run``, ``reproduce``, ``faults`` or ``sweep``; a :class:`CompareError` line for anything else."""
    if not folder.is_dir():
        raise CompareError(f"{folder}: no such folder" if not folder.exists() else f"{folder}: not a folder")
    for name, kind in KINDS:
        if (folder / name).is_file():
            if kind == "run" and not (folder / "trajectories.csv").is_file():
                raise CompareError(f"{folder}: a run folder without trajectories.csv (the run did not start?)")
            if kind == "sweep" and not (folder / "results.parquet").is_file():
                continue
            return kind
    raise CompareError(f"{folder}: not a pipebot folder (no metrics.json, reproduction.json, faults.json or "
                       f"summary.json with results.parquet); give a run folder (pipebot hil -o) or a reproduce, "
                       f"faults or sweep folder")


def _json(path: Path) -> dict[str, Any]:
    try:
        if path.stat().st_size > MAX_JSON_BYTES:
            raise CompareError(f"{path}: too large for what pipebot writes there")
        doc = json.loads(path.read_text(errors="strict"))
    except (OSError, ValueError) as exc:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise CompareError(f"{path}: not readable as pipebot writes it ({type(exc).__name__})") from None
    if not isinstance(doc, dict):
        raise CompareError(f"{path}: not as pipebot writes it (not a JSON object)")
    return doc


def read_trajectory(folder: Path) -> dict[str, np.ndarray]:
    """trajectories.csv: the numeric columns as float arrays, the firmware's state and reason as lists of names."""
    path = folder / "trajectories.csv"
    try:
        with open(path, newline="", errors="replace") as f:
            rows = list(csv.reader(f))
        head, body = rows[0], rows[1:]
        cols: dict[str, Any] = {}
        for i, h in enumerate(head):
            if h in NUMERIC_COLUMNS:
                cols[h] = np.array([float(r[i]) for r in body], dtype=float)
            elif h in COLUMNS:
                cols[h] = [r[i] for r in body]
    except (OSError, IndexError, ValueError) as exc:
        raise CompareError(f"{path}: not as pipebot writes it ({type(exc).__name__})") from None
    if "t_s" not in cols:
        raise CompareError(f"{path}: not as pipebot writes it (no t_s column)")
    return cols


def compare_run_folders(a: Path, b: Path, tol: Tolerances, name: str = "run") -> Pair:
    """Two run folders: info, signals, metrics, checks and frames."""
    da, db = _json(a / "metrics.json"), _json(b / "metrics.json")
    ta, tb = read_trajectory(a), read_trajectory(b)
    pair = Pair(name, str(a), str(b), arrays=(ta, tb))
    for key in RUN_INFO:
        va, vb = da.get(key), db.get(key)
        pair.info.append({"name": key, "a": va, "b": vb, "ok": key not in MUST_AGREE or va == vb})
    for col in COLUMNS:
        if col == "t_s" or col not in ta or col not in tb:
            continue
        if col in NUMERIC_COLUMNS:
            pair.signals.append(cs.compare_signal(col, ta["t_s"], ta[col], tb["t_s"], tb[col], tol.signal(col)))
        else:
            pair.signals.append(cs.compare_names(col, ta["t_s"], ta[col], tb[col]))
    # the time column last: a run of another rate or length differs there, and its other rows say how much
    pair.signals.append(cs.compare_signal("t_s", ta["t_s"], ta["t_s"], tb["t_s"], tb["t_s"], tol.signal("t_s")))
    ma, mb = da.get("metrics") or {}, db.get("metrics") or {}
    if not isinstance(ma, dict) or not isinstance(mb, dict):
        raise CompareError(f"{a if not isinstance(ma, dict) else b}/metrics.json: 'metrics' is not a table")
    pair.metrics = cs.compare_metrics(ma, mb, tol.metric)
    if tol.checks:
        pair.checks = cs.compare_checks(_checks(a, da), _checks(b, db), not da.get("error"), not db.get("error"))
    if tol.frames:
        pair.frames = cs.compare_frames(a / "can.log", b / "can.log")
    return pair


def _checks(folder: Path, doc: dict[str, Any]) -> list[dict[str, Any]]:
    checks = doc.get("checks") or []
    if not isinstance(checks, list) or not all(isinstance(c, dict) for c in checks):
        raise CompareError(f"{folder}/metrics.json: 'checks' is not a list of tables")
    return checks


def _runs_of(folder: Path) -> dict[str, Path]:
    """A reproduce or faults folder's runs: ``runs/<name>/`` holding a metrics.json, by name."""
    runs = folder / "runs"
    if not runs.is_dir():
        return {}
    return {p.name: p for p in sorted(runs.iterdir())
            if p.is_dir() and not p.is_symlink() and (p / "metrics.json").is_file()
            and (p / "trajectories.csv").is_file()}


def _sweep_rows(folder: Path) -> tuple[list[str], list[dict[str, Any]]]:
    """A sweep folder's swept keys (summary.json) and its rows (results.parquet)."""
    summary = _json(folder / "summary.json")
    swept = summary.get("swept")
    if not isinstance(swept, list) or not all(isinstance(k, str) for k in swept):
        raise CompareError(f"{folder}/summary.json: not as pipebot sweep writes it (no 'swept' list)")
    try:
        import pyarrow.parquet as pq

        rows = pq.read_table(folder / "results.parquet").to_pylist()
    except (OSError, ValueError) as exc:  # pyarrow's ArrowInvalid is a ValueError
        raise CompareError(f"{folder}/results.parquet: not readable ({type(exc).__name__})") from None
    return swept, rows


def _point_name(keys: list[str], row: dict[str, Any]) -> str:
    return ", ".join(f"{k}={row.get(k)!r}" for k in keys) or f"run {row.get('run_id')}"


def compare_sweep_rows(name: str, ra: dict[str, Any], rb: dict[str, Any], swept: set[str], tol: Tolerances) -> Pair:
    """One grid point of two sweeps: outcome, passed, error, every number (as metrics) and every check."""
    pair = Pair(name, str(ra.get("run_id")), str(rb.get("run_id")))
    for key in SWEEP_INFO:
        pair.info.append({"name": key, "a": ra.get(key), "b": rb.get(key), "ok": ra.get(key) == rb.get(key)})
    skip = set(SWEEP_SKIP) | swept | set(SWEEP_INFO)
    numbers = [k for k in dict.fromkeys([*ra, *rb]) if k not in skip and not k.startswith("check.")]
    pair.metrics = cs.compare_metrics({k: ra[k] for k in numbers if k in ra}, {k: rb[k] for k in numbers if k in rb},
                                      tol.metric)
    if tol.checks:
        ca = [{"name": k[len("check."):], "passed": v} for k, v in ra.items() if k.startswith("check.")]
        cb = [{"name": k[len("check."):], "passed": v} for k, v in rb.items() if k.startswith("check.")]
        pair.checks = cs.compare_checks(ca, cb, not ra.get("error"), not rb.get("error"))
    return pair


def _compare_sweeps(a: Path, b: Path, tol: Tolerances, notes: list[str]) -> list[Pair]:
    keys_a, rows_a = _sweep_rows(a)
    keys_b, rows_b = _sweep_rows(b)
    if keys_a != keys_b:
        notes.append(f"the sweeps vary different keys (A: {', '.join(keys_a) or 'none'}; B: "
                     f"{', '.join(keys_b) or 'none'}): their points are paired by the keys of both")
    keys = list(dict.fromkeys([*keys_a, *keys_b]))

    def index(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for r in rows:  # a point repeated (Monte Carlo draws the same value twice): the n-th with the n-th
            base = name = _point_name(keys, r)
            n = 1
            while name in out:
                n += 1
                name = f"{base} (#{n})"
            out[name] = r
        return out

    ia, ib = index(rows_a), index(rows_b)
    pairs = []
    for name in dict.fromkeys([*ia, *ib]):
        if name in ia and name in ib:
            pairs.append(compare_sweep_rows(name, ia[name], ib[name], set(keys), tol))
        else:
            pairs.append(Pair(name, str(ia[name].get("run_id")) if name in ia else None,
                              str(ib[name].get("run_id")) if name in ib else None))
    return pairs


def compare(a: str | Path, b: str | Path, tol: Tolerances | None = None) -> Comparison:
    """Compare folder ``a`` with the baseline ``b`` (both of one kind: :func:`kind_of`).

    Raises
    ------
    CompareError
        A folder missing, not a pipebot folder, of another kind than the other, or not as pipebot writes it.
    """
    a, b, tol = Path(a), Path(b), tol or Tolerances()
    ka, kb = kind_of(a), kind_of(b)
    if ka != kb:
        raise CompareError(f"{a} is a {ka} folder and {b} a {kb} folder: compare two folders of one kind")
    notes: list[str] = []
    if ka == "run":
        pairs = [compare_run_folders(a, b, tol)]
    elif ka == "sweep":
        pairs = _compare_sweeps(a, b, tol, notes)
    else:
        runs_a, runs_b = _runs_of(a), _runs_of(b)
        pairs = [compare_run_folders(runs_a[n], runs_b[n], tol, n) if n in runs_a and n in runs_b
                 else Pair(n, str(runs_a[n]) if n in runs_a else None, str(runs_b[n]) if n in runs_b else None)
                 for n in dict.fromkeys([*runs_a, *runs_b])]
        if not pairs:
            notes.append("neither folder holds a run under runs/")
    return Comparison(ka, a, b, tol, pairs, notes)
