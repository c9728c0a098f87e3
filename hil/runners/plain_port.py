"""The port of a run without faults: each step's messages go out as they are, and the answer is awaited.

It packs the step's messages with the DBC's structs directly (:meth:`MessageCodec.encoder_for`: no
message dicts on the hot path); the bytes are those of ``Wire.encode`` of
:func:`pipebot.hil.contract.step_messages.step_messages` (tests/test_wire_fast.py, tests/test_lockstep_lean.py).

It does not know what the link loses, so it waits for every answer: as long as its
:class:`pipebot.hil.contract.waits.AnswerClock` says (the whole ``timeout`` until an answer was lost, then
the measured answer times), so a lost answer is cheap on a lossy link and a slow one on a loaded host is
still waited for.
"""
from __future__ import annotations

import collections
import time
from typing import Any, Sequence

import numpy as np

from pipebot.hil.contract.outcome import RunOutcome
from pipebot.hil.contract.port import Link, MessageLog, Msg
from pipebot.hil.contract.waits import ANSWER_TIMEOUT_S, AnswerClock
from pipebot.hil.links.step_frames import collect
from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.robot.sensors import IMU_SIGNALS, WHEEL_SIGNALS


RECENT_ANSWERS = 32
"""Answer times kept while the link loses nothing (one step in 8); the clock's estimate is made from them at the
first loss."""


class PlainPort:
    """A :class:`pipebot.hil.contract.port.Port` without faults over ``link`` (see the module docstring).

    Parameters
    ----------
    link : Link
        The link the run opened.
    wire : Wire
        The messages.
    log : MessageLog
        Every frame sent and received is booked there (the recorder) as it goes.
    timeout : float
        The longest wait for a step's answer, s (the ceiling of :attr:`clock`).
    first_rtt_s : float, optional
        The handshake's round trip: the clock's first sample.
    """

    def __init__(self, link: Link, wire: Wire, log: MessageLog, timeout: float = ANSWER_TIMEOUT_S,
                 first_rtt_s: float | None = None) -> None:
        self.link, self.log, self.timeout = link, log, timeout
        self.clock = AnswerClock(timeout, first_rtt_s=first_rtt_s)
        self._recent: collections.deque[float] = collections.deque(maxlen=RECENT_ANSWERS)
        self._got: list[Msg] = []
        self._sent_at: float | None = None
        self._waiting: tuple[bytes, float | None] | None = None  # STEP bytes, send time of the last step not answered
        by_name = wire.by_name
        self.torque_id = by_name["TORQUE"].can_id
        self._imu_id, self._enc_imu = by_name["IMU"].can_id, by_name["IMU"].encoder_for(IMU_SIGNALS)
        self._wheels_id = by_name["WHEELS"].can_id
        self._enc_wheels = by_name["WHEELS"].encoder_for(WHEEL_SIGNALS + ("STEP",))
        self._setpoint_id = by_name["SETPOINT"].can_id
        self._enc_setpoint = by_name["SETPOINT"].encoder_for(("V_REF", "MODE"))
        sync = by_name.get("SYNC")
        self._sync_id = None if sync is None else sync.can_id
        self._enc_sync = None if sync is None else sync.encoder_for(("STEP",))
        self._send, self._message = link.send, log.message

    def exchange(self, k: int, t: float, setpoint: int | None, imu: tuple[int, ...],
                 omega: tuple[int, ...]) -> tuple[list[Msg], bool]:
        """Send step k's messages (SETPOINT when ``setpoint`` is given, IMU, WHEELS, SYNC where the wire has
        it); return the firmware's frames until the TORQUE answering k, and True: an answer is always expected."""
        k16 = k & 0xFFFF
        frames = []  # all encoded before any goes: a value that cannot be encoded sends none of the step's
        if setpoint is not None:
            frames.append((self._setpoint_id, self._enc_setpoint(setpoint, 0)))
        frames.append((self._imu_id, self._enc_imu(*imu)))
        frames.append((self._wheels_id, self._enc_wheels(omega[0], omega[1], omega[2], k16)))
        if self._enc_sync is not None:
            frames.append((self._sync_id, self._enc_sync(k16)))  # the clock: runs step k's period
        send, message, clock = self._send, self._message, self.clock
        # the answer's time: every step once the link lost one, else one step in 8 (a clock read costs ~0.1-0.2 us)
        self._sent_at = sent_at = time.monotonic() if clock.lossy or not k & 7 else None
        for can_id, data in frames:
            message(can_id, data, True, t)
            send(can_id, data)
        got = self._got = collect(self.link, self.log, t, k, self.torque_id, True, None, clock.timeout)
        last = got[-1] if sent_at is not None and got else None
        if last is not None and last[0] == self.torque_id and last[1][6:8] == k16.to_bytes(2, "little"):
            if clock.lossy:  # collect ended on the answer to k
                clock.answered(time.monotonic() - sent_at)
            else:  # a link that loses nothing: the sample kept, the estimate made at the first loss
                self._recent.append(time.monotonic() - sent_at)
        if self._waiting is not None:  # the answer to the step whose wait ran out, come after all: slow, not lost
            late_step, late_sent = self._waiting
            if any(c == self.torque_id and d[6:8] == late_step for c, d in got):
                if late_sent is not None:
                    clock.slow(time.monotonic() - late_sent)
                self._waiting = None
        return got, True

    def book(self, k: int, torque: tuple[int, ...] | None, tau: np.ndarray, status: dict[str, int],
             x: Sequence[float]) -> None:
        """Step k's answer as the loop took it: a step with none (``torque`` None) whose answer did not come
        either (not one refused) ran out its wait, and the clock adapts from then on."""
        if torque is not None:
            return
        got, step = self._got, (k & 0xFFFF).to_bytes(2, "little")
        if got and got[-1][0] == self.torque_id and got[-1][1][6:8] == step:
            return  # it came, and was refused (hil/contract/answers.py): no loss
        clock = self.clock
        if not clock.lossy:
            for rtt in self._recent:
                clock.answered(rtt)
        clock.lost()
        self._waiting = (step, self._sent_at)  # None: a step whose time was not read (the first loss only)

    def close(self) -> None:
        """Nothing to stop without faults."""

    def metrics(self, out: RunOutcome) -> dict[str, Any]:
        """No fault metrics without faults."""
        return {}
