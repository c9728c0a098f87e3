"""The lockstep runner: PX4-SITL style, the simulator owns the clock.

For each control step k the harness sends the sensor frames for step k
(IMU, then WHEELS stamped with STEP = k), then the clock SYNC(STEP = k) that
runs the firmware's period for step k (:func:`step_messages`), waits (bounded)
for the TORQUE that answers step k, and only then integrates the plant to
step k+1. An answer that does not come is a missed step: the wheels hold the
last command for ``[actuators] hold_periods``, then get zero (:class:`Hold`). The firmware takes
its time from the STEP stamp, so the same scenario gives the same torques on
every transport, bit for bit.

Before the first step the harness sends the set-point and reads the STATUS
that answers it: a firmware built from another design is refused.

A run without faults goes through :func:`_plain_steps`, the lean loop (no
message dicts, the structs of the DBC applied directly); :func:`_steps` is
the general loop, which the fault layer needs (it rewrites the messages) and
which stays as the reference: both give the same run, frame for frame
(tests/test_lockstep_lean.py).
"""
from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import numpy as np

from pipebot.designer.design_file import short_hash
from pipebot.common.errors import UserError
from pipebot.designer.wire import REASONS, STATES
from pipebot.hil.links.link import Link, LinkError, Msg
from pipebot.hil.robot.plant import HIL_SUBSTEPS, Plant, params_from_design
from pipebot.hil.results.recorder import Recorder
from pipebot.hil.robot.scenario import Scenario
from pipebot.hil.robot.sensors import IMU_SIGNALS, WHEEL_SIGNALS, Channel, Sensors
from pipebot.hil.links.wire_codec import Wire

HANDSHAKE_TIMEOUT_S = 2.0
HANDSHAKE_RETRY_S = 0.25
ANSWER_TIMEOUT_S = 1.0
"""The default longest wait for one step's answer; past it the step is missed (a lost frame), not the end of the run.

Long on purpose: an answer that is merely slow (QEMU or a pty on a loaded 2-core machine take tens, at
worst hundreds, of milliseconds) must not become a missed step, or the torques would depend on the host's
load. A run over a link known to lose frames may pass a shorter ``answer_timeout_s`` (``pipebot hil
--answer-timeout``) and accept that a slow answer then counts as lost. A fault run knows from the
firmware's model which answers will come, and never waits for the others."""
MAX_SILENCE_S = 2.0
"""Unexplained missed steps in a row whose waits add up to this end the run (at least two): a dead firmware,
not a lossy link (a link losing 20 % of the steps' frames misses 8 in a row about once in 2.5 million steps)."""


class HilError(UserError):
    """The run could not go on: no answer, wrong firmware, broken link."""


class HashMismatch(HilError):
    """The firmware was built from another design."""


@dataclass
class RunOutcome:
    """What a run produced besides the files the recorder wrote."""

    steps_done: int = 0
    status: dict[str, int] = field(default_factory=dict)
    counters: dict[str, int] = field(default_factory=dict)
    rejects: dict[str, int] = field(default_factory=dict)
    sequence: dict[str, int] = field(default_factory=dict)  # SEQUENCE: DUPLICATES, LATE, MISSED_PERIODS, SYNC_IGNORED
    states_seen: list[str] = field(default_factory=list)
    firmware_hash32: int | None = None
    wall_s: float = 0.0
    error: str | None = None
    missed_steps: int = 0       # steps with no answer to step k (the wheels held, then zero: Hold)
    late_answers: int = 0       # TORQUEs answering another step than the one awaited: booked, not acted on
    foreign_frames: int = 0     # received frames that are no answer of the firmware (another node on a shared bus)
    fault_metrics: dict[str, float | None] = field(default_factory=dict)  # hil/faults/checks.py

    def note(self, name: str, raw: dict[str, int]) -> None:
        """Book a STATUS, COUNTERS, REJECTS or SEQUENCE message from the firmware (others are ignored)."""
        if name == "STATUS":
            self.status = raw
            state = STATES[raw["STATE"]]
            if not self.states_seen or self.states_seen[-1] != state:
                self.states_seen.append(state)
        elif name == "COUNTERS":
            self.counters = raw
        elif name == "REJECTS":
            self.rejects = raw
        elif name == "SEQUENCE":
            self.sequence = raw


