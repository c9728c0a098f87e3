"""The ``[[faults]]`` of a scenario, and its ``[actuators]``: parsed, bounded, validated.

A fault is one table::

    [[faults]]
    kind = "drop"                 # one of KINDS
    start_s = 0.5                 # or start_step = 500 (default: from step 0)
    end_s = 1.0                   # or end_step = 1000, exclusive (default: to the end of the run)
    messages = ["WHEELS"]         # link kinds: the messages it acts on (default: all of its direction)
    direction = "to_firmware"     # link kinds: or "from_firmware" (cut acts both ways)
    probability = 0.1             # drop, duplicate, reorder, can_corrupt
    seed = 7                      # every random decision comes from it (per step and frame, never wall time)

and the kinds' own keys (:data:`KEYS`): ``periods``/``extra_periods``
(delay: fixed and random extra, in control periods; restart: periods down),
``ber`` (serial_ber, payload_error: bit error rate), ``sensor`` (``imu`` or
``wheels``) with ``signals`` (a subset of its signals), ``value`` (bias, in
the signal's SI unit), ``std`` (noise), ``angle_deg`` (beyond_range).

The hostile kinds (:data:`HOSTILE_KINDS`) are a stranger's frames, well formed
(a valid CRC, the right length): ``future_step`` sends the firmware a copy of
the step's SYNC or WHEELS with STEP = k + ``offset``; on the way back,
``absurd_status`` sets a STATUS's STATE and REASON to ``state`` and ``reason``
(outside their tables by default), ``torque_beyond`` sets a TORQUE's TAU1..3 to
+-``torque_Nm`` (by default the raw word's top, 32767 LSB: beyond the design's
torque limit) and ``foreign_hash`` puts another design's hash in a STATUS.

``[actuators] hold_periods = N`` (default :data:`DEFAULT_HOLD_PERIODS`): a
step with no torque answer keeps the last command for at most N periods, then
the motor driver's command timeout applies zero torque.

Every value that sizes time or memory is bounded; every number must be
finite. A bad entry raises :class:`FaultSpecError` naming ``faults[i].key``, in
the words of :mod:`pipebot.common.validate`. The hold itself is
:class:`pipebot.hil.contract.hold.Hold`; the faults act in hil/faults/.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pipebot.common.errors import UserError, shown
from pipebot.common.keydoc import KeyDoc
from pipebot.common.validate import Validator, key_shown

LINK_KINDS = ("drop", "delay", "duplicate", "reorder", "cut", "serial_ber", "can_corrupt", "payload_error")
SENSOR_KINDS = ("silent", "stuck", "bias", "noise", "beyond_range")
FIRMWARE_KINDS = ("kill", "restart")
HOSTILE_FROM_FIRMWARE = ("absurd_status", "torque_beyond", "foreign_hash")
"""Hostile kinds that change the firmware's answers on their way to the harness (its checks must refuse them)."""
HOSTILE_KINDS = ("future_step",) + HOSTILE_FROM_FIRMWARE
"""A stranger's well-formed frames: to the firmware (future_step), or as the firmware's answers."""
KINDS = LINK_KINDS + SENSOR_KINDS + FIRMWARE_KINDS + HOSTILE_KINDS
STAMPED = ("SYNC", "WHEELS")
"""The messages with a STEP stamp that ``future_step`` can send ahead."""
DIRECTIONS = ("to_firmware", "from_firmware")
SENSORS = {"imu": ("PHI", "PHIDOT", "PSI", "PSIDOT"), "wheels": ("OMEGA1", "OMEGA2", "OMEGA3")}
"""The sensor streams a sensor fault acts on: their message is the upper-case name (IMU, WHEELS)."""

