"""Batched engine robot-steps per second, and the ``roa`` sweep's wall time on this machine and on a LocalCluster.

Method:

1. **Batched engine** (hil/batch/engine.py ``run_batch``): the ``paper``
   preset's design and SIL build; N paper-3-like scenarios (paper-3 with
   phi0, psi0 drawn uniformly in +-30 deg, numpy seed 11; 2,000 steps each)
   for N = 1, 10, 100, 1,000, 10,000, in ONE process with OpenMP/BLAS
   threads set to 1 before numpy is imported (OMP_NUM_THREADS,
   OPENBLAS_NUM_THREADS, MKL_NUM_THREADS) and, with ``--pin``, the process
   pinned to one CPU. A warm-up call (N = 1, which builds or loads the
   library) is not timed. Figure: N x steps / wall time of ``run_batch``,
   median of ``--repeat`` calls (N = 10,000: ``--repeat-large``); the CPU
   time of the process over the same calls is printed beside it (about
   equal to the wall time when the engine ran on one core and was not kept
   waiting by other work). Two ways: as ``pipebot sweep`` calls it (the
   default: each run's metrics and checks computed, its arrays kept) and the
   engine alone (``metrics=False, keep_arrays=False``: the C loop, the
   inputs and the noise draws).
2. **roa sweep** (``pipebot sweep roa``, the built-in spec: 41 x 41 initial
   tilts): its wall time as a user sees it, ``python -m pipebot sweep roa
   -o DIR`` as a subprocess from start to exit (imports, the design, the
   build, the runs, the table, the plots), (a) with the default workers
   (this machine's cores) and (b) with ``--dask`` to a
   ``distributed.LocalCluster`` (2 worker processes, 1 thread each) started
   here beforehand (its start-up not timed: a user's cluster exists
   already); the two tables are compared (results.parquet, equal bit for
   bit but for the timing columns). ``summary.json``'s own ``wall_s`` is
   printed beside.

Whatever has not landed yet (hil/batch/engine.py, ``pipebot sweep``) is
reported as "not available yet" and the rest runs.

Run: ``python benchmarks/bench_batch.py [--sizes 1,10,100,1000,10000] [--repeat 3] [--repeat-large 1]
[--sweep-repeat 2] [--sweep-engine ENGINE] [--skip-sweep] [--skip-engine] [--pin]``
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy: one core means no BLAS/OpenMP helper threads

import argparse  # noqa: E402 - after the thread limits on purpose
import importlib.util  # noqa: E402
import inspect  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
SWEEP_TIMEOUT_S = 1800.0
CLUSTER_TIMEOUT_S = 60.0
TIMING_COLUMNS = ("wall_s", "elapsed_s", "runs_per_s")
"""Columns of a sweep's table that hold a time, not a result: left out of the local/Dask comparison."""


def batch_available() -> str | None:
    """None when hil/batch/engine.py with ``run_batch`` can be imported, else why not."""
    if importlib.util.find_spec("pipebot.hil.batch") is None or importlib.util.find_spec("pipebot.hil.batch.engine") is None:
        return "hil/batch/engine.py: not available yet"
    try:
        from pipebot.hil.batch import engine
    except ImportError as exc:
        return f"hil/batch/engine.py: not importable ({exc})"
    return None if hasattr(engine, "run_batch") else "hil/batch/engine.py: no run_batch yet"


def scenarios(n: int, seed: int = 11) -> list[Any]:
    """``n`` copies of paper-3 with phi0, psi0 uniform in +-30 deg (each with its own name)."""
    from pipebot.hil.robot import scenario

    base = scenario.load("paper-3")
    rng = np.random.default_rng(seed)
    angles = rng.uniform(-30.0, 30.0, size=(n, 2))
    return [replace(base, name=f"paper-3-{i}", initial=replace(base.initial, phi_deg=float(a), psi_deg=float(b)))
            for i, (a, b) in enumerate(angles)]


def engine_modes(run_batch: Any) -> dict[str, dict[str, Any]]:
    """The ways ``run_batch`` is timed: as ``pipebot sweep`` calls it, and the engine alone (if it can)."""
    params = inspect.signature(run_batch).parameters
    modes: dict[str, dict[str, Any]] = {"as pipebot sweep calls it (metrics and checks, arrays kept)": {}}
    if "metrics" in params and "keep_arrays" in params:
        modes["engine alone (metrics=False, keep_arrays=False)"] = {"metrics": False, "keep_arrays": False}
    return modes


