"""Running one chunk of a sweep's runs on one engine, in whichever process or Dask worker gets it.

A :class:`Chunk` carries everything its runs need (the base scenario's text, each run's overrides, the
design documents and where their firmware was built), so :func:`run_chunk` is a pure function of it: the
same chunk gives the same rows bit for bit in a pool process here, on a Dask worker, or in this process.

Engines:

- ``batch``: hil/batch/engine.py's ``run_batch``, all the chunk's runs of one design in one call
  (bit-identical per robot to ``pipebot hil --transport sil``);
- ``float``: hil/runners/float_model.py, the plant with the floating-point controller (no firmware, no
  sensors' noise or wire: true states in);
- ``sil``, ``serial``, ``can``, ``pil``: one :func:`pipebot.hil.runners.session.run` per run, plots off, in a
  temporary run folder.
"""
from __future__ import annotations

import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipebot.common.errors import UserError
from pipebot.hil.contract.transports import ENGINES, TRANSPORTS
from pipebot.hil.robot import scenario as _scenario
from pipebot.hil.sweep.rows import headroom_bits, run_row, saturation_level



@dataclass(frozen=True)
class ChunkRun:
    """One run as a chunk carries it."""

    index: int
    run_id: str
    overrides: tuple[tuple[str, Any], ...]
    design: str


@dataclass(frozen=True)
class Chunk:
    """Runs to do together, and what they need.

    Attributes
    ----------
    engine : str
    scenario_text, scenario_source : str
        The base scenario's TOML and its name for messages.
    runs : tuple of ChunkRun
    designs : dict
        ``hash8 -> (design.json dict, build folder or "", Design or None)``: the designs the runs use (the
        float engine gets the designer's Design object, whose K has every digit, made once by the sweep).
    checks : tuple of dict, optional
        The ``[[checks]]`` tables every run is judged by in place of the scenario's (the sweep's
        ``[checks]``; empty: none); None keeps the scenario's own.
    """

    engine: str
    scenario_text: str
    scenario_source: str
    runs: tuple[ChunkRun, ...]
    designs: dict[str, tuple[dict[str, Any], str, Any]]
    checks: tuple[dict[str, Any], ...] | None = None


def run_chunk(chunk: Chunk) -> list[dict[str, Any]]:
    """Every run of ``chunk``: one row each (:func:`pipebot.hil.sweep.rows.run_row` plus ``index`` and ``run_id``)."""
    raw = tomllib.loads(chunk.scenario_text)
    if chunk.checks is not None:  # the sweep's checks, not the scenario's: every engine judges these
        raw["checks"] = [dict(c) for c in chunk.checks]
    scenarios = [_scenario.validate(_scenario.with_overrides(raw, dict(r.overrides)), chunk.scenario_source)
                 for r in chunk.runs]
    if chunk.engine == "batch":
        rows = _batch(chunk, scenarios)
    elif chunk.engine == "float":
        rows = [_float(*chunk.designs[r.design][::2], sc) for r, sc in zip(chunk.runs, scenarios)]
    elif chunk.engine in TRANSPORTS:  # the firmware engines: one session per run
        rows = [_session(chunk.engine, *chunk.designs[r.design][:2], sc) for r, sc in zip(chunk.runs, scenarios)]
    else:
        raise UserError(f"--engine {chunk.engine}: choose one of {', '.join(ENGINES)}")
    return [{"index": r.index, "run_id": r.run_id, **row} for r, row in zip(chunk.runs, rows)]


# --- float -------------------------------------------------------------------------------

_DESIGNS: dict[str, Any] = {}  # design hash -> designer.design.Design, made once per process


def design_object(doc: dict[str, Any]):
    """The :class:`pipebot.designer.design.Design` behind a design.json (made again from its config, checked by hash)."""
    h = doc["design_hash"]
    if h not in _DESIGNS:
        from pipebot.designer import config
        from pipebot.designer.design import make_design

        inputs = doc["inputs"]
        design = make_design(config.validate(inputs["config"], str(inputs.get("source", ""))),
                             discrete=bool(inputs.get("discrete", False)))
        if design.hash != h:
            raise UserError(f"design {h[:8]}: its config makes design {design.hash[:8]} here (another pipebot "
                            f"version?); rerun the sweep to make it again")
        _DESIGNS[h] = design
    return _DESIGNS[h]


