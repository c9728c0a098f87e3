"""The fault metrics of a run (their names: :data:`pipebot.hil.contract.checks.FAULT_METRICS`), computed from it.

"The fault" is the union of the scenario's faults: it starts at the
earliest start step ``k0`` and ends at the latest end ``k1`` (exclusive).
Periods count the fault's first step as period 1, so with the firmware's
watchdog of N periods a stream lost at ``k0`` is answered with zero torque in
period N + 1 (pb_supervisor.h).

The watchdog N is the design's (``inputs.config.firmware.watchdog_periods``
of design.json): a check written against ``fault_safe_excess_periods`` holds
for any design, with no figure typed into the scenario.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from pipebot.designer.wire import REASONS, STATES
from pipebot.hil.contract.checks import FAULT_METRICS


class Book:
    """Per-step records of a fault run, turned into :data:`FAULT_METRICS` at the end."""

    def __init__(self, doc: dict[str, Any], plan: Any, period_s: float, n_steps: int, tau_lsb: float,
                 angle_tol_deg: float = 0.5) -> None:
        ranges = [f.steps(period_s, n_steps) for f in plan.faults]
        self.k0 = min(r[0] for r in ranges)
        self.k1 = max(r[1] for r in ranges)
        self.ts, self.n_steps = period_s, n_steps
        self.watchdog = int(doc["inputs"]["config"]["firmware"]["watchdog_periods"])
        self.tau_lsb = tau_lsb
        self.corrupt_accepted = 0
        self.hostile_accepted = 0  # a stranger's answer the runner acted on (hil/faults/hostile_faults.py)
        self.model_mismatch = 0
        self.off_nominal = 0
        self.angle_tol_deg = angle_tol_deg
        self.kill_step: int | None = None
        self.restart_step: int | None = None
        self.last_answer_before_kill: tuple[int, ...] | None = None
        self.first_answer_after_restart: tuple[int, ...] | None = None
        self.answers: dict[int, tuple[int, ...]] = {}
        self.first: dict[str, dict[str, int]] = {}
        self.last: dict[str, dict[str, int]] = {}
        self.rows: list[tuple] = []  # k, answered, state, reason, zero tau, tilt deg, tilt within tolerance

    # what the injector tells
    def note_kill(self, k: int) -> None:
        if self.kill_step is None:
            self.kill_step = k
            prior = [s for s in self.answers if s < k]
            self.last_answer_before_kill = self.answers[max(prior)] if prior else None

    def note_restart(self, k: int, status: dict[str, int]) -> None:
        if self.restart_step is None:
            self.restart_step = k

    def step_io(self, k: int, fw: list[bytes] | None, model: list[bytes], intact: list[bytes],
                nominal: list[bytes] | None = None) -> None:
        """The firmware's TORQUE answers of step k (None: it is down), its model's, the intact and the
        nominal model's."""
        if fw is None:
            self.off_nominal += 1
            return
        if nominal is not None and fw != nominal:
            self.off_nominal += 1
        if fw != intact:
            self.corrupt_accepted += 1
        if fw != model:
            self.model_mismatch += 1

    def delivered(self, k: int, msgs: list[tuple[int, bytes]], wire: Any) -> None:
        """The messages the harness got in step k: counters kept (first and last of each kind)."""
        for can_id, data in msgs:
            c = wire.by_id.get(can_id)
            if c is None or c.name not in ("COUNTERS", "REJECTS", "SEQUENCE", "GUARDS"):  # GUARDS: where it exists
                continue
            try:
                raw = c.decode(data)
            except ValueError:
                continue
            self.first.setdefault(c.name, raw)
            self.last[c.name] = raw

    def step_result(self, k: int, torque: dict[str, int] | None, tau: np.ndarray, state: str, reason: str,
                    x: Any) -> None:
        """What the runner did with step k."""
        if torque is not None:
            t = (torque["TAU1"], torque["TAU2"], torque["TAU3"])
            self.answers[k] = t
            if self.restart_step is not None and k >= self.restart_step and self.first_answer_after_restart is None:
                self.first_answer_after_restart = t
        tilt = float(np.degrees(max(abs(x[2]), abs(x[4])))) if x is not None else 0.0
        self.rows.append((k, torque is not None, state, reason, bool(np.all(tau == 0.0)), tilt,
                          tilt < self.angle_tol_deg))

    # the metrics
    def _delta(self, msg: str, sig: str) -> float | None:
        if msg not in self.first or sig not in self.first[msg]:
            return None
        return float((self.last[msg][sig] - self.first[msg][sig]) & 0xFFFF)  # the counters wrap at 2^16

    def metrics(self, out: Any, tx: Any, rx: Any, lost_down: int) -> dict[str, float | None]:
        """Every :data:`FAULT_METRICS` value (None where it does not exist)."""
        k0, k1, ts = self.k0, self.k1, self.ts
        m: dict[str, float | None] = dict.fromkeys(FAULT_METRICS)
        m["fault_start_s"] = k0 * ts
        m["fault_end_s"] = k1 * ts if k1 < self.n_steps else None
        for k, answered, state, reason, zero, _, _ in self.rows:
            if k >= k0 and m["fault_periods_to_zero_torque"] is None and zero:
                m["fault_periods_to_zero_torque"] = float(k - k0 + 1)
            if k >= k0 and m["fault_periods_to_safe"] is None and answered and zero and state != "RUN":
                m["fault_periods_to_safe"] = float(k - k0 + 1)
                m["fault_safe_state"] = float(STATES.index(state))
                m["fault_safe_reason"] = float(REASONS.index(reason)) if reason in REASONS else None
                m["fault_safe_excess_periods"] = float(k - k0 + 1 - (self.watchdog + 1))
            if k >= k1 and m["fault_recover_s"] is None and answered and state == "RUN" and k1 < self.n_steps:
                m["fault_recover_s"] = (k - k1) * ts
        m["fault_missed_steps"] = float(out.missed_steps)
        m["fault_late_answers"] = float(out.late_answers)
        m["fault_corrupt_accepted"] = float(self.corrupt_accepted)
        m["fault_model_mismatch"] = float(self.model_mismatch)
        m["fault_steps_off_nominal"] = float(self.off_nominal)
        m["fault_frames_lost"] = float(tx.dropped + tx.cut + tx.corrupted_can + rx.dropped + rx.cut
                                       + rx.corrupted_can + lost_down)
        m["fault_frames_corrupted"] = float(tx.payload_flipped + rx.payload_flipped + tx.ber_frames + rx.ber_frames)
        m["fault_frames_crc_rejected"] = float(tx.crc_rejected + rx.crc_rejected)
        m["fault_rejected"] = self._delta("COUNTERS", "RX_REJECTED")
        for key, sig in (("bad_frame", "BAD_FRAME"), ("out_of_range", "OUT_OF_RANGE"), ("bad_length", "BAD_LENGTH"),
                         ("unknown_id", "UNKNOWN_ID")):
            m[f"fault_rejects_{key}"] = self._delta("REJECTS", sig)
        m["fault_duplicates_dropped"] = self._delta("SEQUENCE", "DUPLICATES")
        m["fault_far_step_rejected"] = self._delta("GUARDS", "FAR_STEP")  # None: a firmware without GUARDS
        m["fault_hostile_frames"] = float(tx.hostile + rx.hostile)
        m["fault_hostile_accepted"] = float(self.hostile_accepted)
        m["fault_refused_answers"] = float(sum(out.refused_answers.values()))
        if self.last_answer_before_kill is not None and self.first_answer_after_restart is not None:
            m["fault_torque_jump_Nm"] = self.tau_lsb * max(abs(a - b) for a, b in zip(
                self.first_answer_after_restart, self.last_answer_before_kill))
        tilts = [r[5] for r in self.rows if r[0] >= k0]
        m["fault_max_tilt_deg"] = max(tilts) if tilts else None
        if self.rows:
            _, answered, state, _, zero, _, _ = self.rows[-1]
            m["fault_stopped_safely"] = 1.0 if zero and (state != "RUN" or not answered) else 0.0
            m["fault_stabilized_or_stopped"] = 1.0 if m["fault_stopped_safely"] or self.rows[-1][6] else 0.0
        return m