def bench_engine(sizes: list[int], repeat: int, repeat_large: int
                 ) -> list[tuple[str, int, int, list[float], list[float]]]:
    """``[(mode, N, steps per robot, [wall s], [cpu s])]`` of ``run_batch`` per mode and size."""
    from pipebot.designer import config
    from pipebot.designer.design import make_design
    from pipebot.designer.firmware_build import build_firmware
    from pipebot.hil.batch.engine import run_batch

    design = make_design(config.load(preset="paper"))
    out = []
    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp:
        art = build_firmware(design.doc, Path(tmp) / "build", "gcc")
        run_batch(design.doc, scenarios(1), art)  # warm-up: builds / loads the library
        for mode, kwargs in engine_modes(run_batch).items():
            for n in sizes:
                scs = scenarios(n)
                walls, cpus, steps = [], [], 0
                for _ in range(repeat_large if n >= 10_000 else repeat):
                    c0, t0 = time.process_time(), time.perf_counter()
                    runs = run_batch(design.doc, scs, art, **kwargs)
                    walls.append(time.perf_counter() - t0)
                    cpus.append(time.process_time() - c0)
                    steps = int(runs[0].steps)
                    if len(runs) != n or any(int(r.steps) != steps for r in runs):
                        raise SystemExit(f"run_batch: {len(runs)} runs for {n} scenarios, or unequal step counts")
                    del runs
                out.append((mode, n, steps, walls, cpus))
                print(f"  {mode}, N = {n:,}: " + ", ".join(f"{w:.3f} s" for w in walls)
                      + f" (load {os.getloadavg()[0]:.2f})", file=sys.stderr, flush=True)
    return out


def sweep_available() -> str | None:
    """None when ``pipebot sweep`` exists (pipebot/commands/sweep.py), else why not."""
    if importlib.util.find_spec("pipebot.commands.sweep") is None:
        return "pipebot sweep (pipebot/commands/sweep.py): not available yet"
    return None


