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

# How DESIGN_HASH reads (its DBC comment) when a document has no hash of its own: the paper design's.
_HASH_EXAMPLE = "5e954fdb"

# Supervisor states and reasons: the STATUS message's value tables.
STATES = ("INIT", "RUN", "SAFE", "FAULT")
REASONS = ("NONE", "IMU_TIMEOUT", "WHEELS_TIMEOUT", "LINK_TIMEOUT", "OUT_OF_RANGE", "RESET", "SETPOINT_TIMEOUT")
MODES = ("RUN", "RESET")

# The stamps' window and resynchronisation (firmware/app/pb_app.h, "Stamps"; pb_design.h PB_STAMP_WINDOW,
# PB_STAMP_RESYNC). A WHEELS or SYNC STEP more than STAMP_WINDOW periods ahead of (or behind) the last
# accepted one is no lost-frames gap: the lockstep harness leaves a gap only of the frames lost between two
# answers, and the longest cut a fault scenario makes here is 100 periods (hil/robot/scenarios/link-cut.toml
# at 1 kHz), so 256 leaves room and still refuses a stranger's frame 257 or more periods off. Such a stamp is
# rejected and counted (GUARDS.FAR_STEP), never adopted, unless STAMP_RESYNC of them in a row agree with each
# other (each 1..STAMP_WINDOW ahead of the one before): then the harness truly jumped (it restarted its
# count), and the last of them is adopted as a new reference (GUARDS.RESYNCS). So a single stranger frame
# costs no period, and a real jump costs STAMP_RESYNC - 1 periods unanswered.
STAMP_WINDOW = 256
STAMP_RESYNC = 3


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


def _full_word(name: str, byte: int, fmt: dict[str, Any], unit: str, comment: str) -> Signal:
    """A signed 16-bit signal in a design format whose wire range is the format's whole word.

    For the attitude: a reading beyond the design range must reach the
    firmware as what it is, so that the firmware, not the encoder, decides
    that the linear design no longer holds (FAULT beyond
    :func:`angle_fault_limit`).
    """
    lsb = 2.0 ** -fmt["frac_bits"]
    top = 1 << (fmt["word_bits"] - 1)
    return Signal(name, byte, 16, True, lsb, -top, top - 1, unit, f"{comment}; {fmt['name']}")


def angle_fault_limit(doc: dict[str, Any]) -> int:
    """The raw |phi|, |psi| beyond which the firmware goes to FAULT (``PB_ANGLE_RAW_LIMIT``).

    The design range ``ranges.angle_rad`` in raw LSBs, and at most one LSB
    below the word's top: a reading at the top of the word is a saturated
    sensor, which says only "this much or more", so it must fault even in a
    design whose word has no headroom above its range (``|raw| > limit``
    then catches it). The IMU angle signals carry the whole word
    (:func:`_full_word`), so every reading beyond the limit is on the wire.
    """
    fmt = doc["fixed_point"]["formats"]["phi"]
    raw = int(doc["inputs"]["config"]["ranges"]["angle_rad"] / 2.0 ** -fmt["frac_bits"])
    return min(raw, (1 << (fmt["word_bits"] - 1)) - 2)


def safe_state_rule(doc: dict[str, Any]) -> str:
    """The watchdog rule of a design in one sentence (the DBC's STATUS comment and pb_design.h)."""
    n = doc["inputs"]["config"]["firmware"]["watchdog_periods"]
    ms = n * 1e3 / float(doc["sampled"]["rate_hz"])
    return (f"SAFE, zero torque, when a watched stream (IMU, WHEELS) brings nothing fresh for more than "
            f"watchdog_periods = {n} control period{'' if n == 1 else 's'} ({ms:g} ms): the period {n + 1} after its last message "
            f"answers zero torque with the stream as REASON")


def _u(name: str, byte: int, bits: int, unit: str, comment: str, choices: tuple[str, ...] = ()) -> Signal:
    top = len(choices) - 1 if choices else (1 << bits) - 1
    return Signal(name, byte, bits, False, 1.0, 0, top, unit, comment, choices)


