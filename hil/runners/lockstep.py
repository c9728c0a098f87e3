"""The lockstep runner: PX4-SITL style, the simulator owns the clock.

For each control step k the harness sends the sensor frames for step k
(IMU, then WHEELS stamped with STEP = k), waits for the TORQUE that answers
step k, and only then integrates the plant to step k+1. The firmware takes
its time from the STEP stamp, so the same scenario gives the same torques on
every transport, bit for bit.

Before the first step the harness sends the set-point and reads the STATUS
that answers it: a firmware built from another design is refused.
"""
from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import numpy as np

from designer.design_file import short_hash
from designer.errors import UserError
from designer.wire import STATES
from hil.links.link import Link, LinkError
from hil.robot.plant import HIL_SUBSTEPS, Plant, params_from_design
from hil.results.recorder import Recorder
from hil.robot.scenario import Scenario
from hil.robot.sensors import Channel, Sensors
from hil.links.wire_codec import Wire

HANDSHAKE_TIMEOUT_S = 2.0
HANDSHAKE_RETRY_S = 0.25
ANSWER_TIMEOUT_S = 1.0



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
    states_seen: list[str] = field(default_factory=list)
    firmware_hash32: int | None = None
    wall_s: float = 0.0
    error: str | None = None

    def note(self, name: str, raw: dict[str, int]) -> None:
        """Book a STATUS, COUNTERS or REJECTS message from the firmware (others are ignored)."""
        if name == "STATUS":
            self.status = raw
            state = STATES[raw["STATE"]]
            if not self.states_seen or self.states_seen[-1] != state:
                self.states_seen.append(state)
        elif name == "COUNTERS":
            self.counters = raw
        elif name == "REJECTS":
            self.rejects = raw


@contextlib.contextmanager
def guarded(out: RunOutcome) -> Iterator[None]:
    """Book the run's wall time and its error (a broken link becomes a HilError)."""
    t0 = time.monotonic()
    try:
        yield
    except LinkError as exc:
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
            decoded = wire.decode(*got)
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


def run_lockstep(doc: dict[str, Any], scenario: Scenario, link: Link, wire: Wire, recorder: Recorder,
                 allow_hash_mismatch: bool = False,
                 progress: Callable[[int, int], None] | None = None) -> RunOutcome:
    """Run ``scenario`` against the firmware behind ``link``, one step at a time.

    Every row and message is handed to ``recorder`` as it happens, so a run
    that stops early (a dead or silent firmware) keeps its data on disk.

    Raises
    ------
    HilError
        When the firmware does not answer a step within ANSWER_TIMEOUT_S,
        reports another design, or the link breaks.
    """
    ts, plant, sensors, tau_lsb, n_steps, setpoint_raw = rig(doc, scenario, wire)
    out = RunOutcome()
    v_raw = setpoint_raw(scenario.setpoint(0.0))
    out.status = handshake(link, wire, doc, v_raw, allow_hash_mismatch, recorder)
    out.firmware_hash32 = out.status["DESIGN_HASH"]
    with guarded(out):
        for k in range(n_steps):
            t = k * ts
            want_raw = setpoint_raw(scenario.setpoint(t))
            if want_raw != v_raw:
                v_raw = want_raw
                _send(link, wire, recorder, t, "SETPOINT", {"V_REF": v_raw, "MODE": 0})
            frame = sensors.sample(plant)
            _send(link, wire, recorder, t, "IMU", dict(zip(("PHI", "PHIDOT", "PSI", "PSIDOT"), frame.imu)))
            _send(link, wire, recorder, t, "WHEELS",
                  {"OMEGA1": frame.omega[0], "OMEGA2": frame.omega[1], "OMEGA3": frame.omega[2], "STEP": k & 0xFFFF})
            torque = _await_torque(link, wire, recorder, t, k, out)
            tau = np.array([torque["TAU1"], torque["TAU2"], torque["TAU3"]], dtype=float) * tau_lsb
            state = STATES[out.status.get("STATE", 0)] if out.status else "INIT"
            recorder.row(t, plant.state, tau, scenario.setpoint(t), state)
            plant.step(tau, ts)
            out.steps_done = k + 1
            if progress:
                progress(k + 1, n_steps)
    return out


def _send(link: Link, wire: Wire, recorder: Recorder, t: float, name: str, raw: dict[str, int]) -> None:
    can_id, data = wire.encode(name, raw)
    recorder.message(can_id, data, tx=True, t=t)
    link.send(can_id, data)


def _await_torque(link: Link, wire: Wire, recorder: Recorder, t: float, k: int, out: RunOutcome) -> dict[str, int]:
    """Read until the TORQUE answering step k; keep STATUS and counters seen on the way."""
    deadline = time.monotonic() + ANSWER_TIMEOUT_S
    while True:
        left = deadline - time.monotonic()
        got = link.recv(max(0.0, left)) if left > 0 else None
        if got is None:
            raise HilError(f"the firmware did not answer step {k} (t = {t:.3f} s) within {ANSWER_TIMEOUT_S:g} s")
        recorder.message(*got, tx=False, t=t)
        decoded = wire.decode(*got)
        if decoded is None:
            continue
        name, raw = decoded
        if name == "TORQUE" and raw["STEP"] == k & 0xFFFF:
            return raw
        out.note(name, raw)
