"""Does the message set at the control rate fit the link?

Per control step the wire carries IMU, WHEELS and TORQUE; STATUS every
STATUS_EVERY steps and COUNTERS and REJECTS every COUNTERS_EVERY steps
(firmware/core/pb_app.c; tests/test_link_budget.py counts what the firmware
really sends). SETPOINT is rare and not counted.

Classic CAN, 11-bit id, ``n`` data bytes: 44 + 8n bits of frame (SOF to
EOF) plus 3 bits of interframe space, and in the worst case
``floor((34 + 8n - 1) / 4)`` stuff bits in the 34 + 8n bits from SOF to the
end of the CRC (Davis, Burns, Bril and Lukkien, "Controller Area Network
(CAN) schedulability analysis: refuted, revisited and revised", 2007, eq. 2):
``55 + 10 n`` bits, 135 for 8 data bytes.

Serial: each message is one frame of ``n + 6`` bytes (pb_serial_frame.h), 10
bits per byte on an 8N1 UART.
"""
from __future__ import annotations

from dataclasses import dataclass

from designer.errors import UserError
from hil.links.wire_codec import Wire

STATUS_EVERY = 10
COUNTERS_EVERY = 100


def can_frame_bits(n: int) -> int:
    """Worst-case bits on the bus of one classic CAN data frame with an 11-bit id."""
    stuffable = 34 + 8 * n
    return 44 + 8 * n + 3 + (stuffable - 1) // 4


def per_step(wire: Wire) -> dict[str, float]:
    """Messages per control step, by name."""
    return {"IMU": 1.0, "WHEELS": 1.0, "TORQUE": 1.0, "STATUS": 1.0 / STATUS_EVERY,
            "COUNTERS": 1.0 / COUNTERS_EVERY, "REJECTS": 1.0 / COUNTERS_EVERY}


@dataclass(frozen=True)
class Budget:
    """Load of one link at one rate."""

    link: str
    capacity_bps: float
    used_bps: float

    @property
    def load(self) -> float:
        return self.used_bps / self.capacity_bps

    def line(self) -> str:
        return f"{self.link}: {self.used_bps / 1e3:.1f} kbit/s of {self.capacity_bps / 1e3:g} kbit/s ({100 * self.load:.1f} %)"


def can_budget(wire: Wire, rate_hz: float, bitrate: float) -> Budget:
    """Worst-case CAN bus load (stuff bits included) at ``bitrate``."""
    bits = sum(k * can_frame_bits(wire.by_name[m].dlc) for m, k in per_step(wire).items())
    return Budget(f"CAN {bitrate / 1e3:g} kbit/s", bitrate, bits * rate_hz)


def serial_budget(wire: Wire, rate_hz: float, baud: float) -> Budget:
    """UART byte rate (8N1: 10 bits a byte) at ``baud``."""
    nbytes = sum(k * (wire.by_name[m].dlc + 6) for m, k in per_step(wire).items())
    return Budget(f"serial {baud:g} baud", baud, nbytes * 10 * rate_hz)


def check(budget: Budget) -> Budget:
    """Refuse, in one line, a link the message set does not fit."""
    if budget.load > 1.0:
        raise UserError(f"the messages at the control rate do not fit the link: {budget.line()}; "
                        "lower the control rate or raise the bit rate")
    return budget
