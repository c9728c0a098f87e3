"""The lockstep runner: PX4-SITL style, the simulator owns the clock.

For each control step k the harness sends the sensor frames for step k
(IMU, then WHEELS stamped with STEP = k), then the clock SYNC(STEP = k) that
runs the firmware's period for step k (:func:`pipebot.hil.contract.step_messages.step_messages`),
waits (bounded) for the TORQUE that answers step k, and only then integrates the plant to
step k+1. An answer that does not come is a missed step: the wheels hold the
last command for ``[actuators] hold_periods``, then get zero (:class:`pipebot.hil.contract.hold.Hold`).
The firmware takes its time from the STEP stamp, so the same scenario gives the same torques on
every transport, bit for bit.

Before the first step the harness sends the set-point and reads the STATUS
that answers it (hil/runners/handshake.py): a firmware built from another design is refused.

One loop (:meth:`Lockstep.run`) steps every lockstep run, through a port (hil/contract/port.py):
a run without faults through :class:`pipebot.hil.runners.plain_port.PlainPort`, which sends the messages as
they are, packed by the DBC's structs; a scenario with ``[[faults]]`` through the fault layer
(:class:`pipebot.hil.faults.injector.Injector`), which changes them on the way to and from the firmware. The
loop decodes what comes back one way, on the structs of the DBC (``Wire.decode_answer``'s test, without
its dicts), and checks every answer against the design before it acts on it (hil/contract/answers.py: a
TORQUE beyond the torque limit, a STATUS outside its tables or with another design's hash is refused and
counted): the same run, frame for frame, as the reference loop of tests/test_lockstep_lean.py.
"""
from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from pipebot.designer.wire import REASONS, STATES
from pipebot.hil.contract.answers import AnswerGuard
from pipebot.hil.contract.run_errors import HilError
from pipebot.hil.contract.hold import Hold
from pipebot.hil.contract.outcome import RunOutcome, guarded
from pipebot.hil.contract.port import Link, Port
from pipebot.hil.contract.waits import ANSWER_TIMEOUT_S, MAX_SILENCE_S
from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.results.recorder import Recorder
from pipebot.hil.robot.scenario import Scenario
from pipebot.hil.runners.handshake import handshake
from pipebot.hil.runners.plain_port import PlainPort
from pipebot.hil.runners.rig import Rig, rig


@dataclass(frozen=True)
class Patience:
    """How long the loop waits for the firmware: at most ``answer_timeout_s`` a step (the port's own wait may be
    shorter: :class:`pipebot.hil.contract.waits.AnswerClock`), and ``max_silence_s`` of silence in a row.

    Silence is time, not a count of misses: the wall time since the firmware last answered a step (or since a
    miss the port explained), looked at when an expected answer did not come. A lossy but live link answers
    every few steps and is never ended; a dead firmware is, within ``max_silence_s`` plus one wait.
    """

    answer_timeout_s: float
    max_silence_s: float = MAX_SILENCE_S

    @classmethod
    def of(cls, answer_timeout_s: float) -> Patience:
        """:data:`~pipebot.hil.contract.waits.MAX_SILENCE_S`, or two full waits when that is longer: one lost
        answer never ends a run."""
        return cls(answer_timeout_s, max(MAX_SILENCE_S, 2.0 * answer_timeout_s))

    def silence(self, k: int, in_row: int, silent_s: float, ts: float) -> HilError:
        """The error that ends a run whose firmware did not answer the ``in_row`` steps up to step k (``silent_s``)."""
        return HilError(f"the firmware did not answer for {silent_s:.2f} s: {in_row} steps in a row, from step "
                        f"{k - in_row + 1} (t = {(k - in_row + 1) * ts:.3f} s)")


