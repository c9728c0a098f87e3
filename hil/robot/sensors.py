"""Sensor models: the IMU and the three wheel encoders, producing wire integers.

Each sensor measures the plant (:class:`pipebot.hil.robot.plant.Plant`) once per control
period and returns the RAW integers the firmware receives, in the design's
fixed-point formats (``design.json`` ``fixed_point.formats[...]``) and limited
to the signal's range in the wire schema (``designer.wire.by_name(doc)``, the
same ``raw_min``/``raw_max`` the DBC and the firmware's codec use).

Per channel, in this order:

1. the true value (IMU: ``phi, phidot, psi, psidot``; encoders: see below);
2. ``+ bias + std * n`` with ``n`` standard normal from the sensor's own
   seeded ``numpy`` generator (drawn every period, whatever the std, so the
   noise of one channel does not depend on the settings of another);
3. quantization: ``QFormat.to_raw`` (round to nearest, half away from zero),
   then clamp to ``[raw_min, raw_max]`` of the signal;
4. latency: a FIFO of ``latency_periods`` words; the output at period ``k``
   is the measurement of period ``k - N``. Before N measurements exist the
   FIFO holds copies of the first one (the sensor reads its initial value).

Encoders: wheel ``i`` has turned ``theta_i = x / R`` (eq. (16) integrated).
With ``counts_per_rev = C > 0`` the encoder counts ``n = floor(theta C / 2 pi)``
and the speed is the count difference over the period,
``omega = (n_k - n_{k-1}) 2 pi / (C T)``: speeds below one count per period
read zero and every speed is a multiple of ``2 pi / (C T)``. The first period
differences against the angle one period earlier at the true speed, so a
robot that starts moving reads its speed at once. ``C = 0`` is an ideal
encoder that reads the speed of eq. (16) exactly.

With every noise, bias and latency zero (the default) and ``C = 0``, each raw
value is exactly the rounded true value.

The per-period work runs on plain Python floats, not numpy arrays (a sil step
is a few microseconds; numpy's per-call overhead was a quarter of it): the
same IEEE operations in the same order, so the same bits. The noise is drawn
from each sensor's generator in blocks of :data:`NOISE_BLOCK_PERIODS` periods:
numpy's ``Generator.standard_normal`` fills an array one value after the
other from the same stream, so a block gives the numbers that one draw per
period gives (tests/test_sensors_fast.py holds both equal).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from pipebot.common.errors import UserError
from pipebot.designer.qformat import QFormat
from pipebot.designer.wire import Signal, by_name
# the settings and their bounds are the scenario schema's (a scenario's [sensors]); used and re-exported here
from pipebot.hil.contract.sensor_settings import (MAX_COUNTS_PER_REV, MAX_LATENCY_PERIODS, EncoderSettings,
                                                  ImuSettings, SensorSettings)

IMU_SIGNALS = ("PHI", "PHIDOT", "PSI", "PSIDOT")
"""IMU message signals, in the order of the raw tuple: ``x_s`` of Section 4."""
IMU_FORMATS = ("phi", "phidot", "psi", "psidot")
WHEEL_SIGNALS = ("OMEGA1", "OMEGA2", "OMEGA3")

NOISE_BLOCK_PERIODS = 256
"""Periods of noise drawn from a sensor's generator at once (the stream is the same as one draw per period)."""


class PlantDiverged(UserError, ValueError):
    """The simulated robot's state is no longer finite, so it has no reading to send."""


