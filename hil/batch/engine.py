"""The batched engine: N scenarios of one design in one C loop, each bit-identical to its single run.

:func:`run_batch` steps every scenario's robot and firmware instance
(firmware/ports/sil/pb_sil_batch.c: the SIL application, the sensors'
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
refused (:class:`~hil.batch.inputs.BatchInputError`, naming it).
"""
from __future__ import annotations

import ctypes
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from pipebot.common.errors import UserError
from pipebot.designer.firmware_build import Artifacts
from pipebot.designer.wire import STATES, by_name
from pipebot.hil.batch import clib
from pipebot.hil.batch.clib import FRAME_DTYPE, FRAMES_PER_STEP, RESULT_DTYPE, BatchLibrary, batch_library
from pipebot.hil.batch.inputs import (BatchInputError, DesignConstants, RobotInputs, design_constants, draw_noise,
                              robot_inputs, v_ref_column)
from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.results.metrics import CheckResult, Trajectory, compute, evaluate
from pipebot.hil.results.recorder import NUMERIC_COLUMNS
from pipebot.hil.robot.plant import HIL_SUBSTEPS, params_from_design
from pipebot.hil.robot.scenario import Scenario
from pipebot.hil.robot.sensors import PlantDiverged, _diverged

RAW_NAMES = ("PHI", "PHIDOT", "PSI", "PSIDOT", "OMEGA1", "OMEGA2", "OMEGA3", "V_REF", "TAU1", "TAU2", "TAU3",
             "INTEG1", "INTEG2", "INTEG3", "DERIV1", "DERIV2", "DERIV3")
"""Keys of :attr:`BatchRun.max_abs_raw` (pb_sil_batch.h PB_BATCH_ABS_*): the input signals as sent, the answered
torques, and each wheel's integrator I and derivative state D (Q(f_a), after each period)."""

NOISE_BUDGET_BYTES = 64 * 2**20
"""The noise of one block at most (N = 10,000 noisy robots: blocks of about 120 steps)."""
MAX_BLOCK_STEPS = 2048
"""Steps per C call at most: a stop signal waits at most one block."""
DEFAULT_GROUP = 1024
"""Robots per C batch when the arrays are not kept (their memory is then one group's)."""


@dataclass
class BatchRun:
    """One scenario's run in a batch (common.md, section 2).

    Attributes
    ----------
    arrays : dict of str to ndarray, or None
        The recorder's numeric columns (``NUMERIC_COLUMNS``), one value per step
        recorded; None when run with ``keep_arrays=False``. Views into the
        batch's arrays (no copy): keeping one run keeps its group's memory.
    firmware_state, firmware_reason : ndarray of uint8
        Per step, the last STATUS's STATE and REASON (designer/wire.py STATES, REASONS).
    tau_raw : ndarray (steps, 3) of int16
        The raw torques of each step's TORQUE answer (0 where none came).
    states_seen : list of str
        The firmware's states in the order they were reported (each differs from the one before).
    sat_steps : int
        Steps whose answered torque reached the limit (``tau_limit``) on some wheel.
    max_abs_raw : dict of str to int
        Largest ``|raw|`` of each :data:`RAW_NAMES` signal over the run.
    steps : int
        Rows recorded (fewer than ``steps_planned`` when the run stopped: ``error`` says why).
    frames : ndarray of FRAME_DTYPE, or None
        The captured robot's frames (``capture=``), in the order they crossed.
    """

    scenario: Scenario
    steps: int
    steps_planned: int
    arrays: dict[str, np.ndarray] | None
    firmware_state: np.ndarray | None
    firmware_reason: np.ndarray | None
    tau_raw: np.ndarray | None
    states_seen: list[str]
    sat_steps: int
    max_abs_raw: dict[str, int]
    missed_steps: int = 0
    late_answers: int = 0
    error: str | None = None
    final_state: np.ndarray = field(default_factory=lambda: np.zeros(6))
    metrics: dict[str, Any] = field(default_factory=dict)
    checks: list[CheckResult] = field(default_factory=list)
    frames: np.ndarray | None = None

    @property
    def seed(self) -> int:
        """The seed of the run's sensor noise (``[sensors] seed``)."""
        return self.scenario.sensors.seed

    @property
    def passed(self) -> bool:
        """No error and every check passed (as ``RunResult.passed`` of a lockstep run)."""
        return self.error is None and all(c.passed for c in self.checks)

    @property
    def stayed_in_run(self) -> bool:
        """The firmware reached RUN and never left it, and the run went to its end."""
        seen = self.states_seen
        return self.error is None and "RUN" in seen and seen[seen.index("RUN"):] == ["RUN"]