@dataclass
class Lockstep:
    """One lockstep run's loop and what it steps: the rig, the scenario's set-point, the recorder."""

    rig: Rig
    scenario: Scenario
    wire: Wire
    recorder: Recorder
    patience: Patience
    progress: Callable[[int, int], None] | None = None
    guard: AnswerGuard | None = None  # None: the wire's bounds, no hash (run_lockstep passes the handshake's)

    def run(self, port: Port, out: RunOutcome, v_raw: int) -> None:
        """Step the run through ``port``, booking ``out`` as it goes; ``v_raw`` is the handshake's set-point.

        Step k: the set-point's raw value (sent when it changed), the sensors' readings, the port's
        exchange; then the firmware's frames are checked against the design (:attr:`guard`: a TORQUE
        beyond the torque limit, a STATUS outside its tables or with another design's hash is refused and
        counted in ``out.refused_answers``, never acted on) and booked (a TORQUE answering k is acted on,
        another is late; STATUS, COUNTERS, REJECTS, SEQUENCE and any other firmware message noted;
        anything else is foreign), the wheels get the answer or :class:`Hold`'s command (a refused
        answer is a missing one), the row is recorded and the plant integrated over one period.

        Raises
        ------
        HilError
            When :attr:`patience` runs out on expected answers that did not come.
        """
        rig, wire, out_note, out_refuse = self.rig, self.wire, out.note, out.refuse
        guard = self.guard if self.guard is not None else AnswerGuard.of(wire)
        check = guard.check
        plant, ts, n_steps, setpoint_raw, tau_lsb = rig.plant, rig.ts, rig.n_steps, rig.setpoint_raw, rig.tau_lsb
        by_id, firmware_ids = wire.by_id, wire.firmware_ids
        torque_c = wire.by_name["TORQUE"]
        torque_id, unpack = torque_c.can_id, torque_c.packer.unpack
        i1, i2, i3 = (torque_c.signals.index(n) for n in ("TAU1", "TAU2", "TAU3"))
        i_step = torque_c.signals.index("STEP")
        # the guard's torque limit in raw LSBs, per wheel: three integer compares on the hot path
        limits = {i: (lo, hi) for i, lo, hi, _ in guard.bounds.get(torque_id, ())}
        (lo1, hi1), (lo2, hi2), (lo3, hi3) = (limits.get(i, (-(1 << 31), 1 << 31)) for i in (i1, i2, i3))
        setpoint, sample, row, step = self.scenario.setpoint, rig.sensors.sample_raw, self.recorder.row, plant.step
        exchange, book, progress = port.exchange, port.book, self.progress
        hold = Hold(self.scenario.faults.hold_periods)
        max_silence, monotonic = self.patience.max_silence_s, time.monotonic
        status_seen, state, reason = None, "INIT", ""
        v_ref_seen = None
        in_row, refused_k = 0, -1
        alive_at = monotonic()  # when the firmware last answered a step (or a miss was explained), read sparingly
        for k in range(n_steps):
            t = k * ts
            v_ref = setpoint(t)
            new_setpoint = None
            if v_ref != v_ref_seen:  # its raw value is a function of it: computed again when it changes
                v_ref_seen, want_raw = v_ref, setpoint_raw(v_ref)
                if want_raw != v_raw:
                    v_raw = new_setpoint = want_raw
            imu, omega = sample(plant)
            got, expected = exchange(k, t, new_setpoint, imu, omega)
            k16 = k & 0xFFFF
            torque = None
            for can_id, data in got:
                c = by_id.get(can_id)
                if c is None or can_id not in firmware_ids or len(data) != c.dlc:  # Wire.decode_answer's test
                    out.foreign_frames += 1
                elif can_id == torque_id:
                    raw = unpack(data)
                    if not (lo1 <= raw[i1] <= hi1 and lo2 <= raw[i2] <= hi2 and lo3 <= raw[i3] <= hi3):
                        out_refuse(check(can_id, raw))  # beyond the torque limit: never applied to the plant
                        if raw[i_step] == k16:
                            refused_k = k  # answered, not silent: the firmware is alive
                    elif raw[i_step] == k16 and torque is None:
                        torque = raw
                    else:
                        out.late_answers += 1  # booked, not acted on
                else:
                    raw = c.unpack(data)
                    why = check(can_id, raw)
                    if why is None:
                        out_note(c.name, dict(zip(c.signals, raw)))
                    else:
                        out_refuse(why)  # a STATE or REASON outside its table, another design's hash
            if torque is None:
                out.missed_steps += 1
                now = monotonic()
                if expected and refused_k != k:
                    in_row += 1
                    if now - alive_at >= max_silence:
                        raise self.patience.silence(k, in_row, now - alive_at, ts)
                else:  # a miss the port explains (a lost clock frame), or a refused answer, is no silence
                    in_row, alive_at = 0, now
                tau = hold.apply(None)
            else:
                if in_row or not k & 7:  # the clock read at the end of a silence, else one step in 8 (<= 8 steps old)
                    in_row, alive_at = 0, monotonic()
                # raw * LSB in binary64, each exact raw times the scale: numpy's ``array(raw) * tau_lsb``, bit for bit
                tau = hold.apply(np.array((torque[i1] * tau_lsb, torque[i2] * tau_lsb, torque[i3] * tau_lsb)))
            if out.status is not status_seen:  # a new STATUS (RunOutcome.note replaces the dict)
                status_seen = out.status
                state = STATES[status_seen.get("STATE", 0)] if status_seen else "INIT"
                reason = REASONS[status_seen.get("REASON", 0)] if status_seen else ""
            x = plant.state  # a copy: one for the port and the row
            book(k, torque, tau, out.status, x)
            row(t, x, tau, v_ref, state, reason)
            step(tau, ts)
            out.steps_done = k + 1
            if progress:
                progress(k + 1, n_steps)