_COMMON = ("kind", "start_s", "end_s", "start_step", "end_step", "seed")
_NO_END = ("kill", "restart")
KEYS: dict[str, tuple[str, ...]] = {
    "drop": ("messages", "direction", "probability"),
    "delay": ("messages", "direction", "periods", "extra_periods"),
    "duplicate": ("messages", "direction", "probability"),
    "reorder": ("messages", "direction", "probability"),
    "cut": (),
    "serial_ber": ("messages", "direction", "ber"),
    "can_corrupt": ("messages", "direction", "probability"),
    "payload_error": ("messages", "direction", "ber"),
    "silent": ("sensor",),
    "stuck": ("sensor", "signals"),
    "bias": ("sensor", "signals", "value"),
    "noise": ("sensor", "signals", "std"),
    "beyond_range": ("angle_deg", "signals"),
    "kill": (),           # killed for good: from the start to the end of the run
    "restart": ("periods",),  # killed, and a new firmware after `periods` periods (end_* not taken)
    "future_step": ("messages", "probability", "offset"),
    "absurd_status": ("probability", "state", "reason"),
    "torque_beyond": ("probability", "torque_Nm"),
    "foreign_hash": ("probability",),
}
"""The keys each kind takes besides the common ones (kind, start/end, seed)."""

MAX_FAULTS = 64
MAX_STEP = 10**9
MAX_TIME_S = 1e6
MAX_PERIODS = 100_000
MAX_SEED = 2**63 - 1
MAX_MESSAGES = 16
MAX_BER = 0.5
MAX_ABS_VALUE = 1e3
MAX_HOLD_PERIODS = 100_000
MAX_OFFSET = (1 << 16) - 1
DEFAULT_OFFSET = 1000
DEFAULT_STATE, DEFAULT_REASON = 200, 99
MAX_TORQUE_NM = 1e3
DEFAULT_HOLD_PERIODS = 2
"""Periods a motor driver keeps its last command when none comes (its command timeout), then zero torque."""


def _takers(key: str) -> str:
    """Which kinds take ``key``, for docs/config.md."""
    if key == "kind":
        return "the keys below say which kinds take them"
    if key in _COMMON:
        return "every kind" if not key.startswith("end_") else "every kind but " + ", ".join(_NO_END)
    return ", ".join(k for k in KINDS if key in KEYS[k])