def raw_limits(doc: dict[str, Any]) -> dict[str, int]:
    """The largest ``|raw|`` each :data:`RAW_NAMES` signal may take: the headroom's denominator.

    The input signals: their wire range (designer/wire.py); the torques: ``tau_limit``; the integrators:
    ``i_limit``; the derivative states: ``d_limit`` (design.json ``fixed_point.pid_coefficients``).
    """
    msgs = by_name(doc)
    sig = {(m, s.name): max(abs(s.raw_min), abs(s.raw_max)) for m in ("IMU", "WHEELS", "SETPOINT")
           for s in msgs[m].signals}
    pid = doc["fixed_point"]["pid_coefficients"]
    out = {n: sig[("IMU", n)] for n in RAW_NAMES[:4]}
    out.update({n: sig[("WHEELS", n)] for n in RAW_NAMES[4:7]})
    out["V_REF"] = sig[("SETPOINT", "V_REF")]
    out.update({n: int(pid["tau_limit"]) for n in RAW_NAMES[8:11]})
    out.update({n: int(pid["i_limit"]) for n in RAW_NAMES[11:14]})
    out.update({n: int(pid["d_limit"]) for n in RAW_NAMES[14:]})
    return out


class BatchEngine:
    """One design's batch library, wire constants and base parameters, ready for any number of batches.

    Parameters
    ----------
    doc : dict
        ``design.json`` as a dict.
    where : BatchLibrary, Artifacts, or path
        Where the library is (:func:`hil.batch.clib.batch_library`): a build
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
            runs.extend(_run_group(self.lib, self.const, group, inp, cap, metrics, keep_arrays, block_steps,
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


class _Group:
    """One C batch: the inputs, the instances, the outputs, and the pb_batch_t pointing at them."""

    def __init__(self, lib: BatchLibrary, const: DesignConstants, inp: RobotInputs, capture: int | None,
                 block: int) -> None:
        n = len(inp.cfg)
        self.n_max = int(inp.n_steps.max())
        self.inp = inp
        self.robots = np.zeros(n * lib.robot_size, dtype=np.uint8)
        self.cols = np.zeros((clib.N_COLUMNS, n, self.n_max))
        self.fw_state = np.zeros((n, self.n_max), dtype=np.uint8)
        self.fw_reason = np.zeros((n, self.n_max), dtype=np.uint8)
        self.tau_raw = np.zeros((n, self.n_max, 3), dtype=np.int16)
        self.imu_fifo = np.zeros(max(1, inp.imu_fifo_words), dtype=np.int16)
        self.enc_fifo = np.zeros(max(1, inp.enc_fifo_words), dtype=np.int16)
        self.imu_noise = np.zeros((max(1, len(inp.imu_rngs)), block, 4))
        self.enc_noise = np.zeros((max(1, len(inp.enc_rngs)), block, 3))
        self.frames = np.zeros(2 + FRAMES_PER_STEP * block if capture is not None else 1, dtype=FRAME_DTYPE)
        b = clib.Batch()
        b.n_robots, b.n_params, b.substeps = n, inp.params.shape[1], HIL_SUBSTEPS
        b.capture_robot = -1 if capture is None else capture
        b.period_s, b.tau_lsb = const.period_s, const.tau_lsb
        b.chan = const.c_channels()
        b.cfg, b.params = inp.cfg.ctypes.data, inp.params.ctypes.data
        b.seg_step, b.seg_raw = inp.seg_step.ctypes.data or None, inp.seg_raw.ctypes.data or None
        b.imu_fifo, b.enc_fifo = self.imu_fifo.ctypes.data, self.enc_fifo.ctypes.data
        b.imu_noise, b.enc_noise = self.imu_noise.ctypes.data, self.enc_noise.ctypes.data
        b.noise_steps, b.noise_k0 = block, 0
        b.out_stride, b.out_k0 = self.n_max, 0
        for j in range(clib.N_COLUMNS):
            b.out_col[j] = self.cols[j].ctypes.data
        b.out_fw_state, b.out_fw_reason = self.fw_state.ctypes.data, self.fw_reason.ctypes.data
        b.out_tau_raw = self.tau_raw.ctypes.data
        b.capture, b.capture_cap = self.frames.ctypes.data, len(self.frames)
        self.batch = b
        self.captured: list[np.ndarray] = []

    def drain(self) -> None:
        """Keep the frames captured by the last call and empty the buffer."""
        n = self.batch.capture_n
        if n > len(self.frames):
            raise RuntimeError(f"the frame capture overflowed: {n} frames, room for {len(self.frames)}")
        if self.batch.capture_robot >= 0 and n:
            self.captured.append(self.frames[:n].copy())
        self.batch.capture_n = 0


def _block_steps(inp: RobotInputs, n_max: int, block_steps: int | None) -> int:
    if block_steps is not None:
        if block_steps < 1:
            raise UserError(f"block_steps={block_steps}: must be at least 1")
        return min(block_steps, n_max)
    per_step = 8 * (4 * len(inp.imu_rngs) + 3 * len(inp.enc_rngs))
    fits = NOISE_BUDGET_BYTES // per_step if per_step else n_max
    return max(1, min(n_max, MAX_BLOCK_STEPS, fits))


def _run_group(lib: BatchLibrary, const: DesignConstants, scenarios: list[Scenario], inp: RobotInputs,
               capture: int | None, metrics: bool, keep_arrays: bool, block_steps: int | None,
               progress: Callable[[int], None] | None) -> list[BatchRun]:
    n_max = int(inp.n_steps.max())
    block = _block_steps(inp, n_max, block_steps)
    g = _Group(lib, const, inp, capture, block)
    b = ctypes.byref(g.batch)
    robots = g.robots.ctypes.data
    lib.lib.pb_batch_init(b, robots)
    g.drain()
    for k0 in range(0, n_max, block):
        k1 = min(n_max, k0 + block)
        draw_noise(inp.imu_rngs, g.imu_noise, inp.n_steps, k0, k1)
        draw_noise(inp.enc_rngs, g.enc_noise, inp.n_steps, k0, k1)
        g.batch.noise_k0 = k0
        running = lib.lib.pb_batch_run(b, robots, k1)
        g.drain()
        if progress:
            progress(int(np.minimum(inp.n_steps, k1).sum()))
        if not running:
            break
    results = np.zeros(len(scenarios), dtype=RESULT_DTYPE)
    lib.lib.pb_batch_results(b, robots, results.ctypes.data)
    frames = np.concatenate(g.captured) if g.captured else np.zeros(0, dtype=FRAME_DTYPE)
    return [_run_of(sc, i, g, results[i], inp, const, metrics, keep_arrays,
                    frames if capture == i else None) for i, sc in enumerate(scenarios)]


def _error(status: int, sc: Scenario, r: np.void, p: Any, ts: float) -> str | None:
    if status == clib.DONE:
        return None
    if status == clib.DIVERGED:
        return _diverged_message(r, p, int(r["steps_done"]), ts)
    if status == clib.NO_STATUS:
        return "the firmware did not answer the set-point with a STATUS"
    raise RuntimeError(f"{sc.name}: the batch loop stopped with status {status} at step {int(r['steps_done'])} "
                       "(a NaN reading or arrays that did not cover a step: a bug of hil/batch)")


def _diverged_message(r: np.void, p: Any, k: int, ts: float) -> str:
    """The single run's PlantDiverged message (hil/robot/sensors.py builds it from the same values)."""
    t = 0.0
    for _ in range(k):  # Plant.t_s: the sum of the periods stepped, added one by one
        t += ts
    y = np.array(r["y"], dtype=float)
    plant = types.SimpleNamespace(params=p, t_s=t)
    try:
        _diverged(plant, y, np.full(3, y[0] / p.wheel_radius_m), np.full(3, y[1] / p.wheel_radius_m))
    except PlantDiverged as exc:
        return str(exc)
    return f"the simulated robot diverged at t = {t:.4f} s"