@contextlib.contextmanager
def guarded(out: RunOutcome) -> Iterator[None]:
    """Book the run's wall time and its error (a broken link becomes a HilError)."""
    t0 = time.monotonic()
    try:
        yield
    except (LinkError, OSError) as exc:  # OSError: a port or socket call the link did not wrap (pyserial's)
        out.error = f"the link to the firmware broke at step {out.steps_done}: {exc}"
        raise HilError(out.error) from None
    except HilError as exc:
        out.error = str(exc)
        raise
    finally:
        out.wall_s = time.monotonic() - t0


def handshake(link: Link, wire: Wire, doc: dict[str, Any], v_ref_raw: int, allow_mismatch: bool,
              recorder: Recorder) -> dict[str, int]:
    """Send SETPOINT until a STATUS answers (bounded), and check the design hash."""
    deadline = time.monotonic() + HANDSHAKE_TIMEOUT_S
    while time.monotonic() < deadline:
        _send(link, wire, recorder, 0.0, "SETPOINT", {"V_REF": v_ref_raw, "MODE": 0})
        retry = min(deadline, time.monotonic() + HANDSHAKE_RETRY_S)
        while time.monotonic() < retry:
            got = link.recv(retry - time.monotonic())
            if got is None:
                continue
            recorder.message(*got, tx=False, t=0.0)
            decoded = wire.decode_answer(*got)
            if decoded and decoded[0] == "STATUS":
                status = decoded[1]
                want = short_hash(doc["design_hash"])
                if status["DESIGN_HASH"] != want and not allow_mismatch:
                    raise HashMismatch(f"the firmware reports design {status['DESIGN_HASH']:08x}, this design is "
                                   f"{want:08x}: rebuild it with `pipebot build`, or pass --allow-hash-mismatch")
                return status
    raise HilError(f"the firmware did not answer the set-point with a STATUS within {HANDSHAKE_TIMEOUT_S:g} s")


def rig(doc: dict[str, Any], scenario: Scenario, wire: Wire):
    """What both runners set up: period, plant, sensors, torque LSB, step count, set-point encoder."""
    ts = 1.0 / float(doc["sampled"]["rate_hz"])
    plant = Plant(scenario.params(params_from_design(doc)), scenario.initial_state(), HIL_SUBSTEPS)
    setpoint_raw = Channel.of(doc, "SETPOINT", "V_REF", "v_ref").to_raw  # built once: it reads the wire schema
    return (ts, plant, Sensors(doc, scenario.sensors), wire.scale("TORQUE", "TAU1"), scenario.periods(ts),
            setpoint_raw)


def clock_message(wire: Wire) -> str:
    """The message that runs the firmware's period for step k: SYNC where the wire has it, else WHEELS.

    The one place that names it: the fault layer (hil/faults) asks it whether an answer to step k can come.
    """
    return "SYNC" if "SYNC" in wire.by_name else "WHEELS"


def step_messages(wire: Wire, k: int, frame: Any) -> list[tuple[str, dict[str, int]]]:
    """The sensor messages of step k in the order they are sent: IMU, WHEELS, then the clock SYNC(k)."""
    msgs = [("IMU", dict(zip(("PHI", "PHIDOT", "PSI", "PSIDOT"), frame.imu))),
            ("WHEELS", {"OMEGA1": frame.omega[0], "OMEGA2": frame.omega[1], "OMEGA3": frame.omega[2],
                        "STEP": k & 0xFFFF})]
    if "SYNC" in wire.by_name:
        msgs.append(("SYNC", {"STEP": k & 0xFFFF}))  # the clock: runs step k's period
    return msgs


class Hold:
    """The motor drivers' command timeout: without a new command, the last one for ``periods``, then zero."""

    def __init__(self, periods: int) -> None:
        self.periods = periods
        self.last = np.zeros(3)
        self.missed = 0

    def apply(self, tau: np.ndarray | None) -> np.ndarray:
        """The torque the wheels get this period: ``tau`` when it came, else the held or zero command."""
        if tau is not None:
            self.last, self.missed = tau, 0
            return tau
        self.missed += 1
        return self.last if self.missed <= self.periods else np.zeros(3)


