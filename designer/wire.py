"""The wire schema: every message between harness and firmware, defined once.

The DBC (templates/pipebot.dbc.j2) and the C codec (templates/pb_messages.*.j2)
are both rendered from :func:`messages`, and the harness reads the DBC back
with cantools, so the two sides cannot disagree. Signal scales are the
design's number formats: a signal's raw value on the wire *is* the raw
fixed-point input of the control step, with no conversion in the firmware.

All signals are little-endian (DBC ``@1``) and byte-aligned. On the serial
link a message travels with ``msg_id = can_id & 0xFF`` (unique by
construction, checked below).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

# Supervisor states and reasons: the STATUS message's value tables.
STATES = ("INIT", "RUN", "SAFE", "FAULT")
REASONS = ("NONE", "IMU_TIMEOUT", "WHEELS_TIMEOUT", "LINK_TIMEOUT", "OUT_OF_RANGE", "RESET", "SETPOINT_TIMEOUT")
MODES = ("RUN", "RESET")


@dataclass(frozen=True)
class Signal:
    """One signal: ``physical = raw * scale``, raw in ``[raw_min, raw_max]``."""

    name: str
    start_byte: int
    bits: int
    signed: bool
    scale: float
    raw_min: int
    raw_max: int
    unit: str
    comment: str
    choices: tuple[str, ...] = ()

    @property
    def start_bit(self) -> int:
        return 8 * self.start_byte

    @property
    def minimum(self) -> float:
        return self.raw_min * self.scale

    @property
    def maximum(self) -> float:
        return self.raw_max * self.scale

    @property
    def c_type(self) -> str:
        return f"{'int' if self.signed else 'uint'}{self.bits}_t"


@dataclass(frozen=True)
class Message:
    """One CAN message (classic CAN, 11-bit id, at most 8 data bytes)."""

    name: str
    can_id: int
    sender: str
    signals: tuple[Signal, ...]
    comment: str

    @property
    def dlc(self) -> int:
        return max(s.start_byte + s.bits // 8 for s in self.signals)

    @property
    def serial_id(self) -> int:
        return self.can_id & 0xFF


def _scaled(name: str, byte: int, fmt: dict[str, Any], range_abs: float, unit: str, comment: str) -> Signal:
    """A signed 16-bit signal in a design format, limited to its design range."""
    lsb = 2.0 ** -fmt["frac_bits"]  # exact; design.json's "lsb" is rounded for reading
    raw = min(int(range_abs / lsb), (1 << (fmt["word_bits"] - 1)) - 1)
    return Signal(name, byte, 16, True, lsb, -raw, raw, unit, f"{comment}; {fmt['name']}")


def _u(name: str, byte: int, bits: int, unit: str, comment: str, choices: tuple[str, ...] = ()) -> Signal:
    top = len(choices) - 1 if choices else (1 << bits) - 1
    return Signal(name, byte, bits, False, 1.0, 0, top, unit, comment, choices)


def messages(doc: dict[str, Any]) -> list[Message]:
    """The message set of a design (``design.json`` as a dict)."""
    f = doc["fixed_point"]["formats"]
    cfg = doc["inputs"]["config"]
    rng, limit = cfg["ranges"], cfg["control"]["torque_limit_Nm"]
    step = _u("STEP", 6, 16, "", "control step k, modulo 2^16; simulated time k*T_s in lockstep")
    msgs = [
        Message("IMU", 0x110, "HARNESS", (
            _scaled("PHI", 0, f["phi"], rng["angle_rad"], "rad", "tilt about y, phi (Fig. 2b)"),
            _scaled("PHIDOT", 2, f["phidot"], rng["rate_radps"], "rad/s", "phi rate"),
            _scaled("PSI", 4, f["psi"], rng["angle_rad"], "rad", "tilt about z, psi (Fig. 2a)"),
            _scaled("PSIDOT", 6, f["psidot"], rng["rate_radps"], "rad/s", "psi rate"),
        ), "attitude and rates from the IMU (Fig. 3), x_s of Section 4"),
        Message("WHEELS", 0x111, "HARNESS", (
            *(_scaled(f"OMEGA{i}", 2 * (i - 1), f["omega"], rng["wheel_speed_radps"], "rad/s",
                      f"wheel {i} speed from its encoder (Fig. 3)") for i in (1, 2, 3)),
            step,
        ), "wheel speeds; completes the sensor set of step STEP and triggers the control step"),
        Message("SETPOINT", 0x112, "HARNESS", (
            _scaled("V_REF", 0, f["v_ref"], rng["velocity_mps"], "m/s", "desired robot velocity V_d (Table 4)"),
            _u("MODE", 2, 8, "", "RUN, or RESET: leave FAULT/SAFE and restart the controller", MODES),
        ), "velocity set-point and mode"),
        Message("TORQUE", 0x120, "FIRMWARE", (
            *(_scaled(f"TAU{i}", 2 * (i - 1), f["tau"], limit, "N*m", f"wheel {i} torque command")
              for i in (1, 2, 3)),
            _u("STEP", 6, 16, "", "the step these torques answer"),
        ), "torque command, one per control step"),
        Message("STATUS", 0x121, "FIRMWARE", (
            _u("STATE", 0, 8, "", "supervisor state", STATES),
            _u("REASON", 1, 8, "", "why the supervisor is in this state", REASONS),
            _u("FLAGS", 2, 8, "", "bit 0: a torque saturated; bit 1: an integrator clamped"),
            _u("HEARTBEAT", 3, 8, "", "increments with every STATUS"),
            _u("DESIGN_HASH", 4, 32, "", "first 32 bits of the design hash the firmware was built from"),
        ), "supervisor status and heartbeat"),
        Message("COUNTERS", 0x122, "FIRMWARE", (
            _u("RX_OK", 0, 16, "", "messages accepted"),
            _u("RX_REJECTED", 2, 16, "", "messages or frames rejected, all reasons"),
            _u("SEQ_GAPS", 4, 16, "", "messages missing by serial sequence number or by STEP"),
            _u("OVERRUNS", 6, 16, "", "control steps that missed their deadline"),
        ), "link and timing counters (wrap at 2^16)"),
        Message("REJECTS", 0x123, "FIRMWARE", (
            _u("BAD_FRAME", 0, 16, "", "serial frames dropped: COBS, CRC, size"),
            _u("UNKNOWN_ID", 2, 16, "", "messages with an id not in this database"),
            _u("BAD_LENGTH", 4, 16, "", "messages whose length is not the DLC"),
            _u("OUT_OF_RANGE", 6, 16, "", "messages with a signal outside its [min|max]"),
        ), "rejections by reason"),
    ]
    ids = [m.serial_id for m in msgs]
    assert len(set(ids)) == len(ids), "serial ids must be unique"
    return msgs


def by_name(doc: dict[str, Any]) -> dict[str, Message]:
    """The messages of a design by name."""
    return {m.name: m for m in messages(doc)}