def _run_of(sc: Scenario, i: int, g: _Group, r: np.void, inp: RobotInputs, const: DesignConstants, metrics: bool,
            keep_arrays: bool, frames: np.ndarray | None) -> BatchRun:
    n = int(r["steps_done"])
    ts = const.period_s
    t = np.arange(n, dtype=float) * ts  # k * ts, as the single run's t = k * ts
    arrays = {"t_s": t}
    for j, name in enumerate(NUMERIC_COLUMNS[1:9]):
        arrays[name] = g.cols[j, i, :n]
    arrays["v_ref_mps"] = v_ref_column(sc, t)
    n_seen = int(r["n_seen"])
    seen = [STATES[int(s)] for s in r["seen"][:min(n_seen, clib.MAX_SEEN)]]
    run = BatchRun(
        scenario=sc, steps=n, steps_planned=int(inp.n_steps[i]),
        arrays=arrays if keep_arrays else None,
        firmware_state=g.fw_state[i, :n] if keep_arrays else None,
        firmware_reason=g.fw_reason[i, :n] if keep_arrays else None,
        tau_raw=g.tau_raw[i, :n] if keep_arrays else None,
        states_seen=seen, sat_steps=int(r["sat_steps"]),
        max_abs_raw={name: int(v) for name, v in zip(RAW_NAMES, r["max_abs"])},
        missed_steps=int(r["missed_steps"]), late_answers=int(r["late_answers"]),
        error=_error(int(r["status"]), sc, r, inp.robot_params[i], ts),
        final_state=np.array(r["y"], dtype=float), frames=frames)
    if metrics and n > 1:  # as hil/runners/session.py run: two samples at least
        traj = Trajectory.from_arrays(arrays["t_s"], arrays["v_mps"], arrays["phi_rad"], arrays["phidot_radps"],
                                      arrays["psi_rad"], arrays["psidot_radps"], arrays["tau1_Nm"],
                                      arrays["tau2_Nm"], arrays["tau3_Nm"], arrays["v_ref_mps"])
        run.metrics = compute(traj, sc.metric_options)
        run.checks = evaluate(sc.checks, run.metrics)
    return run


def frame_messages(frames: np.ndarray, period_s: float) -> list[tuple[float, int, bytes, bool]]:
    """The captured frames as the lockstep runner books them into its recorder: ``(t, can_id, data, tx)``.

    The capture keeps the order the frames crossed (the SIL application
    answers a SETPOINT at once); the runner sends all of a step's messages and
    then reads the answers (``Plain.exchange``), so its recorder books a
    step's frames sent first, then those received, each in order. This gives
    that order: the handshake's at t = 0.0, step k's at ``k * period_s``
    (lockstep.py's ``t``).
    """
    out: list[tuple[float, int, bytes, bool]] = []
    rx: list[tuple[float, int, bytes, bool]] = []
    group = None
    for f in frames:
        here = (bool(f["handshake"]), int(f["step"]))
        if here != group:
            out += rx
            rx, group = [], here
        m = (0.0 if f["handshake"] else int(f["step"]) * period_s, int(f["can_id"]), bytes(f["data"][:int(f["len"])]),
             bool(f["tx"]))
        (out if m[3] else rx).append(m)
    return out + rx