def _float(doc: dict[str, Any], design: Any, sc: _scenario.Scenario) -> dict[str, Any]:
    from pipebot.hil.runners import float_model

    design = design if design is not None else design_object(doc)
    arrays = float_model.run(sc, design)
    return run_row(sc, arrays, None, saturation_level(doc, "float"), design.pid.ts)


# --- one session per run ---------------------------------------------------------------------

def local_build_dir(doc: dict[str, Any]) -> Path:
    """Where a worker builds a design the sweep's own build folder does not reach (a remote Dask worker)."""
    return Path(tempfile.gettempdir()) / "pipebot-sweep-builds" / doc["design_hash"][:16]


def artifacts(doc: dict[str, Any], build_dir: str, engine: str):
    """The firmware of ``doc`` built under ``build_dir`` (by the sweep, before the runs), or built here now
    into this machine's temporary folder when that folder is not on this machine (a remote Dask worker)."""
    from pipebot.designer.firmware_build import Artifacts, build_firmware

    build = Path(build_dir) if build_dir else None
    if build is not None and (build / "fw-gcc" / "libpipebot_sil.so").exists():
        fw = build / "fw-gcc"
        elf = build / "fw-cortex-m3" / "pipebot-fw-cortex-m3.elf"
        return Artifacts(fw / "pipebot-fw", fw / "libpipebot_sil.so", build / "generated", False,
                         elf if engine == "pil" else None)
    local = local_build_dir(doc)
    art = build_firmware(doc, local)
    if engine == "pil":
        from dataclasses import replace

        art = replace(art, elf=build_firmware(doc, local, target="cortex-m3").elf)
    return art


def _session(engine: str, doc: dict[str, Any], build_dir: str, sc: _scenario.Scenario) -> dict[str, Any]:
    from pipebot.hil.runners.session import TransportOptions, run

    art = artifacts(doc, build_dir, engine)
    ts = 1.0 / float(doc["sampled"]["rate_hz"])
    with tempfile.TemporaryDirectory(prefix="pipebot-sweep-run-") as tmp:
        result = run(doc, sc, art, TransportOptions(transport=engine), Path(tmp), plot=False, progress=False)
        arrays = _read_trajectories(Path(tmp) / "trajectories.csv")
    # single runs give no raw values: the headroom column stays empty for them (the batch engine fills it)
    return run_row(sc, arrays, result.outcome.states_seen, saturation_level(doc, engine), ts,
                   error=result.outcome.error, metrics=result.metrics or None, checks=result.checks)


def _read_trajectories(path: Path) -> dict[str, np.ndarray] | None:
    from pipebot.hil.results.recorder import read_numeric_columns

    try:
        return read_numeric_columns(path)
    except OSError:  # the run stopped before it wrote one
        return None


# --- batch -------------------------------------------------------------------------------------

def batch_library_path(build_dir: str) -> Path:
    """Where :func:`pipebot.hil.batch.clib.batch_library` puts a build folder's library (the sweep builds it first)."""
    return Path(build_dir) / "fw-gcc" / "libpipebot_batch.so"


def _batch(chunk: Chunk, scenarios: list[_scenario.Scenario]) -> list[dict[str, Any]]:
    from pipebot.hil.batch.batch_run import raw_limits
    from pipebot.hil.batch.engine import run_batch

    rows: list[dict[str, Any] | None] = [None] * len(chunk.runs)
    for h8, (doc, build_dir, _) in chunk.designs.items():
        picked = [i for i, r in enumerate(chunk.runs) if r.design == h8]
        if not picked:
            continue
        so = batch_library_path(build_dir) if build_dir else None
        # the sweep built it (runner.build_designs); a worker on another machine builds its own, in its temp folder
        where = so if so is not None and so.exists() else local_build_dir(doc)
        results = run_batch(doc, [scenarios[i] for i in picked], where, metrics=True, keep_arrays=False)
        if len(results) != len(picked):
            raise RuntimeError(f"run_batch returned {len(results)} runs for {len(picked)} scenarios")
        ts = 1.0 / float(doc["sampled"]["rate_hz"])
        limits = raw_limits(doc)
        for i, b in zip(picked, results):
            rows[i] = run_row(scenarios[i], None, list(b.states_seen), 0.0, ts, error=b.error,
                              sat_steps=int(b.sat_steps), headroom=headroom_bits(dict(b.max_abs_raw), limits),
                              metrics=b.metrics or None, checks=b.checks, steps=b.steps)
    return rows  # type: ignore[return-value]