def run_lockstep(doc: dict[str, Any], scenario: Scenario, link: Link, wire: Wire, recorder: Recorder,
                 allow_hash_mismatch: bool = False,
                 progress: Callable[[int, int], None] | None = None, out: RunOutcome | None = None,
                 far_end: Any = None, answer_timeout_s: float = ANSWER_TIMEOUT_S,
                 reference_loop: bool = False) -> RunOutcome:
    """Run ``scenario`` against the firmware behind ``link``, one step at a time.

    Every row and message is handed to ``recorder`` as it happens, so a run
    that stops early (a dead or silent firmware) keeps its data on disk.
    ``out`` (a new one by default) is booked as the run goes, the handshake
    included: a caller that passes its own keeps the steps done and the wall
    time whatever stops the run.

    A step whose answer does not come within ``answer_timeout_s`` is a
    missed step (counted in ``out.missed_steps``), not the end of the run:
    the wheels keep the last command for ``[actuators] hold_periods``, then
    get zero. Unexpected misses in a row that add up to :data:`MAX_SILENCE_S` end it.
    A scenario with ``[[faults]]`` runs through :class:`hil.faults.injector.Injector`,
    which needs ``far_end`` (:class:`hil.faults.firmware_faults.FarEnd`)
    to kill and restart the firmware and to load the bit-true model.
    ``reference_loop`` runs a scenario without faults through the general
    loop instead of the lean one (the same run; for the tests that say so).

    Raises
    ------
    HilError
        When the firmware stays silent for MAX_SILENCE_S in missed steps,
        reports another design, or the link breaks.
    """
    ts, plant, sensors, tau_lsb, n_steps, setpoint_raw = rig(doc, scenario, wire)
    out = RunOutcome() if out is None else out
    v_raw = setpoint_raw(scenario.setpoint(0.0))
    hold = Hold(scenario.faults.hold_periods)
    with guarded(out):
        out.status = handshake(link, wire, doc, v_raw, allow_hash_mismatch, recorder)
        out.firmware_hash32 = out.status["DESIGN_HASH"]
        if scenario.faults:
            from pipebot.hil.faults.injector import Injector  # only fault scenarios need the fault layer

            def rehandshake(new_link: Link) -> dict[str, int]:
                status = handshake(new_link, wire, doc, v_raw, allow_hash_mismatch, recorder)
                out.note("STATUS", status)
                return status
            port: Any = Injector(doc, scenario, wire, link, recorder, far_end, ts, n_steps, v_raw, rehandshake)
        else:
            port = Plain(link, wire, recorder, answer_timeout_s)
        with contextlib.closing(port):
            steps = _plain_steps if isinstance(port, Plain) and not reference_loop else _steps
            try:
                steps(scenario, wire, plant, sensors, port, out, hold, recorder, setpoint_raw, v_raw, ts, tau_lsb,
                      n_steps, progress, max(2, math.ceil(MAX_SILENCE_S / answer_timeout_s)), answer_timeout_s)
            finally:  # also for a run that stopped early: what it measured so far
                out.fault_metrics = port.metrics(out)
    return out


