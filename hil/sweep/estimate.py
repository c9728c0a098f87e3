"""Before a sweep starts: its memory per worker, disk and time, from the spec alone, and the limits it keeps.

:func:`estimate` reads the spec, its base scenario and design config (no design is made, nothing runs):
the runs, the longest run's steps (``scenario.duration_s`` x ``config.control.rate_hz``, the largest of the
base and every fixed, swept or drawn value), the designs to make and build (the distinct ``config.*``
value sets, at most), and from them, with the measured costs below:

- memory per worker: the worker process, plus one chunk's runs in flight. The batch engine steps a
  chunk's robots together and keeps every robot's per-step columns (about :data:`BATCH_BYTES_PER_ROBOT_STEP`),
  so :func:`chunk_size` bounds a batch chunk by :data:`CHUNK_MEMORY_BYTES`: a 600 s scenario on a 1,000-point
  grid used to give 125-robot chunks of 7.5 GB each; now 8 robots. The other engines run one run at a time;
- disk: the table's rows, each design's folder, the figures, and a single-run engine's temporary run folder;
- time: robot-steps x the cost of a step on the engine, spread over the workers, plus the designs.

:func:`problems` holds the estimate to the limits: memory per worker above half of this machine's RAM
shared by the workers (a Dask worker's own memory limit on a cluster), more to write than the disk has
free, more than :data:`MAX_DESIGNS` designs, more than :data:`MAX_TIME_S`. ``pipebot sweep`` refuses such a
sweep in one line (exit 2) unless ``--force``.

The costs were measured on the project's 2-core machine (2026-12-22, shared, load 2-4): the batch engine
83-114 bytes and 0.7-2.1 us per robot-step (paper-3, 13 to 400 robots); a sil run 1.9 KiB and 100-140 us
per step; the float model 0.8 KiB and 36 us per step; a worker with the harness imported 140-170 MiB;
``make_design`` 54 ms; a design's batch build a few seconds of gcc. They are estimates ("about"), within
a factor of 2 on a loaded machine; tests/test_sweep_estimate.py holds the memory one to a measured chunk.
"""
from __future__ import annotations

import math
import os
import shutil
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from pipebot.hil.contract.sweep_schema import CONFIG_PREFIX, Spec
from pipebot.hil.robot import scenario as _scenario

MAX_CHUNK = {"batch": 1000, "float": 50}
"""Runs per chunk at most: the batch engine steps a chunk's robots together (1,000 is its sweet spot); a
single-run engine's chunk is a few seconds of work, so a lost worker costs little and the progress moves."""
DEFAULT_MAX_CHUNK = 20
CHUNK_MEMORY_BYTES = 512 * 2**20
"""A batch chunk's per-step arrays at most (robots x steps x :data:`BATCH_BYTES_PER_ROBOT_STEP`)."""

BATCH_BYTES_PER_ROBOT_STEP = 100   # measured 83-114: 8 float64 columns, states, raw torques, noise blocks
SESSION_BYTES_PER_STEP = 2048      # measured 1.9 KiB: the recorder's columns and frames of a single run
FLOAT_BYTES_PER_STEP = 1024        # measured 0.8 KiB: the float model's arrays
PROCESS_BYTES = 200 * 2**20        # a worker with the harness imported (measured 140-170 MiB resident)
BATCH_STEP_S = 4e-6                # per robot-step (measured 0.7-2.1 us idle; 19.5 s for roa at load 3)
FLOAT_STEP_S = 40e-6               # measured 36 us
SESSION_STEP_S = 150e-6            # per step and run_pool.RUN_COST unit (sil 1: measured 100-140 us)
RUN_S = {"batch": 0.001, "float": 0.005}
SESSION_RUN_S = 0.1                # a single run's start (a firmware process, a link) and its files
DESIGN_S = 0.06                    # make_design (measured 54 ms)
BUILD_S = {"float": 0.0, "batch": 8.0, "pil": 20.0}
DEFAULT_BUILD_S = 8.0
ROW_BYTES = 2048                   # one row in results.csv and results.parquet (about 60 columns)
DESIGN_BYTES = {"float": 16 * 2**10, "batch": 256 * 2**10, "pil": 4 * 2**20}
DEFAULT_DESIGN_BYTES = 2**20
FIGURES_BYTES = 2 * 2**20          # the PNGs and report.html
TEMP_RUN_BYTES_PER_STEP = 1024     # a single-run engine's temporary run folder (trajectories.csv, can.log)

