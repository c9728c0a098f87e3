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
its dicts): the same run, frame for frame, as the reference loop of tests/test_lockstep_lean.py.
"""
from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from pipebot.designer.wire import REASONS, STATES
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
    """How long the loop waits for the firmware: ``answer_timeout_s`` a step, ``max_in_row`` unexplained misses."""

    answer_timeout_s: float
    max_in_row: int

    @classmethod
    def of(cls, answer_timeout_s: float) -> Patience:
        """Misses in a row whose waits add up to :data:`~pipebot.hil.contract.waits.MAX_SILENCE_S` (at least two)."""
        return cls(answer_timeout_s, max(2, math.ceil(MAX_SILENCE_S / answer_timeout_s)))

    def silence(self, k: int, in_row: int, ts: float) -> HilError:
        """The error that ends a run whose firmware did not answer the ``in_row`` steps up to step k."""
        return HilError(f"the firmware did not answer {in_row} steps in a row, from step {k - in_row + 1} "
                        f"(t = {(k - in_row + 1) * ts:.3f} s), {self.answer_timeout_s:g} s each")


@dataclass
class Lockstep:
    """One lockstep run's loop and what it steps: the rig, the scenario's set-point, the recorder."""

    rig: Rig
    scenario: Scenario
    wire: Wire
    recorder: Recorder
    patience: Patience
    progress: Callable[[int, int], None] | None = None

    def run(self, port: Port, out: RunOutcome, v_raw: int) -> None:
        """Step the run through ``port``, booking ``out`` as it goes; ``v_raw`` is the handshake's set-point.

        Step k: the set-point's raw value (sent when it changed), the sensors' readings, the port's
        exchange; then the firmware's frames are booked (a TORQUE answering k is acted on, another is
        late; STATUS, COUNTERS, REJECTS, SEQUENCE noted; anything else is foreign), the wheels get the
        answer or :class:`Hold`'s command, the row is recorded and the plant integrated over one period.

        Raises
        ------
        HilError
            When :attr:`patience` runs out on expected answers that did not come.
        """
        rig, wire, out_note = self.rig, self.wire, out.note
        plant, ts, n_steps, setpoint_raw, tau_lsb = rig.plant, rig.ts, rig.n_steps, rig.setpoint_raw, rig.tau_lsb
        by_id, firmware_ids = wire.by_id, wire.firmware_ids
        torque_c = wire.by_name["TORQUE"]
        torque_id, unpack = torque_c.can_id, torque_c.packer.unpack
        i1, i2, i3 = (torque_c.signals.index(n) for n in ("TAU1", "TAU2", "TAU3"))
        i_step = torque_c.signals.index("STEP")
        setpoint, sample, row, step = self.scenario.setpoint, rig.sensors.sample_raw, self.recorder.row, plant.step
        exchange, book, progress = port.exchange, port.book, self.progress
        hold = Hold(self.scenario.faults.hold_periods)
        max_in_row = self.patience.max_in_row
        status_seen, state, reason = None, "INIT", ""
        v_ref_seen = None
        in_row = 0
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
                    if raw[i_step] == k16 and torque is None:
                        torque = raw
                    else:
                        out.late_answers += 1  # booked, not acted on
                else:
                    out_note(c.name, c.decode(data))
            if torque is None:
                out.missed_steps += 1
                in_row = in_row + 1 if expected else 0  # a miss the port explains (a lost clock frame) is no silence
                if in_row >= max_in_row:
                    raise self.patience.silence(k, in_row, ts)
                tau = hold.apply(None)
            else:
                in_row = 0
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
                 far_end: Any = None, answer_timeout_s: float = ANSWER_TIMEOUT_S) -> RunOutcome:
    """Run ``scenario`` against the firmware behind ``link``, one step at a time.

    Every row and message is handed to ``recorder`` as it happens, so a run
    that stops early (a dead or silent firmware) keeps its data on disk.
    ``out`` (a new one by default) is booked as the run goes, the handshake
    included: a caller that passes its own keeps the steps done and the wall
    time whatever stops the run.

    A step whose answer does not come within ``answer_timeout_s`` is a
    missed step (counted in ``out.missed_steps``), not the end of the run:
    the wheels keep the last command for ``[actuators] hold_periods``, then
    get zero. Unexpected misses in a row that add up to
    :data:`~pipebot.hil.contract.waits.MAX_SILENCE_S` end it.
    A scenario with ``[[faults]]`` runs through :class:`pipebot.hil.faults.injector.Injector`,
    which needs ``far_end`` (:class:`pipebot.hil.faults.firmware_faults.FarEnd`)
    to kill and restart the firmware and to load the bit-true model.

    Raises
    ------
    HilError
        When the firmware stays silent for MAX_SILENCE_S in missed steps,
        reports another design, or the link breaks.
    """
    r = rig(doc, scenario, wire)
    out = RunOutcome() if out is None else out
    v_raw = r.setpoint_raw(scenario.setpoint(0.0))
    with guarded(out):
        out.status = handshake(link, wire, doc, v_raw, allow_hash_mismatch, recorder)
        out.firmware_hash32 = out.status["DESIGN_HASH"]
        port: Port
        if scenario.faults:
            from pipebot.hil.faults.injector import Injector  # only fault scenarios need the fault layer

            def rehandshake(new_link: Link) -> dict[str, int]:
                status = handshake(new_link, wire, doc, v_raw, allow_hash_mismatch, recorder)
                out.note("STATUS", status)
                return status
            port = Injector(doc, scenario, wire, link, recorder, far_end, r.ts, r.n_steps, v_raw, rehandshake)
        else:
            port = PlainPort(link, wire, recorder, answer_timeout_s)
        with contextlib.closing(port):
            try:
                Lockstep(r, scenario, wire, recorder, Patience.of(answer_timeout_s), progress).run(port, out, v_raw)
            finally:  # also for a run that stopped early: what it measured so far
                out.fault_metrics = port.metrics(out)
    return out