def _steps(scenario: Scenario, wire: Wire, plant: Plant, sensors: Sensors, port: Any, out: RunOutcome, hold: Hold,
           recorder: Recorder, setpoint_raw: Callable[[float], int], v_raw: int, ts: float, tau_lsb: float,
           n_steps: int, progress: Callable[[int, int], None] | None, max_in_row: int,
           answer_timeout_s: float) -> None:
    """The steps of :func:`run_lockstep`."""
    in_row = 0
    for k in range(n_steps):
        t = k * ts
        want_raw = setpoint_raw(scenario.setpoint(t))
        msgs = []
        if want_raw != v_raw:
            v_raw = want_raw
            msgs.append(("SETPOINT", {"V_REF": v_raw, "MODE": 0}))
        msgs += step_messages(wire, k, sensors.sample(plant))
        got, expected = port.exchange(k, t, msgs)
        torque = None
        for can_id, data in got:
            decoded = wire.decode_answer(can_id, data)
            if decoded is None:
                out.foreign_frames += 1
                continue
            name, raw = decoded
            if name == "TORQUE":
                if raw["STEP"] == k & 0xFFFF and torque is None:
                    torque = raw
                else:
                    out.late_answers += 1  # booked, not acted on
            else:
                out.note(name, raw)
        if torque is None:
            out.missed_steps += 1
            in_row = in_row + 1 if expected else 0
            if in_row >= max_in_row:
                raise HilError(f"the firmware did not answer {in_row} steps in a row, from step "
                               f"{k - in_row + 1} (t = {(k - in_row + 1) * ts:.3f} s), "
                               f"{answer_timeout_s:g} s each")
        else:
            in_row = 0
        cmd = None if torque is None else np.array([torque["TAU1"], torque["TAU2"], torque["TAU3"]],
                                                   dtype=float) * tau_lsb
        tau = hold.apply(cmd)
        state = STATES[out.status.get("STATE", 0)] if out.status else "INIT"
        reason = REASONS[out.status.get("REASON", 0)] if out.status else ""
        port.book(k, torque, tau, out.status, plant.state)
        recorder.row(t, plant.state, tau, scenario.setpoint(t), state, reason)
        plant.step(tau, ts)
        out.steps_done = k + 1
        if progress:
            progress(k + 1, n_steps)


def _plain_steps(scenario: Scenario, wire: Wire, plant: Plant, sensors: Sensors, port: "Plain", out: RunOutcome,
                 hold: Hold, recorder: Recorder, setpoint_raw: Callable[[float], int], v_raw: int, ts: float,
                 tau_lsb: float, n_steps: int, progress: Callable[[int, int], None] | None, max_in_row: int,
                 answer_timeout_s: float) -> None:
    """:func:`_steps` for a run without faults, lean: the same frames in the same order, the same rows.

    Step k: SETPOINT when the set-point's raw value changes, IMU, WHEELS(STEP = k), SYNC(STEP = k) where the
    wire has it (:func:`step_messages`), then the firmware's frames until the TORQUE answering k (:func:`collect`).
    """
    link, monotonic = port.link, time.monotonic
    send, recv, message = link.send, link.recv, recorder.message
    by_name, by_id, firmware_ids = wire.by_name, wire.by_id, wire.firmware_ids
    imu_id, wheels_id, setpoint_id = by_name["IMU"].can_id, by_name["WHEELS"].can_id, by_name["SETPOINT"].can_id
    enc_imu = by_name["IMU"].encoder_for(IMU_SIGNALS)
    enc_wheels = by_name["WHEELS"].encoder_for(WHEEL_SIGNALS + ("STEP",))
    enc_setpoint = by_name["SETPOINT"].encoder_for(("V_REF", "MODE"))
    sync = by_name.get("SYNC")
    enc_sync = sync.encoder_for(("STEP",)) if sync is not None else None
    torque_c = by_name["TORQUE"]
    torque_id = torque_c.can_id
    i_tau = tuple(torque_c.signals.index(n) for n in ("TAU1", "TAU2", "TAU3"))
    i_step = torque_c.signals.index("STEP")
    setpoint, sample, row, step = scenario.setpoint, sensors.sample_raw, recorder.row, plant.step
    timeout = port.timeout
    status_seen, state, reason = None, "INIT", ""
    in_row = 0
    for k in range(n_steps):
        t = k * ts
        v_ref = setpoint(t)
        want_raw = setpoint_raw(v_ref)
        frames = []
        if want_raw != v_raw:
            v_raw = want_raw
            frames.append((setpoint_id, enc_setpoint(v_raw, 0)))
        imu, omega = sample(plant)
        k16 = k & 0xFFFF
        frames.append((imu_id, enc_imu(*imu)))
        frames.append((wheels_id, enc_wheels(omega[0], omega[1], omega[2], k16)))
        if enc_sync is not None:
            frames.append((sync.can_id, enc_sync(k16)))  # type: ignore[union-attr]  # the clock: runs step k's period
        for can_id, data in frames:
            message(can_id, data, True, t)
            send(can_id, data)
        # collect(): the firmware's frames until the TORQUE answering step k, or the timeout
        step_bytes = k16.to_bytes(2, "little")
        deadline = monotonic() + timeout
        torque = None
        while True:
            left = deadline - monotonic()
            m = recv(left) if left > 0 else None
            if m is None:
                break
            can_id, data = m
            message(can_id, data, False, t)
            c = by_id.get(can_id)
            if c is None or can_id not in firmware_ids or len(data) != c.dlc:  # Wire.decode_answer's test
                out.foreign_frames += 1
            elif can_id == torque_id:
                raw = c.packer.unpack(data)
                if raw[i_step] == k16 and torque is None:
                    torque = raw
                else:
                    out.late_answers += 1  # booked, not acted on
            else:
                out.note(c.name, c.decode(data))
            if can_id == torque_id and data[6:8] == step_bytes:  # TORQUE.STEP: bytes 6..7 (designer/wire.py)
                break
        if torque is None:
            out.missed_steps += 1
            in_row += 1
            if in_row >= max_in_row:
                raise HilError(f"the firmware did not answer {in_row} steps in a row, from step "
                               f"{k - in_row + 1} (t = {(k - in_row + 1) * ts:.3f} s), "
                               f"{answer_timeout_s:g} s each")
            tau = hold.apply(None)
        else:
            in_row = 0
            tau = hold.apply(np.array([torque[i_tau[0]], torque[i_tau[1]], torque[i_tau[2]]], dtype=float) * tau_lsb)
        if out.status is not status_seen:
            status_seen = out.status
            state = STATES[status_seen.get("STATE", 0)] if status_seen else "INIT"
            reason = REASONS[status_seen.get("REASON", 0)] if status_seen else ""
        row(t, plant.state, tau, v_ref, state, reason)
        step(tau, ts)
        out.steps_done = k + 1
        if progress:
            progress(k + 1, n_steps)


