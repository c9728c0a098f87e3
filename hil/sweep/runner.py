"""A whole sweep: plan, designs and firmware, chunks on this machine or a Dask cluster, table, summary, plots."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from pipebot.common.errors import UserError
from pipebot.hil.contract.transports import ENGINES
from pipebot.hil.sweep import results
from pipebot.hil.sweep.engines import Chunk, ChunkRun
from pipebot.hil.sweep.plan import Plan, make_plan
from pipebot.hil.sweep.progress import Progress
from pipebot.hil.contract.sweep_schema import Spec

MAX_CHUNK = {"batch": 1000, "float": 50}
"""Runs per chunk at most: the batch engine steps a chunk's robots together (1,000 is its sweet spot); a
single-run engine's chunk is a few seconds of work, so a lost worker costs little and the progress moves."""
DEFAULT_MAX_CHUNK = 20


@dataclass
class SweepResult:
    """What :func:`run_sweep` made."""

    plan: Plan
    rows: list[dict[str, Any]]
    summary: dict[str, Any]
    files: dict[str, Path]


def chunks_of(plan: Plan, engine: str, workers: int) -> list[Chunk]:
    """The plan's runs in chunks: about 4 per worker, each of at most :data:`MAX_CHUNK` runs, in run order."""
    n = len(plan.runs)
    size = max(1, min(MAX_CHUNK.get(engine, DEFAULT_MAX_CHUNK), math.ceil(n / (4 * max(1, workers)))))
    out = []
    for start in range(0, n, size):
        part = plan.runs[start:start + size]
        used = {r.design for r in part}
        designs = {h: (e.doc, str(e.folder / "build") if engine != "float" else "",
                       e.design if engine == "float" else None)
                   for h, e in plan.designs.items() if h in used}
        out.append(Chunk(engine, plan.scenario_text, plan.scenario_source,
                         tuple(ChunkRun(r.index, r.run_id, r.overrides, r.design) for r in part), designs))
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
              plots: bool = True) -> SweepResult:
    """Run every run of ``spec`` and write the results into ``out_dir``.

    Parameters
    ----------
    spec : Spec
    out_dir : Path
        Gets ``designs/<hash8>/`` (design.json, build/), results.parquet, results.csv, summary.json, PNGs.
    engine : str, optional
        The spec's engine by default.
    workers : int, optional
        Processes on this machine (default: its cores); not used with ``dask``.
    dask : str or cluster, optional
        A Dask scheduler's address (or cluster object): the chunks go there.
    progress, progress_enabled
        The progress line's stream (stderr) and whether to draw it (default: when it is a terminal).
    plots : bool
        Draw the PNGs.
    """
    from pipebot.hil.sweep.local import default_workers, run_local

    engine = engine or spec.engine
    if engine not in ENGINES:
        raise UserError(f"--engine {engine}: choose one of {', '.join(ENGINES)}")
    workers = workers or default_workers()
    if workers < 1 or workers > 1024:
        raise UserError(f"--workers {workers}: give 1 to 1024")
    start = time.monotonic()
    client = None
    if dask is not None:  # an unreachable scheduler is told before anything is made
        from pipebot.hil.sweep.dask_runner import connect

        client = connect(dask)
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        plan = make_plan(spec, out_dir)
        build_designs(plan, engine, workers=workers)
    except BaseException:
        if client is not None:
            client.close()
        raise
    chunks = chunks_of(plan, engine, workers if dask is None else 16)
    if client is not None:
        from pipebot.hil.sweep.dask_runner import run_dask

        stream, where = run_dask(chunks, client), f"dask {dask if isinstance(dask, str) else type(dask).__name__}"
    else:
        stream, where = run_local(chunks, workers), f"local, {workers} worker{'s' * (workers > 1)}"
    bar = Progress(len(plan.runs), progress, progress_enabled)
    rows: list[dict[str, Any]] = []
    try:
        for part in stream:
            rows.extend(part)
            bar.update(len(part), sum(1 for r in part if not r["passed"]))
    finally:
        bar.close()
    table = results.table(plan, rows, engine)  # checks that every run came back once
    parquet, csv_path = results.write_table(table, out_dir)
    wall = time.monotonic() - start
    s = results.summary(plan, table, engine, wall, where)
    files = {"parquet": parquet, "csv": csv_path}
    if plots:
        from pipebot.hil.sweep.figures import draw

        files.update(draw(plan, table, out_dir))
    s["plots"] = {k: str(v) for k, v in files.items() if k not in ("parquet", "csv")}
    files["summary"] = results.write_summary(s, out_dir)
    return SweepResult(plan, table, s, files)