def run_sweep(out: Path, extra: list[str]) -> tuple[float, dict[str, Any]]:
    """``python -m pipebot sweep roa -o OUT [extra]``: (wall s from start to exit, summary.json)."""
    cmd = [sys.executable, "-m", "pipebot", "sweep", "roa", "-o", str(out), *extra]
    t0 = time.perf_counter()
    try:
        res = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=SWEEP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        raise SystemExit(f"{' '.join(cmd)}: no exit within {SWEEP_TIMEOUT_S:g} s") from None
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        last = (res.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise RuntimeError(f"exit {res.returncode}: {last}")
    summary_path = out / "summary.json"
    return wall, json.loads(summary_path.read_text()) if summary_path.exists() else {}


def _table(folder: Path) -> Any:
    """A sweep's results.parquet without timing columns, its own folder written as DIR (the re-run commands)."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    t = pq.read_table(folder / "results.parquet")
    t = t.select([c for c in t.column_names if c not in TIMING_COLUMNS])
    for i, name in enumerate(t.column_names):
        if pa.types.is_string(t.schema.field(name).type):
            t = t.set_column(i, name, pc.replace_substring(t.column(name), str(folder), "DIR"))
    return t


def same_table(a: Path, b: Path) -> str:
    """Whether two sweeps' results.parquet hold the same rows (timing columns aside): "yes" or what differs."""
    ta, tb = _table(a), _table(b)
    if ta.column_names != tb.column_names or ta.num_rows != tb.num_rows:
        return "no: different columns or row counts"
    diff = [c for c in ta.column_names
            if [_bits(v) for v in ta.column(c).to_pylist()] != [_bits(v) for v in tb.column(c).to_pylist()]]
    return f"no: columns {', '.join(diff[:5])} differ" if diff else "yes"


def _bits(v: Any) -> Any:
    """A value as compared: a float by its bits (so a NaN equals a NaN, and 0.0 is not -0.0)."""
    return ("f", v.hex()) if isinstance(v, float) else v


def bench_sweep(repeat: int, workers: str | None, engine: str | None
                ) -> list[tuple[str, list[float], list[Any], str]]:
    """``[(how, [wall s], [summary wall_s], same table as the local one)]`` for local and LocalCluster runs."""
    rows: list[tuple[str, list[float], list[Any], str]] = []
    engine_args = ["--engine", engine] if engine else []
    extra = (["--workers", workers] if workers else []) + engine_args
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        local_walls, local_inner = [], []
        for i in range(repeat):
            wall, summary = run_sweep(Path(tmp) / f"local{i}", extra)
            local_walls.append(wall)
            local_inner.append(summary.get("wall_s"))
            print(f"  roa local {i}: {wall:.1f} s (load {os.getloadavg()[0]:.2f})", file=sys.stderr, flush=True)
        rows.append((f"local, {workers or 'default'} workers ({os.cpu_count()} cores)", local_walls, local_inner,
                     "(reference)"))
        if importlib.util.find_spec("distributed") is None:
            rows.append(("dask LocalCluster: distributed not installed", [], [], ""))
            return rows
        from distributed import LocalCluster

        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                          timeout=CLUSTER_TIMEOUT_S) as cluster:
            walls, inner, same = [], [], []
            for i in range(repeat):
                out = Path(tmp) / f"dask{i}"
                wall, summary = run_sweep(out, ["--dask", cluster.scheduler_address, *engine_args])
                walls.append(wall)
                inner.append(summary.get("wall_s"))
                same.append(same_table(Path(tmp) / "local0", out))
                print(f"  roa dask {i}: {wall:.1f} s (load {os.getloadavg()[0]:.2f})", file=sys.stderr, flush=True)
        rows.append(("dask LocalCluster, 2 worker processes x 1 thread", walls, inner,
                     "yes" if all(s == "yes" for s in same) else "; ".join(same)))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1,10,100,1000,10000")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--repeat-large", type=int, default=1, help="calls at N >= 10,000")
    ap.add_argument("--sweep-repeat", type=int, default=2,
                    help="sweeps each way (the first on the cluster meets fresh workers)")
    ap.add_argument("--sweep-workers", default=None, help="--workers for the local sweep (default: pipebot's)")
    ap.add_argument("--sweep-engine", default=None, help="--engine for both sweeps (default: the spec's, batch)")
    ap.add_argument("--skip-sweep", action="store_true")
    ap.add_argument("--skip-engine", action="store_true")
    ap.add_argument("--pin", action="store_true", help="pin this process to one CPU for the engine figures")
    args = ap.parse_args()
    try:
        sizes = [int(s) for s in args.sizes.split(",")]
    except ValueError:
        raise SystemExit(f"bench_batch: --sizes takes whole numbers separated by commas, got {args.sizes!r}") from None
    if min(sizes) < 1 or min(args.repeat, args.repeat_large, args.sweep_repeat) < 1:
        raise SystemExit("bench_batch: --sizes and the repeat counts must be at least 1")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}, load {os.getloadavg()[0]:.2f}; "
          f"OMP/BLAS threads 1" + (", pinned to one CPU" if args.pin else ""))
    if not args.skip_engine:
        why = batch_available()
        if why:
            print(f"batched engine: {why}")
        else:
            affinity = os.sched_getaffinity(0)
            if args.pin:
                os.sched_setaffinity(0, {min(affinity)})
            try:
                table = bench_engine(sizes, args.repeat, args.repeat_large)
            finally:
                os.sched_setaffinity(0, affinity)
            print("| run_batch | N robots | steps each | robot-steps/s (median) | robot-steps per CPU s "
                  "| wall s (calls) |")
            print("|---|---|---|---|---|---|")
            for mode, n, steps, walls, cpus in table:
                w, c = statistics.median(walls), statistics.median(cpus)
                print(f"| {mode} | {n:,} | {steps:,} | {n * steps / w:,.0f} | {n * steps / c:,.0f} | "
                      + ", ".join(f"{x:.3f}" for x in walls) + " |")
    if not args.skip_sweep:
        why = sweep_available()
        if why:
            print(f"roa sweep: {why}")
            return
        try:
            rows = bench_sweep(args.sweep_repeat, args.sweep_workers, args.sweep_engine)
        except RuntimeError as exc:
            print(f"roa sweep: pipebot sweep roa failed ({exc}): not available yet")
            return
        print(f"engine: {args.sweep_engine or 'the spec (batch)'}")
        print("| pipebot sweep roa | wall s, start to exit (median) | runs (wall s) | summary.json wall_s "
              "| same table as local |")
        print("|---|---|---|---|---|")
        for how, walls, inner, same in rows:
            if not walls:
                print(f"| {how} | - | - | - | - |")
                continue
            inner_s = ", ".join("-" if x is None else f"{x:.1f}" for x in inner)
            print(f"| {how} | {statistics.median(walls):.1f} | " + ", ".join(f"{x:.1f}" for x in walls)
                  + f" | {inner_s} | {same} |")
    print(f"load at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
