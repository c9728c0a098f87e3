"""A whole sweep: plan, designs and firmware, chunks on this machine or a Dask cluster, table, summary, plots."""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from pipebot.common.errors import UserError
from pipebot.common.fileio import writable_folder
from pipebot.hil.contract.transports import ENGINES
from pipebot.hil.sweep import results
from pipebot.hil.sweep.engines import Chunk, ChunkRun
from pipebot.hil.sweep.estimate import DEFAULT_MAX_CHUNK, MAX_CHUNK, Estimate, chunk_size, estimate, problems
from pipebot.hil.sweep.plan import Plan, make_plan
from pipebot.hil.sweep.progress import Progress
from pipebot.hil.contract.sweep_schema import Spec

__all__ = ["DEFAULT_MAX_CHUNK", "MAX_CHUNK", "SweepResult", "build_designs", "chunks_of", "run_sweep"]


@dataclass
class SweepResult:
    """What :func:`run_sweep` made."""

    plan: Plan
    rows: list[dict[str, Any]]
    summary: dict[str, Any]
    files: dict[str, Path]
    estimate: Estimate | None = None


def chunks_of(plan: Plan, engine: str, workers: int, steps: int = 0) -> list[Chunk]:
    """The plan's runs in chunks, in run order: :func:`pipebot.hil.sweep.estimate.chunk_size` runs each (about 4
    chunks per worker, at most :data:`MAX_CHUNK`; a batch chunk of runs of ``steps`` periods within its memory)."""
    n = len(plan.runs)
    size = chunk_size(engine, n, workers, steps)
    out = []
    for start in range(0, n, size):
        part = plan.runs[start:start + size]
        used = {r.design for r in part}
        designs = {h: (e.doc, str(e.folder / "build") if engine != "float" else "",
                       e.design if engine == "float" else None)
                   for h, e in plan.designs.items() if h in used}
        out.append(Chunk(engine, plan.scenario_text, plan.scenario_source,
                         tuple(ChunkRun(r.index, r.run_id, r.overrides, r.design) for r in part), designs,
                         plan.checks))
    return out


def build_designs(plan: Plan, engine: str, cc: str = "gcc", workers: int = 1) -> None:
    """Build each design's firmware once, into ``DIR/designs/<hash8>/build`` (not for the float engine).

    ``workers`` builds at once (each is a make of its own folder: they share nothing).
    """
    if engine == "float":
        return
    from concurrent.futures import ThreadPoolExecutor

    from pipebot.designer.firmware_build import build_firmware

    def build(entry) -> None:
        if engine == "batch":
            _build_batch(entry.doc, entry.folder / "build", cc)
            return
        build_firmware(entry.doc, entry.folder / "build", cc)
        if engine == "pil":
            build_firmware(entry.doc, entry.folder / "build", target="cortex-m3")

    entries = list(plan.designs.values())
    if workers <= 1 or len(entries) <= 1:
        for e in entries:
            build(e)
        return
    with ThreadPoolExecutor(max_workers=workers) as pool:  # the work is in make's processes, not here
        for f in [pool.submit(build, e) for e in entries]:
            f.result()


def _build_batch(doc: dict[str, Any], build: Path, cc: str) -> None:
    from pipebot.hil.batch.clib import batch_library  # builds it there (the plant model and libpipebot_batch.so)

    batch_library(doc, build, cc)


