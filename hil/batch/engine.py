"""The batched engine: N scenarios of one design in one C loop, each bit-identical to its single run.

:func:`run_batch` steps every scenario's robot and firmware instance
(hil/batch/c/pb_sil_batch.c: the SIL application, the sensors'
quantization, the generated plant model) in blocks of steps, drawing the
sensor noise in Python from the generators the single run uses
(hil/batch/inputs.py). Per scenario it gives what ``pipebot hil --transport
sil`` of the same scenario and seed records (the torques, the trajectory's
floats, the firmware's state per step), bit for bit, plus what a sweep needs:
the saturated steps and the largest raw value of every fixed-point signal.

Scenarios in one batch may differ in anything but the design: initial state,
duration (a robot that finishes stops; its arrays are its own length),
set-point profile, sensors (noise, bias, latency, counts, seed), flow and the
``[plant]`` overrides (``Scenario.params``). A scenario with ``[[faults]]`` is
refused (:class:`~pipebot.hil.batch.inputs.BatchInputError`, naming it).

Here: the engine of one design and the groups its robots run in; one group's C
batch is hil/batch/batch_group.py, a robot's result hil/batch/batch_run.py, its
captured frames in the recorder's order hil/batch/captured_frames.py.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

from pipebot.common.errors import UserError
from pipebot.designer.firmware_build import Artifacts
from pipebot.hil.batch.batch_group import run_group
from pipebot.hil.batch.batch_run import BatchRun
from pipebot.hil.batch.clib import BatchLibrary, batch_library
from pipebot.hil.batch.inputs import BatchInputError, design_constants, robot_inputs
from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.robot.plant import params_from_design
from pipebot.hil.robot.scenario import Scenario

DEFAULT_GROUP = 1024
"""Robots per C batch when the arrays are not kept (their memory is then one group's)."""


class BatchEngine:
    """One design's batch library, wire constants and base parameters, ready for any number of batches.

    Parameters
    ----------
    doc : dict
        ``design.json`` as a dict.
    where : BatchLibrary, Artifacts, or path
        Where the library is (:func:`pipebot.hil.batch.clib.batch_library`): a build
        folder (built there if need be), a ``pipebot build`` result, or the ``.so``.
    cc : str
        Compiler, when it has to be built.
    """

    def __init__(self, doc: dict[str, Any], where: Any, cc: str = "gcc") -> None:
        self.doc = doc
        self.lib = batch_library(doc, where, cc)
        self.const = design_constants(doc, Wire(self.lib.generated / "pipebot.dbc"))
        self.base = params_from_design(doc)

    def run(self, scenarios: Sequence[Scenario], *, capture: int | None = None, metrics: bool = True,
            keep_arrays: bool = True, group_size: int | None = None, block_steps: int | None = None,
            progress: Callable[[int, int], None] | None = None) -> list[BatchRun]:
        """Run ``scenarios``; the keywords as :func:`run_batch`'s."""
        scenarios = list(scenarios)
        _refuse_faults(scenarios)
        if capture is not None and not 0 <= capture < len(scenarios):
            raise UserError(f"capture={capture}: there are {len(scenarios)} scenarios")
        if not scenarios:
            return []
        size = group_size if group_size is not None else len(scenarios) if keep_arrays else DEFAULT_GROUP
        if size < 1:
            raise UserError(f"group_size={group_size}: must be at least 1")
        runs: list[BatchRun] = []
        total = sum(sc.periods(self.const.period_s) for sc in scenarios) if progress else 0
        done = 0
        for g0 in range(0, len(scenarios), size):
            group = scenarios[g0:g0 + size]
            cap = None if capture is None or not g0 <= capture < g0 + len(group) else capture - g0
            inp = robot_inputs(self.base, group, self.const)
            report = None if progress is None else (lambda k, _done=done: progress(_done + k, total))
            runs.extend(run_group(self.lib, self.const, group, inp, cap, metrics, keep_arrays, block_steps,
                                   report))
            done += int(inp.n_steps.sum())
        return runs


def _refuse_faults(scenarios: Sequence[Scenario]) -> None:
    for sc in scenarios:
        if sc.faults:
            raise BatchInputError(f"{sc.name}: a scenario with [[faults]] cannot run in the batched engine "
                                  "(it has no fault layer); run it alone with `pipebot hil`")


_engines: dict[tuple[str, str, str], BatchEngine] = {}


def run_batch(doc: dict[str, Any], scenarios: Sequence[Scenario], sil_dir_or_artifacts: Any, *, cc: str = "gcc",
              capture: int | None = None, metrics: bool = True, keep_arrays: bool = True,
              group_size: int | None = None, block_steps: int | None = None,
              progress: Callable[[int, int], None] | None = None) -> list[BatchRun]:
    """Run ``scenarios`` (all of design ``doc``) in the batched engine.

    Parameters
    ----------
    doc : dict
        ``design.json`` as a dict.
    scenarios : sequence of Scenario
        One robot each; any mix without ``[[faults]]``.
    sil_dir_or_artifacts : BatchLibrary, Artifacts, or path
        Where the library is (:class:`BatchEngine`). The engine is kept per
        process, design and place, so repeated calls (a sweep's chunks) load
        and build once.
    cc : str
        Compiler, when it has to be built.
    capture : int, optional
        Index of a scenario whose every frame (sent and received, in order) is
        kept in its :attr:`BatchRun.frames`.
    metrics : bool
        Compute each run's metrics and checks (hil.results.metrics, as ``pipebot hil`` does).
    keep_arrays : bool
        Keep each run's per-step arrays; without, they are dropped once the
        metrics are computed and the robots run in groups of ``group_size``
        (default 1024), so memory is one group's.
    group_size : int, optional
        Robots per C batch (default: all of them when the arrays are kept);
        1 runs each scenario alone.
    block_steps : int, optional
        Steps per C call (default: as many as the noise budget allows, at most 2048).
    progress : callable, optional
        ``progress(robot_steps_done, robot_steps_total)`` after each block.

    Returns
    -------
    list of BatchRun
        In the order of ``scenarios``.

    Raises
    ------
    UserError
        A scenario it cannot run (``[[faults]]``: named, before anything is
        built), a library of another design, a failed build.
    """
    scenarios = list(scenarios)
    _refuse_faults(scenarios)
    if not scenarios:
        return []
    where = sil_dir_or_artifacts
    key = (doc["design_hash"], str(where.path if isinstance(where, BatchLibrary) else
                                   where.generated if isinstance(where, Artifacts) else Path(where).resolve()), cc)
    if key not in _engines:
        _engines[key] = BatchEngine(doc, where, cc)
    return _engines[key].run(scenarios, capture=capture, metrics=metrics, keep_arrays=keep_arrays,
                             group_size=group_size, block_steps=block_steps, progress=progress)
