"""The real-time runner: the firmware on its own clock, the plant on the wall clock.

The host firmware (``--mode realtime``) ticks at the control rate and answers
each tick with a TORQUE computed from the freshest inputs it has. The harness
paces itself by ``time.monotonic``: every period it samples the sensors,
sends IMU and WHEELS, takes the newest TORQUE that has arrived, and
integrates the plant over one period with it.

Measured:

- command latency: from sending a period's sensor frames to the first TORQUE
  that arrives after them (it includes waiting for the firmware's next tick,
  so it lies between the link's round trip and one period more);
- jitter: the spread of the TORQUE inter-arrival times around the period;
- missed deadlines: harness periods that started late by more than half a
  period, and the firmware's own OVERRUNS counter.
"""
from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from hil.links.link import Link
from hil.runners.lockstep import STATES, HilError, RunOutcome, _send, guarded, handshake, rig
from hil.results.recorder import Recorder
from hil.robot.scenario import Scenario
from hil.links.wire_codec import Wire

# Busy-wait the last stretch before a deadline: sleep() overshoots by ~0.1 ms.
_SPIN_S = 0.0003


def _wait_until(deadline: float) -> None:
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return
        if left > _SPIN_S:
            time.sleep(left - _SPIN_S)


def latency_stats(samples_s: list[float]) -> dict[str, float | None]:
    """Median, p99 and max in milliseconds."""
    if not samples_s:
        return {"median_ms": None, "p99_ms": None, "max_ms": None}
    a = np.asarray(samples_s) * 1e3
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}


def run_realtime(doc: dict[str, Any], scenario: Scenario, link: Link, wire: Wire, recorder: Recorder,
                 allow_hash_mismatch: bool = False,
                 progress: Callable[[int, int], None] | None = None) -> tuple[RunOutcome, dict[str, Any]]:
    """Run ``scenario`` in real time; returns the outcome and the timing figures."""
    ts, plant, sensors, tau_lsb, n_steps, setpoint_raw = rig(doc, scenario, wire)
    out = RunOutcome()
    v_raw = setpoint_raw(scenario.setpoint(0.0))
    out.status = handshake(link, wire, doc, v_raw, allow_hash_mismatch, recorder)
    out.firmware_hash32 = out.status["DESIGN_HASH"]

    tau = np.zeros(3)

    def take(got: tuple[int, bytes], t: float, tau: np.ndarray, sent: list[float] | None) -> np.ndarray:
        """Book one received message; returns the torque in force after it.

        ``sent`` holds the send time of this period's frames until the first
        TORQUE after them arrives (then it is emptied): that is one latency.
        """
        recorder.message(*got, tx=False, t=t)
        decoded = wire.decode(*got)
        if decoded is None:
            return tau
        name, raw = decoded
        if name == "TORQUE":
            arrival = time.monotonic()
            arrivals.append(arrival)
            if sent:
                latencies.append(arrival - sent.pop())
            return np.array([raw["TAU1"], raw["TAU2"], raw["TAU3"]], dtype=float) * tau_lsb
        out.note(name, raw)
        return tau

    latencies: list[float] = []
    arrivals: list[float] = []
    late = 0
    silent_periods = 0
    t0 = time.monotonic()
    with guarded(out):
        for k in range(n_steps):
            deadline = t0 + k * ts
            now = time.monotonic()
            if now - deadline > 0.5 * ts:
                late += 1
            _wait_until(deadline)
            t = k * ts
            # Torques already waiting were computed before this period's frames:
            # take them now, so the latency below only counts answers to these frames.
            while (got := link.recv(0.0)) is not None:
                tau = take(got, t, tau, None)
            want = setpoint_raw(scenario.setpoint(t))
            if want != v_raw:
                v_raw = want
                _send(link, wire, recorder, t, "SETPOINT", {"V_REF": v_raw, "MODE": 0})
            frame = sensors.sample(plant)
            _send(link, wire, recorder, t, "IMU", dict(zip(("PHI", "PHIDOT", "PSI", "PSIDOT"), frame.imu)))
            _send(link, wire, recorder, t, "WHEELS", {"OMEGA1": frame.omega[0], "OMEGA2": frame.omega[1],
                                                       "OMEGA3": frame.omega[2], "STEP": k & 0xFFFF})
            sent = [time.monotonic()]
            # Collect what arrives during the first half of the period.
            while True:
                left = (t0 + (k + 0.5) * ts) - time.monotonic()  # half a period left for the plant
                got = link.recv(max(0.0, left)) if left > 0 else link.recv(0.0)
                if got is None:
                    break
                tau = take(got, t, tau, sent)
            answered = not sent
            silent_periods = 0 if answered else silent_periods + 1
            if silent_periods * ts > 1.0:
                raise HilError(f"the firmware sent no torque for 1 s (up to t = {t:.3f} s)")
            recorder.row(t, plant.state, tau, scenario.setpoint(t), STATES[out.status.get("STATE", 0)])
            plant.step(tau, ts)
            out.steps_done = k + 1
            if progress:
                progress(k + 1, n_steps)
    gaps = np.diff(arrivals) if len(arrivals) > 1 else np.zeros(0)
    timing = {
        "command_latency": latency_stats(latencies),
        "jitter_ms": {"std": float(np.std(gaps) * 1e3) if len(gaps) else None,
                      "max_abs_dev": float(np.abs(gaps - ts).max() * 1e3) if len(gaps) else None},
        "torque_messages": len(arrivals),
        "harness_late_periods": late,
        "periods_without_torque": n_steps - len(latencies),
        "firmware_overruns": out.counters.get("OVERRUNS"),
    }
    return out, timing