MAX_DESIGNS = 100
"""Designs one sweep may make and build without ``--force`` (each is a design and a gcc build: seconds)."""
MAX_TIME_S = 24 * 3600.0
"""The longest estimated sweep without ``--force``."""


@dataclass(frozen=True)
class Estimate:
    """What a sweep will take, before it starts (the module docstring says how each is reckoned)."""

    runs: int
    steps: int
    """The longest run's control periods."""
    designs: int
    """Designs to make and build, at most (two value sets may give one design)."""
    engine: str
    workers: int
    where: str
    chunk_runs: int
    memory_per_worker_bytes: int
    disk_bytes: int
    time_s: float
    memory_limit_bytes: int | None
    """Per worker: half of this machine's RAM over the local workers, or a Dask worker's limit (None: unknown)."""
    free_disk_bytes: int | None

    def line(self) -> str:
        """The estimate in one line."""
        lim = f" (limit {size(self.memory_limit_bytes)})" if self.memory_limit_bytes else ""
        free = f" (free {size(self.free_disk_bytes)})" if self.free_disk_bytes is not None else ""
        return (f"sweep: estimate {self.runs} runs x {self.steps} steps on {self.engine} ({self.where}), "
                f"{self.designs} design{'s' * (self.designs != 1)}: about {size(self.memory_per_worker_bytes)} "
                f"per worker{lim}, {size(self.disk_bytes)} on disk{free}, {duration(self.time_s)}")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def size(n: float | None) -> str:
    """Bytes as KiB, MiB or GiB, 3 digits."""
    if n is None:
        return "?"
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{int(n)} B"


def duration(s: float) -> str:
    """Seconds as s, min or h."""
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