def run_lockstep(doc: dict[str, Any], scenario: Scenario, link: Link, wire: Wire, recorder: Recorder,
                 allow_hash_mismatch: bool = False,
                 progress: Callable[[int, int], None] | None = None, out: RunOutcome | None = None,
                 far_end: Any = None, answer_timeout_s: float = ANSWER_TIMEOUT_S,
                 build_dir: Any = None) -> RunOutcome:
    """Run ``scenario`` against the firmware behind ``link``, one step at a time.

    Every row and message is handed to ``recorder`` as it happens, so a run
    that stops early (a dead or silent firmware) keeps its data on disk.
    ``out`` (a new one by default) is booked as the run goes, the handshake
    included: a caller that passes its own keeps the steps done and the wall
    time whatever stops the run.

    A step whose answer does not come in time is a missed step (counted in
    ``out.missed_steps``), not the end of the run: the wheels keep the last
    command for ``[actuators] hold_periods``, then get zero. In time: within
    ``answer_timeout_s`` until the link has lost an answer, then within the
    adaptive wait of :class:`pipebot.hil.contract.waits.AnswerClock` (the
    measured answer times, at most ``answer_timeout_s``). An answer the
    design refuses (hil/contract/answers.py) is counted in
    ``out.refused_answers`` and is a missing one. Unexpected silence of
    :data:`~pipebot.hil.contract.waits.MAX_SILENCE_S` (wall time since the
    last answer, at least two full waits) ends the run.
    A scenario with ``[[faults]]`` runs through :class:`pipebot.hil.faults.injector.Injector`,
    which needs ``far_end`` (:class:`pipebot.hil.faults.firmware_faults.FarEnd`)
    to kill and restart the firmware and to load the bit-true model.

    Raises
    ------
    HilError
        When the firmware stays silent for MAX_SILENCE_S in missed steps,
        reports another design at the handshake, or the link breaks.
    """
    r = rig(doc, scenario, wire, build_dir)  # build_dir: where the compiled plant is cached (the run's)
    out = RunOutcome() if out is None else out
    v_raw = r.setpoint_raw(scenario.setpoint(0.0))
    guard = AnswerGuard.of(wire)  # the design's bounds on every answer; the hash once the handshake accepted one
    with guarded(out):
        t_handshake = time.monotonic()
        out.status = handshake(link, wire, doc, v_raw, allow_hash_mismatch, recorder, guard, out.refuse)
        t_handshake = time.monotonic() - t_handshake  # the first round trip (with any retry: an upper bound)
        out.firmware_hash32 = guard.hash32 = out.status["DESIGN_HASH"]
        port: Port
        if scenario.faults:
            from pipebot.hil.faults.injector import Injector  # only fault scenarios need the fault layer

            def rehandshake(new_link: Link) -> dict[str, int]:
                status = handshake(new_link, wire, doc, v_raw, allow_hash_mismatch, recorder, guard, out.refuse)
                out.note("STATUS", status)
                return status
            port = Injector(doc, scenario, wire, link, recorder, far_end, r.ts, r.n_steps, v_raw, rehandshake)
        else:
            port = PlainPort(link, wire, recorder, answer_timeout_s, t_handshake)
        with contextlib.closing(port):
            try:
                Lockstep(r, scenario, wire, recorder, Patience.of(answer_timeout_s), progress, guard).run(port, out,
                                                                                                         v_raw)
            finally:  # also for a run that stopped early: what it measured so far
                out.fault_metrics = port.metrics(out)
                if isinstance(port, PlainPort):
                    out.answer_wait = port.clock.figures()
    return out