_FAULT_KEYS: tuple[tuple[str, str, str, str, str, str], ...] = (
    # key, type, unit, default, range, meaning
    ("kind", "string", "", "required", " or ".join(f'"{k}"' for k in KINDS), "what the fault does (docs/faults.md)"),
    ("start_s", "float", "s", "0", f"0 to {MAX_TIME_S:.0f}, before duration_s", "first step, by time"),
    ("end_s", "float", "s", "the end of the run", f"after start_s, at most {MAX_TIME_S:.0f}", "end (exclusive), by time"),
    ("start_step", "int", "control period", "0", f"0 to {MAX_STEP}", "first step, by number (not with start_s/end_s)"),
    ("end_step", "int", "control period", "the end of the run", f"after start_step, at most {MAX_STEP}",
     "end (exclusive), by number"),
    ("seed", "int", "", "0", "0 to 2^63 - 1", "every random decision comes from it, per step and frame"),
    ("messages", "list of string", "", "every message of its direction (future_step: SYNC)",
     f"1 to {MAX_MESSAGES} message names (future_step: SYNC, WHEELS)", "the messages a link fault acts on"),
    ("direction", "string", "", '"to_firmware"', " or ".join(f'"{d}"' for d in DIRECTIONS), "which way it acts"),
    ("probability", "float", "", "1", "0 to 1", "chance per frame"),
    ("periods", "int", "control period", "0 (restart: required)", f"0 to {MAX_PERIODS} (restart: 1 to {MAX_PERIODS})",
     "delay: fixed delay; restart: periods down"),
    ("extra_periods", "int", "control period", "0", f"0 to {MAX_PERIODS}", "delay: random extra delay, up to it"),
    ("ber", "float", "", "required", f"> 0, at most {MAX_BER:g}", "bit error rate"),
    ("sensor", "string", "", "required", " or ".join(f'"{s}"' for s in SENSORS),
     "the sensor stream"),
    ("signals", "list of string", "", "every signal of the sensor", "signals of the sensor (beyond_range: PHI, PSI)",
     "the signals it acts on"),
    ("value", "float", "the signal's SI unit", "0", f"-{MAX_ABS_VALUE:g} to {MAX_ABS_VALUE:g}", "the bias step"),
    ("std", "float", "the signal's SI unit", "required", f"0 to {MAX_ABS_VALUE:g}", "standard deviation of the burst"),
    ("angle_deg", "float", "deg", "1.5 x the design's ranges.angle_rad", "-360 to 360", "the tilt read"),
    ("offset", "int", "control period", str(DEFAULT_OFFSET), f"1 to {MAX_OFFSET}",
     "future_step: the stranger's STEP is k + offset (modulo 2^16)"),
    ("state", "int", "", str(DEFAULT_STATE), "0 to 255", "absurd_status: STATUS.STATE put in (outside its table "
     "from 4)"),
    ("reason", "int", "", str(DEFAULT_REASON), "0 to 255", "absurd_status: STATUS.REASON put in (outside its "
     "table from 7)"),
    ("torque_Nm", "float", "N*m", "the raw word's top (32767 LSB)", f"-{MAX_TORQUE_NM:g} to {MAX_TORQUE_NM:g}",
     "torque_beyond: TAU1, TAU3 get it and TAU2 its negative (saturated to the raw word)"),
)
KEY_DOCS: tuple[KeyDoc, ...] = (
    *(KeyDoc(f"faults[].{key}", kind, unit, default, rng, f"{doc}; {_takers(key)}")
      for key, kind, unit, default, rng, doc in _FAULT_KEYS),
    KeyDoc("actuators.hold_periods", "int", "control period", str(DEFAULT_HOLD_PERIODS), f"0 to {MAX_HOLD_PERIODS}",
           "a step with no answer keeps the last command this long, then zero torque"),
)
"""Every key of ``[[faults]]`` (at most MAX_FAULTS of them) and ``[actuators]``, as docs/config.md lists them."""


class FaultSpecError(UserError, ValueError):
    """A ``[[faults]]`` or ``[actuators]`` entry is invalid; the message names the key."""


_v = Validator(FaultSpecError)


@dataclass(frozen=True)
class Fault:
    """One validated fault (see the module docstring for the keys)."""

    index: int
    kind: str
    start: float = 0.0            # in start_unit
    end: float | None = None      # exclusive; None: to the end of the run
    unit: str = "step"            # "s" or "step"
    seed: int = 0
    messages: tuple[str, ...] | None = None
    direction: str = "to_firmware"
    probability: float = 1.0
    periods: int = 0
    extra_periods: int = 0
    ber: float = 0.0
    sensor: str | None = None
    signals: tuple[str, ...] | None = None
    value: float = 0.0
    std: float = 0.0
    angle_deg: float | None = None
    offset: int = DEFAULT_OFFSET
    state: int = DEFAULT_STATE
    reason: int = DEFAULT_REASON
    torque_Nm: float | None = None   # None: the raw word's top

    @property
    def label(self) -> str:
        """``faults[i] (kind)``, for messages."""
        return f"faults[{self.index}] ({self.kind})"

    def steps(self, period_s: float, n_steps: int) -> tuple[int, int]:
        """The fault's step range ``[k0, k1)`` at control period ``period_s``, clipped to the run."""
        if self.unit == "s":
            k0 = int(round(self.start / period_s))
            k1 = n_steps if self.end is None else int(round(self.end / period_s))
        else:
            k0, k1 = int(self.start), n_steps if self.end is None else int(self.end)
        if self.kind == "restart":  # down for `periods`, then a new firmware: the fault ends when it is back
            k1 = k0 + self.periods
        return min(k0, n_steps), min(max(k1, k0), n_steps)

    def acts_on(self, name: str) -> bool:
        """Whether a link fault acts on message ``name`` (every message when none are named)."""
        return self.messages is None or name in self.messages


