"""Does the message set at the control rate fit the link?

Per control step the wire carries IMU, WHEELS (and SYNC in lockstep, where
the wire has it) and TORQUE; STATUS every STATUS_EVERY steps and COUNTERS,
REJECTS (and SEQUENCE and GUARDS, where the wire has them) every COUNTERS_EVERY steps
(firmware/app/pb_app_period.c; tests/test_hil_run.py counts what the firmware
really sends). SETPOINT is rare and not counted.

Classic CAN, 11-bit id, ``n`` data bytes: 44 + 8n bits of frame (SOF to
EOF) plus 3 bits of interframe space, and in the worst case
``floor((34 + 8n - 1) / 4)`` stuff bits in the 34 + 8n bits from SOF to the
end of the CRC (Davis, Burns, Bril and Lukkien, "Controller Area Network
(CAN) schedulability analysis: refuted, revisited and revised", 2007, eq. 2):
``55 + 10 n`` bits, 135 for 8 data bytes.

Serial: each message is one frame of ``n + 6`` bytes (pb_serial_frame.h), 10
bits per byte on an 8N1 UART. A UART is full duplex: what the harness sends
(the DBC's HARNESS messages) and what the firmware sends (its FIRMWARE
messages) each have the whole baud rate, so each direction is budgeted on its own and the busier one decides. A
CAN bus is shared: every frame of both directions counts against one bit
rate. A pseudo-terminal or QEMU's UART is not paced by the baud rate, but its
budget is checked all the same: the run stands for the UART it names, and a
UART of that baud could not carry it.
"""
from __future__ import annotations

from dataclasses import dataclass

from pipebot.common.errors import UserError
from pipebot.hil.links.wire_codec import Wire

STATUS_EVERY = 10
COUNTERS_EVERY = 100


def can_frame_bits(n: int) -> int:
    """Worst-case bits on the bus of one classic CAN data frame with an 11-bit id."""
    stuffable = 34 + 8 * n
    return 44 + 8 * n + 3 + (stuffable - 1) // 4


def per_step(wire: Wire, mode: str = "lockstep") -> dict[str, float]:
    """Messages per control step, by name (SYNC only in lockstep, and only on a wire that has it)."""
    out = {"IMU": 1.0, "WHEELS": 1.0, "TORQUE": 1.0, "STATUS": 1.0 / STATUS_EVERY,
           "COUNTERS": 1.0 / COUNTERS_EVERY, "REJECTS": 1.0 / COUNTERS_EVERY}
    if mode == "lockstep" and "SYNC" in wire.by_name:
        out["SYNC"] = 1.0
    for name in ("SEQUENCE", "GUARDS"):
        if name in wire.by_name:
            out[name] = 1.0 / COUNTERS_EVERY
    return out


def to_firmware(wire: Wire, name: str) -> bool:
    """Whether the harness sends message ``name`` (its DBC sender is HARNESS), else the firmware does."""
    return "HARNESS" in wire.db.get_message_by_name(name).senders


@dataclass(frozen=True)
class Budget:
    """Load of one link at one rate.

    ``used_bps`` is the busiest direction's (or the shared bus's) bit rate;
    ``directions``, for a full-duplex link, each direction's.
    """

    link: str
    capacity_bps: float
    used_bps: float
    directions: tuple[tuple[str, float], ...] = ()

    @property
    def load(self) -> float:
        return self.used_bps / self.capacity_bps

    def line(self) -> str:
        if not self.directions:
            return (f"{self.link}: {self.used_bps / 1e3:.1f} kbit/s of {self.capacity_bps / 1e3:g} kbit/s "
                    f"({100 * self.load:.1f} %)")
        each = ", ".join(f"{name} {bps / 1e3:.1f} kbit/s ({100 * bps / self.capacity_bps:.1f} %)"
                         for name, bps in self.directions)
        return f"{self.link}: {each}, of {self.capacity_bps / 1e3:g} kbit/s each way"


def can_budget(wire: Wire, rate_hz: float, bitrate: float, mode: str = "lockstep") -> Budget:
    """Worst-case CAN bus load (stuff bits included) at ``bitrate``: both directions share the bus."""
    bits = sum(k * can_frame_bits(wire.by_name[m].dlc) for m, k in per_step(wire, mode).items())
    return Budget(f"CAN {bitrate / 1e3:g} kbit/s", bitrate, bits * rate_hz)


def serial_budget(wire: Wire, rate_hz: float, baud: float, mode: str = "lockstep") -> Budget:
    """UART byte rate (8N1: 10 bits a byte) at ``baud``, each direction on its own (full duplex)."""
    bps = {"to firmware": 0.0, "from firmware": 0.0}
    for m, k in per_step(wire, mode).items():
        bps["to firmware" if to_firmware(wire, m) else "from firmware"] += k * (wire.by_name[m].dlc + 6) * 10 * rate_hz
    return Budget(f"serial {baud:g} baud", baud, max(bps.values()), tuple(bps.items()))


def check(budget: Budget) -> Budget:
    """Refuse, in one line, a link the message set does not fit (on a full-duplex link: either direction)."""
    if budget.load > 1.0:
        raise UserError(f"the messages at the control rate do not fit the link: {budget.line()}; "
                        "lower the control rate or raise the bit rate")
    return budget