@dataclass(frozen=True)
class Channel:
    """A value's way onto the wire: its format and its signal in the schema."""

    fmt: QFormat
    signal: Signal

    def __post_init__(self) -> None:
        # to_raw's constants, derived once: it runs 8 times a period
        object.__setattr__(self, "_bound", (max(abs(self.signal.raw_min), abs(self.signal.raw_max)) + 1) * self.fmt.lsb)
        object.__setattr__(self, "_scale", 1 << self.fmt.frac_bits)  # an int, as QFormat.to_raw multiplies by
        clamps = (self.fmt.raw_min, self.fmt.raw_max, self.signal.raw_min, self.signal.raw_max)
        if clamps[0] <= clamps[2] <= clamps[3] <= clamps[1]:  # the signal's range inside the word: one clamp does both
            clamps = (clamps[2], clamps[3], clamps[2], clamps[3])
        object.__setattr__(self, "_clamps", clamps)

    @classmethod
    def of(cls, doc: dict[str, Any], message: str, signal: str, fmt_name: str) -> "Channel":
        """The channel of ``message.signal`` in format ``fmt_name`` of a design."""
        f = doc["fixed_point"]["formats"][fmt_name]
        fmt = QFormat(int(f["word_bits"]), int(f["frac_bits"]))
        sig = {s.name: s for s in by_name(doc)[message].signals}[signal]
        if sig.scale != fmt.lsb:
            raise ValueError(f"{message}.{signal}: DBC scale {sig.scale!r} is not the LSB of {fmt.name}")
        return cls(fmt, sig)

    def to_raw(self, value: float) -> int:
        """Round like ``QFormat.to_raw`` and clamp to the signal's DBC range.

        Infinite values saturate; NaN raises ``ValueError`` (a diverged plant
        has no reading).
        """
        if value != value:  # NaN
            raise ValueError(f"{self.signal.name}: cannot encode NaN")
        # Clip far outside the range first so huge values do not overflow.
        # min(bound, max(-bound, value)), spelled out (the same choice on ties: it runs 7 times a period)
        bound = self._bound  # type: ignore[attr-defined]
        value = value if value > -bound else -bound
        value = value if value < bound else bound
        # QFormat.to_raw inline (the same operations): round half away from zero, saturate to the word
        raw = math.floor(abs(value) * self._scale + 0.5)  # type: ignore[attr-defined]
        raw = raw if value >= 0 else -raw
        w_lo, w_hi, s_lo, s_hi = self._clamps  # type: ignore[attr-defined]
        raw = w_hi if raw > w_hi else (w_lo if raw < w_lo else raw)  # the word
        return s_hi if raw > s_hi else (s_lo if raw < s_lo else raw)  # the DBC range


class _Delay:
    """A FIFO of ``n`` periods, filled with the first value it is given."""

    def __init__(self, n: int) -> None:
        if int(n) != n or not 0 <= n <= MAX_LATENCY_PERIODS:
            raise ValueError(f"latency_periods must be an integer from 0 to {MAX_LATENCY_PERIODS}, got {n!r}")
        self.n = int(n)
        self._fifo: deque[tuple[int, ...]] = deque()

    def push(self, value: tuple[int, ...]) -> tuple[int, ...]:
        if not self.n:
            return value
        if not self._fifo:
            self._fifo.extend([value] * self.n)
        self._fifo.append(value)
        return self._fifo.popleft()


class Imu:
    """Attitude and rates: raw ``(PHI, PHIDOT, PSI, PSIDOT)`` per period.

    Parameters
    ----------
    doc : dict
        ``design.json`` as a dict.
    settings : ImuSettings
    rng : numpy.random.Generator
    """

    def __init__(self, doc: dict[str, Any], settings: ImuSettings, rng: np.random.Generator) -> None:
        self.channels = [Channel.of(doc, "IMU", s, f) for s, f in zip(IMU_SIGNALS, IMU_FORMATS)]
        self.std = _floats(settings.noise_std, 4, "imu.noise_std")
        self.bias = _floats(settings.bias, 4, "imu.bias")
        if np.any(self.std < 0):
            raise ValueError("imu.noise_std must be >= 0")
        self.rng = rng
        self._delay = _Delay(settings.latency_periods)
        self._noise = _Noise(rng, 4)
        self._terms = list(zip(self.channels, self.bias.tolist(), self.std.tolist()))

    def sample(self, state: Sequence[float]) -> tuple[int, int, int, int]:
        """Measure the plant state ``[x, v, phi, phidot, psi, psidot]``."""
        n = self._noise.next()
        (c0, b0, s0), (c1, b1, s1), (c2, b2, s2), (c3, b3, s3) = self._terms
        # true + bias + std * n, channel by channel (numpy's order: (true + bias) + (std * n))
        raw = (c0.to_raw(float(state[2]) + b0 + s0 * n[0]), c1.to_raw(float(state[3]) + b1 + s1 * n[1]),
               c2.to_raw(float(state[4]) + b2 + s2 * n[2]), c3.to_raw(float(state[5]) + b3 + s3 * n[3]))
        return self._delay.push(raw)  # type: ignore[return-value]