def run_sweep(spec: Spec, out_dir: Path, engine: str | None = None, workers: int | None = None,
              dask: Any = None, progress: TextIO | None = None, progress_enabled: bool | None = None,
              plots: bool = True, force: bool = False, dask_wait_s: float | None = None) -> SweepResult:
    """Run every run of ``spec`` and write the results into ``out_dir``.

    Before anything is made it says its estimate in one line (hil/sweep/estimate.py) and refuses a sweep past
    the limits (:class:`UserError`, one line) unless ``force``; on Dask it first waits, at most
    ``dask_wait_s``, for a worker.

    Parameters
    ----------
    spec : Spec
    out_dir : Path
        Gets ``designs/<hash8>/`` (design.json, build/), results.parquet, results.csv, summary.json, PNGs,
        report.html.
    engine : str, optional
        The spec's engine by default.
    workers : int, optional
        Processes on this machine (default: its cores); not used with ``dask``.
    dask : str or cluster, optional
        A Dask scheduler's address (or cluster object): the chunks go there.
    progress, progress_enabled
        The progress line's stream (stderr) and whether to draw it (default: when it is a terminal); the
        estimate and the Dask waiting lines go to the same stream, always.
    plots : bool
        Draw the PNGs.
    force : bool
        Run a sweep past the estimate's limits.
    dask_wait_s : float, optional
        The longest wait for a Dask worker (:data:`pipebot.hil.sweep.dask_runner.WORKER_WAIT_S` by default).
    """
    from pipebot.hil.sweep.local import default_workers, run_local

    engine = engine or spec.engine
    if engine not in ENGINES:
        raise UserError(f"--engine {engine}: choose one of {', '.join(ENGINES)}")
    workers = workers or default_workers()
    if workers < 1 or workers > 1024:
        raise UserError(f"--workers {workers}: give 1 to 1024")
    stream = progress if progress is not None else sys.stderr

    def say(line: str) -> None:
        stream.write(line + "\n")
        stream.flush()

    start = time.monotonic()
    client = None
    try:
        if dask is not None:  # an unreachable scheduler, or one without workers, is told before anything is made
            from pipebot.hil.sweep import dask_runner

            client = dask_runner.connect(dask)
            address = dask_runner.address_of(client, dask)
            live = dask_runner.wait_for_workers(client, address, dask_wait_s or dask_runner.WORKER_WAIT_S, say)
            limits = [int(w.get("memory_limit") or 0) for w in live.values()]
            est = estimate(spec, engine, sum(int(w.get("nthreads") or 1) for w in live.values()), out_dir,
                           f"dask {address}, {len(live)} worker{'s' * (len(live) > 1)} now",
                           worker_memory_limit=min([m for m in limits if m > 0], default=None), local=False)
        else:
            est = estimate(spec, engine, workers, out_dir, f"local, {workers} worker{'s' * (workers > 1)}")
        say(est.line())
        bad = problems(est)
        if bad and not force:
            raise UserError("; ".join(bad) + "; --force runs it anyway")
        if bad:
            say("sweep: --force: " + "; ".join(bad))
        writable_folder(out_dir, "the sweep folder")  # read-only, or under a file: one line, exit 2
        plan = make_plan(spec, out_dir)
        build_designs(plan, engine, workers=workers)
    except BaseException:
        if client is not None:
            client.close()
        raise
    chunks = chunks_of(plan, engine, workers if dask is None else 16, est.steps)
    if client is not None:
        from pipebot.hil.sweep.dask_runner import run_dask

        stream_of_rows = run_dask(chunks, client, address, dask_wait_s or dask_runner.WORKER_WAIT_S)
        where = f"dask {dask if isinstance(dask, str) else type(dask).__name__}"
    else:
        stream_of_rows, where = run_local(chunks, workers), f"local, {workers} worker{'s' * (workers > 1)}"
    bar = Progress(len(plan.runs), progress, progress_enabled, checks=bool(plan.checks))
    rows: list[dict[str, Any]] = []
    try:
        for part in stream_of_rows:
            rows.extend(part)
            bar.update(len(part), sum(1 for r in part if r["outcome"] == "failed"),
                       sum(1 for r in part if r["passed"] is False))
    finally:
        bar.close()
    table = results.table(plan, rows, engine)  # checks that every run came back once
    parquet, csv_path = results.write_table(table, out_dir)
    wall = time.monotonic() - start
    s = results.summary(plan, table, engine, wall, where)
    s["estimate"] = est.as_dict()
    files = {"parquet": parquet, "csv": csv_path}
    if plots:
        from pipebot.hil.sweep.figures import draw

        files.update(draw(plan, table, out_dir))
    s["plots"] = {k: str(v) for k, v in files.items() if k not in ("parquet", "csv")}
    files["summary"] = results.write_summary(s, out_dir)
    from pipebot.hil.sweep.sweep_report import write_sweep_report

    files["report"] = write_sweep_report(out_dir)
    return SweepResult(plan, table, s, files, est)