def messages(doc: dict[str, Any]) -> list[Message]:
    """The message set of a design (``design.json`` as a dict)."""
    f = doc["fixed_point"]["formats"]
    cfg = doc["inputs"]["config"]
    rng, limit = cfg["ranges"], cfg["control"]["torque_limit_Nm"]
    beyond = f"beyond +-{rng['angle_rad']:g} rad (the design range) -> FAULT"
    hash8 = str(doc.get("design_hash") or _HASH_EXAMPLE)[:8]  # this design's, read as in design.json
    msgs = [
        Message("IMU", 0x110, "HARNESS", (
            _full_word("PHI", 0, f["phi"], "rad", f"tilt about y, phi (Fig. 2b); {beyond}"),
            _scaled("PHIDOT", 2, f["phidot"], rng["rate_radps"], "rad/s", "phi rate"),
            _full_word("PSI", 4, f["psi"], "rad", f"tilt about z, psi (Fig. 2a); {beyond}"),
            _scaled("PSIDOT", 6, f["psidot"], rng["rate_radps"], "rad/s", "psi rate"),
        ), "attitude and rates from the IMU (Fig. 3), x_s of Section 4; a watched stream"),
        Message("WHEELS", 0x111, "HARNESS", (
            *(_scaled(f"OMEGA{i}", 2 * (i - 1), f["omega"], rng["wheel_speed_radps"], "rad/s",
                      f"wheel {i} speed from its encoder (Fig. 3)") for i in (1, 2, 3)),
            _u("STEP", 6, 16, "", "this stream's sequence stamp: the step k sampled, modulo 2^16; "
               f"1..{STAMP_WINDOW} ahead of the last is new (a gap is counted in SEQ_GAPS), a repeat or "
               f"1..{STAMP_WINDOW} behind is dropped; any other is rejected (GUARDS.FAR_STEP) unless "
               f"{STAMP_RESYNC} in a row agree with each other (then adopted: GUARDS.RESYNCS)"),
        ), "wheel speeds; a watched stream"),
        Message("SETPOINT", 0x112, "HARNESS", (
            _scaled("V_REF", 0, f["v_ref"], rng["velocity_mps"], "m/s", "desired robot velocity V_d (Table 4)"),
            _u("MODE", 2, 8, "", "RUN, or RESET: leave FAULT/SAFE and restart the controller", MODES),
        ), "velocity set-point and mode"),
        # The lockstep clock closes a step, so it must never overtake that
        # step's data: its id is above IMU/WHEELS/SETPOINT, so a transmitter
        # that sends pending frames by priority (lowest id first) still sends
        # it last. Realtime sends none (the firmware's timer is the clock).
        Message("SYNC", 0x113, "HARNESS", (
            _u("STEP", 0, 16, "", "run the control period of step k = STEP, modulo 2^16 (simulated time "
               f"k*T_s); a gap of m < {STAMP_WINDOW} counts m periods without data, a repeat or an older STEP "
               f"runs none; a STEP more than {STAMP_WINDOW} off runs none (GUARDS.FAR_STEP) unless "
               f"{STAMP_RESYNC} in a row agree (then adopted after a SAFE period: GUARDS.RESYNCS)"),
        ), "lockstep clock (as CANopen SYNC): sent after the step's IMU and WHEELS"),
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
            _u("DESIGN_HASH", 4, 32, "", "first 32 bits of the design hash the firmware was built from; "
               f"hex: the first 8 hex digits of the design hash, e.g. {hash8} (a decimal reader shows "
               f"{int(hash8, 16)}: print it as %08x)"),
        ), "supervisor status and heartbeat; " + safe_state_rule(doc)),
        Message("COUNTERS", 0x122, "FIRMWARE", (
            _u("RX_OK", 0, 16, "", "messages accepted"),
            _u("RX_REJECTED", 2, 16, "", "messages or frames rejected, all reasons"),
            _u("SEQ_GAPS", 4, 16, "", "messages missing by serial sequence number or by STEP"),
            _u("OVERRUNS", 6, 16, "", "control steps that missed their deadline"),
        ), "link and timing counters (wrap at 2^16)"),
        Message("REJECTS", 0x123, "FIRMWARE", (
            _u("BAD_FRAME", 0, 16, "", "serial frames dropped: COBS, CRC, size"),
            _u("UNKNOWN_ID", 2, 16, "", "messages with an id not in this database (the firmware's own "
               "ids count in GUARDS.OWN_ID)"),
            _u("BAD_LENGTH", 4, 16, "", "messages whose length is not the DLC"),
            _u("OUT_OF_RANGE", 6, 16, "", "messages with a signal outside its [min|max]"),
        ), "rejections by reason"),
        Message("SEQUENCE", 0x124, "FIRMWARE", (
            _u("DUPLICATES", 0, 16, "", "dropped as repeats: a serial sequence number, a WHEELS or SYNC STEP"),
            _u("LATE", 2, 16, "", f"dropped as older than the last: a WHEELS or SYNC STEP 1..{STAMP_WINDOW} "
               "behind"),
            _u("MISSED_PERIODS", 4, 16, "", "lockstep periods never clocked: SYNC STEP gaps"),
            _u("SYNC_IGNORED", 6, 16, "", "SYNC received in realtime (the timer is the clock)"),
        ), "sequence and clock counters (wrap at 2^16)"),
        # REJECTS and SEQUENCE are full (4 x 16 bits): the guards against a stranger's frames have their
        # own message, sent with SEQUENCE (k % 100 == 50: STATUS, SEQUENCE, GUARDS, TORQUE at most).
        Message("GUARDS", 0x125, "FIRMWARE", (
            _u("FAR_STEP", 0, 16, "", f"rejected: a WHEELS or SYNC STEP more than {STAMP_WINDOW} ahead of or "
               "behind the last accepted (a stranger's stamp); also in RX_REJECTED"),
            _u("OWN_ID", 2, 16, "", "rejected: a frame with one of this firmware's transmit ids (another node "
               "speaks as this one); also in RX_REJECTED"),
            _u("RESYNCS", 4, 16, "", f"stamp sequences adopted after {STAMP_RESYNC} far stamps in a row that agree "
               f"(each 1..{STAMP_WINDOW} ahead of the one before): the sender truly jumped"),
        ), "guards against a stranger's frames (wrap at 2^16)"),
    ]
    ids = [m.serial_id for m in msgs]
    assert len(set(ids)) == len(ids), "serial ids must be unique"
    return msgs


def by_name(doc: dict[str, Any]) -> dict[str, Message]:
    """The messages of a design by name."""
    return {m.name: m for m in messages(doc)}
