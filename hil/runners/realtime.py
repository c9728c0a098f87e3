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
- missed deadlines, on each side: the harness's own lateness (when each
  period's sensor frames left, against their schedule ``t0 + k * Ts``; a
  period is late when they left more than half a period after it), and the
  firmware's OVERRUNS counter.

A run on a busy host can miss its deadlines in the harness, not in the
firmware: frames that leave late starve the firmware, whose watchdog then
rightly goes SAFE, and every check fails for the host's sake. Such a run is
*not valid* (:func:`validity`): more than :data:`LATE_FRACTION_MAX` of its
periods late, or a gap between two periods' frames at least as long as the
firmware's watchdog span (``watchdog_periods + 1`` periods: the firmware
goes safe for the host's sake). ``pipebot hil`` then says so and exits 3.
"""
from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from pipebot.designer.wire import REASONS, STATES
from pipebot.hil.contract.run_errors import HilError
from pipebot.hil.contract.answers import AnswerGuard
from pipebot.hil.contract.outcome import RunOutcome, guarded
from pipebot.hil.contract.port import Link
from pipebot.hil.contract.step_messages import setpoint_message, step_messages
from pipebot.hil.links.step_frames import send_message
from pipebot.hil.runners.handshake import handshake
from pipebot.hil.runners.rig import rig
from pipebot.hil.results.recorder import Recorder
from pipebot.hil.robot.scenario import Scenario
from pipebot.hil.links.wire_codec import Wire

# Busy-wait the last stretch before a deadline: sleep() overshoots by ~0.1 ms.
_SPIN_S = 0.0003


def _wait_until(deadline: float) -> None:
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return
        if left > _SPIN_S:
            time.sleep(left - _SPIN_S)


LATE_FRACTION_MAX = 0.01
"""Most periods (fraction) whose frames may leave more than half a period late in a valid run."""


def latency_stats(samples_s: list[float] | np.ndarray) -> dict[str, float | None]:
    """Median, p99 and max in milliseconds."""
    if len(samples_s) == 0:
        return {"median_ms": None, "p99_ms": None, "max_ms": None}
    a = np.asarray(samples_s) * 1e3
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}


def validity(late_periods: int, periods: int, max_gap_s: float | None, ts: float,
             watchdog_periods: int | None) -> str | None:
    """Why a realtime run is not valid, or None when the harness kept its schedule.

    Parameters
    ----------
    late_periods, periods : int
        Periods whose frames left more than half a period late, and periods run.
    max_gap_s : float or None
        Longest time between two consecutive periods' frames.
    ts : float
        The control period, s.
    watchdog_periods : int or None
        The firmware's watchdog (design.json ``firmware.watchdog_periods``):
        a gap of ``watchdog_periods + 1`` periods makes it go safe.
    """
    why = []
    if periods and late_periods > LATE_FRACTION_MAX * periods:
        why.append(f"the harness sent {late_periods} of {periods} periods' frames more than "
                   f"{0.5 * ts * 1e3:g} ms late (at most {LATE_FRACTION_MAX:.0%} allowed)")
    if max_gap_s is not None and watchdog_periods is not None and max_gap_s >= (watchdog_periods + 1) * ts:
        why.append(f"it left {max_gap_s * 1e3:.1f} ms between two periods' frames, past the firmware's "
                   f"watchdog ({watchdog_periods + 1} periods)")
    if not why:
        return None
    return "; ".join(why) + ": the host, not the firmware, missed these deadlines (rerun on a quiet host)"


def run_realtime(doc: dict[str, Any], scenario: Scenario, link: Link, wire: Wire, recorder: Recorder,
                 allow_hash_mismatch: bool = False,
                 progress: Callable[[int, int], None] | None = None, out: RunOutcome | None = None,
                 timing: dict[str, Any] | None = None, build_dir: Any = None) -> tuple[RunOutcome, dict[str, Any]]:
    """Run ``scenario`` in real time; returns the outcome and the timing figures.

    ``out`` and ``timing`` (new ones by default) are filled on every path, so
    a caller that passes its own has the steps done and the figures of a run
    that failed or was interrupted.
    """
    r = rig(doc, scenario, wire, build_dir)  # build_dir: where the compiled plant is cached (the run's)
    ts, plant, sensors, tau_lsb, n_steps, setpoint_raw = r.ts, r.plant, r.sensors, r.tau_lsb, r.n_steps, r.setpoint_raw
    out = RunOutcome() if out is None else out
    timing = {} if timing is None else timing
    v_raw = setpoint_raw(scenario.setpoint(0.0))

    tau = np.zeros(3)

    def take(got: tuple[int, bytes], t: float, tau: np.ndarray, sent: list[float] | None) -> np.ndarray:
        """Book one received message; returns the torque in force after it.

        ``sent`` holds the send time of this period's frames until the first
        TORQUE after them arrives (then it is emptied): that is one latency.
        """
        recorder.message(*got, tx=False, t=t)
        decoded = wire.decode_answer(*got)
        if decoded is None:
            out.foreign_frames += 1
            return tau
        name, raw = decoded
        why = guard.check_named(got[0], raw, wire.by_id[got[0]].signals)  # hil/contract/answers.py
        if why is not None:
            out.refuse(why)  # not acted on: the torque in force stays
            return tau
        if name == "TORQUE":
            arrival = time.monotonic()
            arrivals.append(arrival)
            if sent:
                latencies.append(arrival - sent.pop())
            return np.array([raw["TAU1"], raw["TAU2"], raw["TAU3"]], dtype=float) * tau_lsb
        out.note(name, raw)
        return tau

    guard = AnswerGuard.of(wire)  # every answer checked against the design before it is acted on
    latencies: list[float] = []
    arrivals: list[float] = []
    sent_at = np.zeros(n_steps)  # when each period's frames left, on the monotonic clock
    silent_periods = 0
    t0 = time.monotonic()
    try:
        with guarded(out):
            out.status = handshake(link, wire, doc, v_raw, allow_hash_mismatch, recorder, guard, out.refuse)
            out.firmware_hash32 = guard.hash32 = out.status["DESIGN_HASH"]
            t0 = time.monotonic()
            for k in range(n_steps):
                deadline = t0 + k * ts
                _wait_until(deadline)
                t = k * ts
                # Torques already waiting were computed before this period's frames:
                # take them now, so the latency below only counts answers to these frames.
                while (got := link.recv(0.0)) is not None:
                    tau = take(got, t, tau, None)
                want = setpoint_raw(scenario.setpoint(t))
                if want != v_raw:
                    v_raw = want
                    send_message(link, wire, recorder, t, *setpoint_message(v_raw))
                frame = sensors.sample(plant)
                for name, raw in step_messages(wire, k, frame.imu, frame.omega, clock=False):
                    send_message(link, wire, recorder, t, name, raw)
                sent = [time.monotonic()]
                sent_at[k] = sent[0]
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
                recorder.row(t, plant.state, tau, scenario.setpoint(t), STATES[out.status.get("STATE", 0)],
                             REASONS[out.status.get("REASON", 0)])
                plant.step(tau, ts)
                out.steps_done = k + 1
                if progress:
                    progress(k + 1, n_steps)
    finally:
        timing.update(_timing(sent_at[:out.steps_done], t0, ts, arrivals, latencies, out, doc))
    return out, timing


def _timing(sent_at: np.ndarray, t0: float, ts: float, arrivals: list[float], latencies: list[float],
            out: RunOutcome, doc: dict[str, Any]) -> dict[str, Any]:
    """The run's timing figures, the harness's beside the firmware's, and whether the run is valid."""
    n = len(sent_at)
    lateness = sent_at - (t0 + ts * np.arange(n))  # the harness's own: its sends against their schedule
    send_gaps = np.diff(sent_at)
    gaps = np.diff(arrivals) if len(arrivals) > 1 else np.zeros(0)
    late = int(np.count_nonzero(lateness > 0.5 * ts))
    max_gap = float(send_gaps.max()) if len(send_gaps) else None
    watchdog = doc.get("inputs", {}).get("config", {}).get("firmware", {}).get("watchdog_periods")
    return {
        "command_latency": latency_stats(latencies),
        "jitter_ms": {"std": float(np.std(gaps) * 1e3) if len(gaps) else None,
                      "max_abs_dev": float(np.abs(gaps - ts).max() * 1e3) if len(gaps) else None},
        "torque_messages": len(arrivals),
        "harness_lateness": latency_stats(lateness),
        "harness_late_periods": late,
        "harness_max_send_gap_ms": max_gap * 1e3 if max_gap is not None else None,
        "periods_without_torque": n - len(latencies),
        "firmware_overruns": out.counters.get("OVERRUNS"),
        "not_valid": validity(late, n, max_gap, ts, watchdog),
    }