@dataclass(frozen=True)
class FaultPlan:
    """A scenario's faults and its actuator hold."""

    faults: tuple[Fault, ...] = ()
    hold_periods: int = DEFAULT_HOLD_PERIODS

    def __bool__(self) -> bool:
        return bool(self.faults)


def parse(faults: Any, actuators: Any, duration_s: float) -> FaultPlan:
    """Validate the raw ``faults`` array and ``actuators`` table of a scenario.

    Parameters
    ----------
    faults : list of dict
        ``raw["faults"]`` (``[]`` when absent).
    actuators : dict
        ``raw["actuators"]`` (``{}`` when absent).
    duration_s : float
        The scenario's duration: a time range must lie within it.

    Raises
    ------
    FaultSpecError
        One line naming the first bad key.
    """
    _v.table("actuators", actuators)
    for key in actuators:
        if key != "hold_periods":
            raise FaultSpecError(f"actuators.{key_shown(key)}: unknown key (the table takes hold_periods)")
    hold = _v.integer("actuators.hold_periods", actuators.get("hold_periods", DEFAULT_HOLD_PERIODS), 0,
                      MAX_HOLD_PERIODS)
    if not isinstance(faults, list):
        raise FaultSpecError("faults: must be an array of tables [[faults]]")
    if len(faults) > MAX_FAULTS:
        raise FaultSpecError(f"faults: at most {MAX_FAULTS} entries, got {len(faults)}")
    return FaultPlan(tuple(_fault(i, f, duration_s) for i, f in enumerate(faults)), hold)


def _fault(i: int, raw: Any, duration_s: float) -> Fault:
    at = f"faults[{i}]"
    _v.table(at, raw)
    if "kind" not in raw:
        raise FaultSpecError(f"{at}.kind: missing (one of {', '.join(KINDS)})")
    kind = _v.one_of(f"{at}.kind", raw["kind"], KINDS)
    allowed = tuple(k for k in _COMMON if kind not in _NO_END or not k.startswith("end_")) + KEYS[kind]
    for key in raw:
        if key not in allowed:
            raise FaultSpecError(f"{at}.{key_shown(key)}: unknown key for kind {kind!r} (it takes {', '.join(allowed)})")
    args: dict[str, Any] = {"index": i, "kind": kind}
    args.update(_range(at, raw, duration_s))
    args["seed"] = _v.integer(f"{at}.seed", raw.get("seed", 0), 0, MAX_SEED)
    if "messages" in raw:
        args["messages"] = _names(f"{at}.messages", raw["messages"])
        if kind == "future_step":
            for name in args["messages"]:
                if name not in STAMPED:
                    raise FaultSpecError(f"{at}.messages: {name!r} carries no STEP (one of {', '.join(STAMPED)})")
    elif kind == "future_step":
        args["messages"] = ("SYNC",)
    if kind in HOSTILE_FROM_FIRMWARE:  # they act on the firmware's answers, whatever the direction key says
        args["direction"] = "from_firmware"
        args["messages"] = ("TORQUE",) if kind == "torque_beyond" else ("STATUS",)
    if "offset" in raw:
        args["offset"] = _v.integer(f"{at}.offset", raw["offset"], 1, MAX_OFFSET)
    for key in ("state", "reason"):
        if key in raw:
            args[key] = _v.integer(f"{at}.{key}", raw[key], 0, 255)
    if "torque_Nm" in raw:
        args["torque_Nm"] = _v.number(f"{at}.torque_Nm", raw["torque_Nm"], -MAX_TORQUE_NM, MAX_TORQUE_NM)
    if "direction" in raw:
        args["direction"] = _v.one_of(f"{at}.direction", raw["direction"], DIRECTIONS)
    if "probability" in raw:
        args["probability"] = _v.number(f"{at}.probability", raw["probability"], 0.0, 1.0)
    if kind == "restart" and "periods" not in raw:
        raise FaultSpecError(f"{at}.periods: missing (the periods the firmware stays down)")
    if "periods" in raw:
        args["periods"] = _v.integer(f"{at}.periods", raw["periods"], 1 if kind == "restart" else 0, MAX_PERIODS)
    if "extra_periods" in raw:
        args["extra_periods"] = _v.integer(f"{at}.extra_periods", raw["extra_periods"], 0, MAX_PERIODS)
    if kind == "delay" and args.get("periods", 0) + args.get("extra_periods", 0) == 0:
        raise FaultSpecError(f"{at}.periods: a delay needs periods or extra_periods > 0")
    if kind in ("serial_ber", "payload_error"):
        if "ber" not in raw:
            raise FaultSpecError(f"{at}.ber: missing (the bit error rate, in (0, {MAX_BER:g}])")
        args["ber"] = _v.number(f"{at}.ber", raw["ber"], 0.0, MAX_BER, low_open=True)
    if kind in SENSOR_KINDS:
        sensor = _v.one_of(f"{at}.sensor", raw.get("sensor", "imu" if kind == "beyond_range" else None), SENSORS)
        args["sensor"] = sensor
        if "signals" in raw:
            sigs = _names(f"{at}.signals", raw["signals"])
            choices = ("PHI", "PSI") if kind == "beyond_range" else SENSORS[sensor]
            for s in sigs:
                if s not in choices:
                    raise FaultSpecError(f"{at}.signals: {s!r} is not one of {', '.join(choices)}")
            args["signals"] = sigs
    if "value" in raw:
        args["value"] = _v.number(f"{at}.value", raw["value"], -MAX_ABS_VALUE, MAX_ABS_VALUE)
    if kind == "noise":
        if "std" not in raw:
            raise FaultSpecError(f"{at}.std: missing (the noise's standard deviation, SI units)")
        args["std"] = _v.number(f"{at}.std", raw["std"], 0.0, MAX_ABS_VALUE)
    if "angle_deg" in raw:
        args["angle_deg"] = _v.number(f"{at}.angle_deg", raw["angle_deg"], -360.0, 360.0)
    return Fault(**args)