def _send(link: Link, wire: Wire, recorder: Recorder, t: float, name: str, raw: dict[str, int]) -> None:
    can_id, data = wire.encode(name, raw)
    recorder.message(can_id, data, tx=True, t=t)
    link.send(can_id, data)


def collect(link: Link, recorder: Recorder, t: float, k: int, torque_id: int, until_answer: bool,
            count: int | None, timeout: float = ANSWER_TIMEOUT_S) -> list[Msg]:
    """What the firmware sends for step k, read within ``timeout``.

    Reads until the TORQUE answering step k when ``until_answer``, else until
    ``count`` messages came (0: reads nothing). A message that does not come
    in time is simply not there: the caller books the step as missed.
    """
    got: list[Msg] = []
    if not until_answer and not count:
        return got
    step = (k & 0xFFFF).to_bytes(2, "little")
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        m = link.recv(left) if left > 0 else None
        if m is None:
            return got
        recorder.message(*m, tx=False, t=t)
        got.append(m)
        if until_answer:
            if m[0] == torque_id and m[1][6:8] == step:  # TORQUE.STEP: bytes 6..7 (designer/wire.py)
                return got
        elif len(got) >= count:  # type: ignore[operator]
            return got


class Plain:
    """A run without faults: every step's messages go out as they are, and the answer is awaited."""

    def __init__(self, link: Link, wire: Wire, recorder: Recorder, timeout: float = ANSWER_TIMEOUT_S) -> None:
        self.link, self.wire, self.recorder, self.timeout = link, wire, recorder, timeout
        self.torque_id = wire.by_name["TORQUE"].can_id

    def exchange(self, k: int, t: float, msgs: list[tuple[str, dict[str, int]]]) -> tuple[list[Msg], bool]:
        """Send step k's messages; return what came back and whether an answer was expected (always)."""
        for name, raw in msgs:
            _send(self.link, self.wire, self.recorder, t, name, raw)
        return collect(self.link, self.recorder, t, k, self.torque_id, True, None, self.timeout), True

    def book(self, k: int, torque: dict[str, int] | None, tau: np.ndarray, status: dict[str, int],
             x: Any = None) -> None:
        """Nothing to book without faults."""

    def close(self) -> None:
        """Nothing to stop without faults."""

    def metrics(self, out: RunOutcome) -> dict[str, float | None]:
        """No fault metrics without faults."""
        return {}
