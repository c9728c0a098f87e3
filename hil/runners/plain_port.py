"""The port of a run without faults: each step's messages go out as they are, and the answer is awaited.

It packs the step's messages with the DBC's structs directly (:meth:`MessageCodec.encoder_for`: no
message dicts on the hot path); the bytes are those of ``Wire.encode`` of
:func:`pipebot.hil.contract.step_messages.step_messages` (tests/test_wire_fast.py, tests/test_lockstep_lean.py).
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from pipebot.hil.contract.outcome import RunOutcome
from pipebot.hil.contract.port import Link, MessageLog, Msg
from pipebot.hil.contract.waits import ANSWER_TIMEOUT_S
from pipebot.hil.links.step_frames import collect
from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.robot.sensors import IMU_SIGNALS, WHEEL_SIGNALS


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
        The longest wait for a step's answer, s.
    """

    def __init__(self, link: Link, wire: Wire, log: MessageLog, timeout: float = ANSWER_TIMEOUT_S) -> None:
        self.link, self.log, self.timeout = link, log, timeout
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
        send, message = self._send, self._message
        for can_id, data in frames:
            message(can_id, data, True, t)
            send(can_id, data)
        return collect(self.link, self.log, t, k, self.torque_id, True, None, self.timeout), True

    def book(self, k: int, torque: tuple[int, ...] | None, tau: np.ndarray, status: dict[str, int],
             x: Sequence[float]) -> None:
        """Nothing to book without faults."""

    def close(self) -> None:
        """Nothing to stop without faults."""

    def metrics(self, out: RunOutcome) -> dict[str, Any]:
        """No fault metrics without faults."""
        return {}