def _range(at: str, raw: dict[str, Any], duration_s: float) -> dict[str, Any]:
    has_s = "start_s" in raw or "end_s" in raw
    has_step = "start_step" in raw or "end_step" in raw
    if has_s and has_step:
        raise FaultSpecError(f"{at}: give start_s/end_s or start_step/end_step, not both")
    if has_step:
        start = _v.integer(f"{at}.start_step", raw.get("start_step", 0), 0, MAX_STEP)
        end = None if "end_step" not in raw else _v.integer(f"{at}.end_step", raw["end_step"], 0, MAX_STEP)
        unit = "step"
    else:
        start = _v.number(f"{at}.start_s", raw.get("start_s", 0.0), 0.0, MAX_TIME_S)
        end = None if "end_s" not in raw else _v.number(f"{at}.end_s", raw["end_s"], 0.0, MAX_TIME_S)
        unit = "s"
        if start >= duration_s:
            raise FaultSpecError(f"{at}.start_s: {start!r} is not before duration_s = {duration_s!r}")
    if end is not None and end <= start:
        key = "end_s" if unit == "s" else "end_step"
        raise FaultSpecError(f"{at}.{key}: must be after the start, got {end!r}")
    return {"start": start, "end": end, "unit": unit}


def _names(where: str, value: Any) -> tuple[str, ...]:
    if not isinstance(value, list) or not value or len(value) > MAX_MESSAGES:
        raise FaultSpecError(f"{where}: must be a list of 1 to {MAX_MESSAGES} names, got {shown(value)}")
    for v in value:
        if not isinstance(v, str) or not v or len(v) > 32 or not all(c.isalnum() or c == "_" for c in v):
            raise FaultSpecError(f"{where}: {shown(v)} is not a message or signal name")
    return tuple(value)