def chunk_size(engine: str, n_runs: int, workers: int, steps: int) -> int:
    """Runs per chunk: about 4 chunks per worker, at most :data:`MAX_CHUNK`, and a batch chunk's arrays at most
    :data:`CHUNK_MEMORY_BYTES` (a long scenario runs fewer robots at once, not more memory)."""
    n = max(1, min(MAX_CHUNK.get(engine, DEFAULT_MAX_CHUNK), math.ceil(n_runs / (4 * max(1, workers)))))
    if engine == "batch":
        n = min(n, max(1, CHUNK_MEMORY_BYTES // (max(1, steps) * BATCH_BYTES_PER_ROBOT_STEP)))
    return n


def longest_steps(spec: Spec) -> int:
    """The longest run's control periods: the longest duration at the fastest rate the spec gives (the base
    scenario's and config's, or the values that replace them)."""
    text, source = _scenario.source_text(spec.scenario)
    try:
        base = _scenario.validate(tomllib.loads(text), source).duration_s
    except tomllib.TOMLDecodeError as exc:
        raise _scenario.ScenarioError(f"{source}: not valid TOML: {' '.join(str(exc).split())}") from None
    from pipebot.designer import config as _config
    from pipebot.hil.sweep.plan import base_config_raw

    raw, cfg_source = base_config_raw(spec)
    rate = float(_config.validate(raw, cfg_source)["control"]["rate_hz"])
    # a fixed, swept or drawn value replaces the base one in every run
    dur = max(_values(spec, "scenario.duration_s") or [base])
    rate = max(_values(spec, "config.control.rate_hz") or [rate])
    return max(1, int(math.ceil(dur * rate)))


def _values(spec: Spec, key: str) -> list[float]:
    """Every value ``key`` takes in the spec (a drawn one: its upper bound, or mean + 6 std)."""
    out = [v for k, v in spec.fixed if k == key]
    out += [v for g in spec.grids if g.key == key for v in g.values]
    for d in spec.monte_carlo.params if spec.monte_carlo else ():
        if d.key == key:
            a = dict(d.args)
            out.append(a["high"] if "high" in a else a["mean"] + 6 * a["std"])
    return [float(v) for v in out if isinstance(v, (int, float)) and not isinstance(v, bool)]


def designs_at_most(spec: Spec) -> int:
    """Designs the spec can make: the product of each swept ``config.*`` key's distinct values (a drawn one:
    every draw), at most one per run."""
    n = 1
    for g in spec.grids:
        if g.key.startswith(CONFIG_PREFIX):
            n *= len({repr(v) for v in g.values})
    mc = spec.monte_carlo
    if mc is not None and any(d.key.startswith(CONFIG_PREFIX) for d in mc.params):
        n *= mc.draws
    return min(n, spec.n_runs)


def machine_ram_bytes() -> int | None:
    """This machine's RAM, or the cgroup's limit when smaller (a container)."""
    try:
        ram = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        ram = None
    try:
        text = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if text.isdigit():
            ram = min(ram, int(text)) if ram else int(text)
    except OSError:
        pass
    return ram


def free_disk_bytes(out_dir: Path) -> int | None:
    """Free bytes on the file system ``out_dir`` is (or will be) on."""
    p = Path(out_dir).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return shutil.disk_usage(p).free
    except OSError:
        return None


def estimate(spec: Spec, engine: str, workers: int, out_dir: Path, where: str = "",
             worker_memory_limit: int | None = None, ram_bytes: int | None = None,
             free_bytes: int | None = None, local: bool = True) -> Estimate:
    """The estimate of running ``spec`` on ``engine`` with ``workers`` workers into ``out_dir``.

    Parameters
    ----------
    spec : Spec
    engine : str
    workers : int
        Processes at once (local), or the Dask workers' threads.
    out_dir : Path
        Where the sweep writes (its file system's free space).
    where : str
        For the line: ``local, 2 workers`` or ``dask tcp://...``.
    worker_memory_limit : int, optional
        A Dask worker's memory limit (the smallest), when known.
    ram_bytes, free_bytes : int, optional
        This machine's RAM and the free disk space (default: measured here).
    local : bool
        The workers are this machine's processes (their memory is this machine's).
    """
    steps = longest_steps(spec)
    runs = spec.n_runs
    designs = designs_at_most(spec)
    chunk = chunk_size(engine, runs, workers, steps)
    if engine == "batch":
        in_flight = chunk * steps * BATCH_BYTES_PER_ROBOT_STEP
        step_s, run_s = BATCH_STEP_S, RUN_S["batch"]
        temp = 0
    elif engine == "float":
        in_flight, step_s, run_s, temp = steps * FLOAT_BYTES_PER_STEP, FLOAT_STEP_S, RUN_S["float"], 0
    else:
        from pipebot.hil.runners.run_pool import run_cost  # the transports' relative costs, reproduce's too

        in_flight = steps * SESSION_BYTES_PER_STEP
        step_s, run_s = SESSION_STEP_S * max(1, run_cost(engine)), SESSION_RUN_S
        temp = workers * steps * TEMP_RUN_BYTES_PER_STEP
    memory = PROCESS_BYTES + in_flight
    disk = (runs * ROW_BYTES + designs * DESIGN_BYTES.get(engine, DEFAULT_DESIGN_BYTES) + FIGURES_BYTES + temp)
    busy = max(1, min(workers, math.ceil(runs / chunk)))
    build = designs * BUILD_S.get(engine, DEFAULT_BUILD_S) / max(1, min(workers if local else 1, designs))
    time_s = designs * DESIGN_S + build + runs * (steps * step_s + run_s) / busy
    if local:
        ram = ram_bytes if ram_bytes is not None else machine_ram_bytes()
        limit = ram // 2 // max(1, workers) if ram else None
    else:
        limit = worker_memory_limit or None
    free = free_bytes if free_bytes is not None else free_disk_bytes(out_dir)
    return Estimate(runs, steps, designs, engine, workers, where or f"{workers} workers", chunk, int(memory),
                    int(disk), float(time_s), limit, free)


def problems(est: Estimate) -> list[str]:
    """Each limit the estimate goes past, in words; empty: it may run."""
    out = []
    if est.memory_limit_bytes and est.memory_per_worker_bytes > est.memory_limit_bytes:
        out.append(f"about {size(est.memory_per_worker_bytes)} per worker, more than {size(est.memory_limit_bytes)} "
                   f"(half the RAM over {est.workers} workers): fewer --workers or a shorter scenario.duration_s")
    if est.free_disk_bytes is not None and est.disk_bytes > est.free_disk_bytes:
        out.append(f"about {size(est.disk_bytes)} to write, {size(est.free_disk_bytes)} free: another -o folder "
                   f"or fewer runs")
    if est.designs > MAX_DESIGNS:
        out.append(f"up to {est.designs} designs to make and build, more than {MAX_DESIGNS}: fewer config.* values")
    if est.time_s > MAX_TIME_S:
        out.append(f"about {duration(est.time_s)}, more than {duration(MAX_TIME_S)}: fewer runs or more workers")
    return out
