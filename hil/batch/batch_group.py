"""One C batch of robots: its arrays, the ``pb_batch_t`` pointing at them, stepped in blocks, read back as runs.

The noise is drawn in Python block by block (hil/batch/inputs.py), at most :data:`NOISE_BUDGET_BYTES` at a
time; the C loop (hil/batch/c/pb_sil_batch.c) steps every robot through the block; at the end each robot's
arrays, states and counters become its :class:`~pipebot.hil.batch.batch_run.BatchRun`.
"""
from __future__ import annotations

import ctypes
import types
from typing import Any, Callable

import numpy as np

from pipebot.common.errors import UserError
from pipebot.designer.wire import STATES
from pipebot.hil.batch import clib
from pipebot.hil.batch.batch_run import RAW_NAMES, BatchRun
from pipebot.hil.batch.clib import FRAME_DTYPE, FRAMES_PER_STEP, RESULT_DTYPE, BatchLibrary
from pipebot.hil.batch.inputs import DesignConstants, RobotInputs, draw_noise, v_ref_column
from pipebot.hil.results.metrics import Trajectory, compute, evaluate
from pipebot.hil.results.recorder import NUMERIC_COLUMNS
from pipebot.hil.robot.plant import HIL_SUBSTEPS
from pipebot.hil.robot.scenario import Scenario
from pipebot.hil.robot.sensors import PlantDiverged, _diverged

NOISE_BUDGET_BYTES = 64 * 2**20
"""The noise of one block at most (N = 10,000 noisy robots: blocks of about 120 steps)."""
MAX_BLOCK_STEPS = 2048
"""Steps per C call at most: a stop signal waits at most one block."""


class Group:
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


def run_group(lib: BatchLibrary, const: DesignConstants, scenarios: list[Scenario], inp: RobotInputs,
               capture: int | None, metrics: bool, keep_arrays: bool, block_steps: int | None,
               progress: Callable[[int], None] | None) -> list[BatchRun]:
    n_max = int(inp.n_steps.max())
    block = _block_steps(inp, n_max, block_steps)
    g = Group(lib, const, inp, capture, block)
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


def _run_of(sc: Scenario, i: int, g: Group, r: np.void, inp: RobotInputs, const: DesignConstants, metrics: bool,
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