class Encoders:
    """Three wheel encoders: raw ``(OMEGA1, OMEGA2, OMEGA3)`` per period.

    Parameters
    ----------
    doc : dict
        ``design.json`` as a dict.
    settings : EncoderSettings
    period_s : float
        Control period T, the time between two count readings.
    rng : numpy.random.Generator
    """

    def __init__(self, doc: dict[str, Any], settings: EncoderSettings, period_s: float,
                 rng: np.random.Generator) -> None:
        self.channels = [Channel.of(doc, "WHEELS", s, "omega") for s in WHEEL_SIGNALS]
        if int(settings.counts_per_rev) != settings.counts_per_rev or \
                not 0 <= settings.counts_per_rev <= MAX_COUNTS_PER_REV:
            raise ValueError(f"encoders.counts_per_rev must be an integer from 0 to {MAX_COUNTS_PER_REV}, "
                             f"got {settings.counts_per_rev!r}")
        if settings.noise_std_radps < 0:
            raise ValueError("encoders.noise_std_radps must be >= 0")
        self.cpr = int(settings.counts_per_rev)
        self.std = float(settings.noise_std_radps)
        self.bias = float(settings.bias_radps)
        self.period_s = float(period_s)
        self.rng = rng
        self._delay = _Delay(settings.latency_periods)
        self._prev: list[float] | None = None
        self._noise = _Noise(rng, 3)

    @property
    def speed_lsb_radps(self) -> float:
        """Speed of one count per period, ``2 pi / (C T)``; 0 for an ideal encoder."""
        return 2.0 * math.pi / (self.cpr * self.period_s) if self.cpr else 0.0

    def counts(self, angles_rad: Sequence[float]) -> np.ndarray:
        """Encoder counts of the wheel angles, ``floor(theta C / 2 pi)``."""
        return np.floor(np.asarray(angles_rad, dtype=float) * self.cpr / (2.0 * math.pi))

    def sample(self, angles_rad: Sequence[float], speeds_radps: Sequence[float]) -> tuple[int, int, int]:
        """Measure the wheels from their angles and (for ``C = 0``) true speeds."""
        speeds = [float(v) for v in speeds_radps]
        if self.cpr:
            cpr, two_pi = self.cpr, 2.0 * math.pi
            # counts(): floor(theta C / 2 pi), on floats as numpy computed it
            now = [_floor(float(a) * cpr / two_pi) for a in angles_rad]
            if self._prev is None:
                period = self.period_s
                self._prev = [_floor((float(a) - w * period) * cpr / two_pi) for a, w in zip(angles_rad, speeds)]
            lsb = self.speed_lsb_radps
            speeds = [(a - b) * lsb for a, b in zip(now, self._prev)]
            self._prev = now
        n = self._noise.next()
        bias, std = self.bias, self.std
        c0, c1, c2 = self.channels
        raw = (c0.to_raw(speeds[0] + bias + std * n[0]), c1.to_raw(speeds[1] + bias + std * n[1]),
               c2.to_raw(speeds[2] + bias + std * n[2]))
        return self._delay.push(raw)  # type: ignore[return-value]


@dataclass(frozen=True)
class SensorFrame:
    """One period's raw readings, as the IMU and WHEELS messages carry them."""

    imu: tuple[int, int, int, int]
    omega: tuple[int, int, int]


