"""The results of a sweep: one row per run (results.parquet, results.csv) and summary.json.

Columns, in order: ``run_id``, ``index``, ``design`` (hash8), ``seed``; each swept key path (its value in
the run: a list is written as JSON text); ``outcome`` (stabilized, saturated, failed: hil/sweep/rows.py),
``passed``, ``stayed_in_run``, ``states``, ``peak_torque_Nm``, ``saturation_s``, ``sat_steps``,
``headroom_bits`` and ``headroom_signal`` (the least log2 of limit / max |raw| over the firmware's
fixed-point inputs, integrators and derivative states, and which: the batch engine measures them; empty for
the other engines: hil/sweep/rows.py), ``steps``, ``error``; ``metric.<name>`` for every metric of
hil/results/metrics.py; ``check.<name>`` for each check the spec's ``[checks]`` chose, whether it held
(``passed``: no check fails the run, a ``known`` one failing does not; empty when it chose none: the outcome
is then the verdict); and ``rerun``, the command that runs that one case alone (``pipebot hil`` judges the
scenario's own checks).
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from pipebot.common.fileio import write_atomic
from pipebot.hil.contract.transports import TRANSPORTS
from pipebot.hil.contract.checks import METRICS
from pipebot.hil.sweep.plan import Plan, rerun_command

LEAD = ("outcome", "passed", "stayed_in_run", "states", "peak_torque_Nm", "saturation_s", "sat_steps",
        "headroom_bits", "headroom_signal", "steps", "error")
WORST_LOW = ("headroom_bits",)
"""Columns whose worst case is the smallest value; every other column's is the largest magnitude."""


def rerun_transport(engine: str) -> str:
    """What ``pipebot hil --transport`` re-runs a case of ``engine`` on: the batch engine is bit-identical to sil;
    the float model has no transport, so its case is re-run on the firmware (sil), not reproduced."""
    return engine if engine in TRANSPORTS else "sil"


def table(plan: Plan, rows: list[dict[str, Any]], engine: str) -> list[dict[str, Any]]:
    """The table's rows in run order, every row with every column (None where a value does not exist).

    Raises
    ------
    RuntimeError
        A run missing from ``rows`` or present twice (a chunk lost or doubled on the way).
    """
    by_index: dict[int, dict[str, Any]] = {}
    for r in rows:
        if r["index"] in by_index:
            raise RuntimeError(f"run {r['run_id']} came back twice")
        by_index[r["index"]] = r
    missing = [run.run_id for run in plan.runs if run.index not in by_index]
    if missing or len(by_index) != len(plan.runs):
        raise RuntimeError(f"{len(missing)} of {len(plan.runs)} runs did not come back (first: "
                           f"{missing[:3]}); the table would be incomplete")
    check_cols = [f"check.{name}" for name in plan.check_names]
    transport = rerun_transport(engine)
    out = []
    for run in plan.runs:
        r = by_index[run.index]
        row: dict[str, Any] = {"run_id": run.run_id, "index": run.index, "design": run.design, "seed": run.seed}
        row.update({k: (json.dumps(v) if isinstance(v, (list, tuple)) else v) for k, v in run.values})
        row.update({k: r.get(k) for k in LEAD})
        row.update({f"metric.{k}": r.get(f"metric.{k}") for k in METRICS})
        row.update({k: r.get(k) for k in check_cols})
        row["rerun"] = rerun_command(plan, run, transport)
        out.append(row)
    return out


def write_table(rows: list[dict[str, Any]], out_dir: Path) -> tuple[Path, Path]:
    """results.parquet (pyarrow) and results.csv; returns their paths."""
    import csv

    import pyarrow as pa
    import pyarrow.parquet as pq

    parquet, csv_path = out_dir / "results.parquet", out_dir / "results.csv"
    columns = list(rows[0]) if rows else []
    # a column is typed by its values, None as null: an all-None column (no headroom) stays a null column
    pq.write_table(pa.table({c: _column(pa, [r[c] for r in rows]) for c in columns}), parquet)
    with open(csv_path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow(["" if r[c] is None else repr(r[c]) if isinstance(r[c], float) else r[c] for c in columns])
    return parquet, csv_path


def _column(pa, values: list[Any]):
    """One Parquet column; integers beyond int64 (sensor seeds go to 2^64 - 1) as uint64."""
    try:
        return pa.array(values)
    except OverflowError:
        return pa.array(values, type=pa.uint64())


def summary(plan: Plan, rows: list[dict[str, Any]], engine: str, wall_s: float, workers: str) -> dict[str, Any]:
    """summary.json: how many runs, pass rates, outcomes, the worst case of each metric with its run."""
    n = len(rows)
    names = plan.check_names
    judged = bool(names)
    failed_checks = [r for r in rows if r["passed"] is False]
    failing = [r for r in rows if r["outcome"] == "failed" or r["passed"] is False]
    worst: dict[str, Any] = {}
    for col in ["peak_torque_Nm", "saturation_s", "headroom_bits", *[f"metric.{k}" for k in METRICS]]:
        have = [r for r in rows if isinstance(r[col], (int, float)) and math.isfinite(r[col])]
        entry: dict[str, Any] = {"runs_without_value": n - len(have)}
        if have:
            pick = (min(have, key=lambda r: r[col]) if col in WORST_LOW
                    else max(have, key=lambda r: abs(r[col])))
            entry.update(value=pick[col], run_id=pick["run_id"], values=_swept(plan, pick))
        worst[col] = entry
    return {
        "spec": plan.spec.name, "scenario": plan.spec.scenario, "engine": engine, "workers": workers,
        "runs": n, "designs_made": len(plan.designs), "wall_s": wall_s,
        "runs_per_s": n / wall_s if wall_s > 0 else None,
        "swept": plan.spec.keys,
        "checks": names,
        # None without checks: nothing was judged, so nothing passed or failed (the outcomes say how it went)
        "passed": n - len(failed_checks) if judged else None,
        "failed_checks": len(failed_checks) if judged else None,
        "pass_rate": (n - len(failed_checks)) / n if judged and n else None,
        "pass_rate_per_check": {k: sum(1 for r in rows if r[f"check.{k}"]) / n for k in names} if n else {},
        "outcomes": {o: sum(1 for r in rows if r["outcome"] == o) for o in ("stabilized", "saturated", "failed")},
        "errors": sum(1 for r in rows if r["error"]),
        "worst": worst,
        "first_failing": None if not failing else {"run_id": failing[0]["run_id"], "rerun": failing[0]["rerun"],
                                                   "values": _swept(plan, failing[0])},
        "designs": {h: {"config": dict(e.config_values), "design_json": str(e.path)} for h, e in plan.designs.items()},
        "headroom_note": None if engine == "batch" else
        f"the {engine} engine records no raw fixed-point values: headroom_bits is empty (the batch engine fills it)",
    }


def _swept(plan: Plan, row: dict[str, Any]) -> dict[str, Any]:
    return {k: row.get(k) for k in plan.spec.keys}


def write_summary(s: dict[str, Any], out_dir: Path) -> Path:
    """summary.json (sorted keys, NaN-free)."""
    path = out_dir / "summary.json"
    write_atomic(path, json.dumps(s, indent=2, sort_keys=True, allow_nan=False) + "\n")
    return path