class Sensors:
    """The IMU and the encoders of one robot, with independent seeded noise.

    The two generators are spawned from ``numpy.random.SeedSequence(seed)``:
    the same seed repeats a run exactly, another seed gives other noise.

    Parameters
    ----------
    doc : dict
        ``design.json`` as a dict (formats, wire schema, control rate).
    settings : SensorSettings, optional
        Ideal sensors by default.
    """

    def __init__(self, doc: dict[str, Any], settings: SensorSettings | None = None) -> None:
        settings = settings or SensorSettings()
        imu_seed, enc_seed = np.random.SeedSequence(settings.seed).spawn(2)
        self.period_s = 1.0 / float(doc["sampled"]["rate_hz"])
        self.imu = Imu(doc, settings.imu, np.random.default_rng(imu_seed))
        self.encoders = Encoders(doc, settings.encoders, self.period_s, np.random.default_rng(enc_seed))

    def sample(self, plant: Any) -> SensorFrame:
        """Read a :class:`pipebot.hil.robot.plant.Plant` (``state``, ``wheel_angles_rad``, ``wheel_speeds_radps``).

        Raises
        ------
        PlantDiverged
            When a value the sensors read is inf or NaN: one line naming it, the simulated time and the flow.
        """
        imu, omega = self.sample_raw(plant)
        return SensorFrame(imu, omega)

    def sample_raw(self, plant: Any) -> tuple[tuple[int, int, int, int], tuple[int, int, int]]:
        """:meth:`sample` as the tuple ``(imu, omega)``, for the lockstep loop (no frame object per period)."""
        state, angles, speeds = _plain(plant.state), _plain(plant.wheel_angles_rad), _plain(plant.wheel_speeds_radps)
        # one sum per period on the hot path: it is finite unless some value is inf or NaN (or near 1e308)
        if not math.isfinite(sum(state) + sum(speeds) + sum(angles)):
            _diverged(plant, state, angles, speeds)
        return self.imu.sample(state), self.encoders.sample(angles, speeds)


class _Noise:
    """A sensor's standard normal draws, ``width`` per period, taken from its generator in blocks."""

    def __init__(self, rng: np.random.Generator, width: int) -> None:
        self.rng, self.width = rng, width
        self._block: list[float] = []
        self._at = 0

    def next(self) -> list[float]:
        """The ``width`` draws of this period (what ``rng.standard_normal(width)`` would give now)."""
        if self._at >= len(self._block):
            self._block = self.rng.standard_normal(self.width * NOISE_BLOCK_PERIODS).tolist()
            self._at = 0
        at = self._at
        self._at = at + self.width
        return self._block[at:at + self.width]


def _floor(x: float) -> float:
    """``numpy.floor`` of one float (inf and NaN stay as they are)."""
    return float(math.floor(x)) if math.isfinite(x) else x


def _plain(values: Any) -> list[float]:
    """Python floats of a numpy array (exact) or of any sequence of numbers."""
    return values.tolist() if isinstance(values, np.ndarray) else [float(v) for v in values]


def _diverged(plant: Any, state: np.ndarray, angles: Any, speeds: Any) -> None:
    """Raise :class:`PlantDiverged` naming the first value that is not finite (none: return)."""
    named = [(f"wheel speed {s.lower()}", v) for s, v in zip(WHEEL_SIGNALS, speeds)]
    named += [(f"state {n}", v) for n, v in zip(("x", "v", "phi", "phidot", "psi", "psidot"), state)]
    named += [(f"wheel angle theta{i + 1}", v) for i, v in enumerate(angles)]
    bad = [(n, v) for n, v in named if not math.isfinite(float(v))]
    if not bad:
        return
    what, value = bad[0]
    flow = getattr(getattr(plant, "params", None), "flow_velocity_mps", None)
    cause = f"the flow velocity {flow:g} m/s makes" if flow else "the simulated robot diverged:"
    raise PlantDiverged(f"{cause} {what} {float(value)!r} at t = {getattr(plant, 't_s', float('nan')):.4f} s: "
                        "the plant has no reading to send; check the scenario's flow_velocity_mps and [initial]")


def setpoint_raw(doc: dict[str, Any], v_mps: float) -> int:
    """The raw ``SETPOINT.V_REF`` of a velocity in m/s (rounded and clamped like a sensor)."""
    return Channel.of(doc, "SETPOINT", "V_REF", "v_ref").to_raw(float(v_mps))


def _floats(values: Sequence[float], n: int, what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be {n} finite numbers, got {values!r}")
    return arr
