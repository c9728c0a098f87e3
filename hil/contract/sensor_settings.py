"""A scenario's ``[sensors]``: the errors of the IMU and the encoders, and the bounds the schema holds them to.

The sensor models that apply them are hil/robot/sensors.py's; the schema that reads them from a scenario file
is hil/contract/scenario_schema.py's.
"""
from __future__ import annotations

from dataclasses import dataclass, field

MAX_LATENCY_PERIODS = 1000
"""A delay FIFO holds at most this many periods: a second at 1 kHz, far past the firmware's watchdog and past any
loop the LQR could hold; 10^12 periods (8 TB of FIFO) ended in MemoryError."""
MAX_COUNTS_PER_REV = 2**24
"""Counts are float64: 2**24 counts/rev keep every count exact over 600 s at 40 rad/s (2**24 * 24,000 rad / 2 pi
< 2**53), and no real encoder has 16.7 million counts per revolution."""
MAX_SENSOR_ERROR = 1e3
"""|bias| and noise std at most, rad, rad/s: 50 times the widest design range (the wheel's 40 rad/s and the rates'
20 rad/s); beyond it every reading saturates anyway, and 1e308 overflows to inf and NaN."""


@dataclass(frozen=True)
class ImuSettings:
    """IMU errors, per channel ``[phi, phidot, psi, psidot]`` (rad, rad/s).

    Attributes
    ----------
    noise_std : tuple of 4 float
        Standard deviation of the Gaussian noise.
    bias : tuple of 4 float
        Constant offset added to the true value.
    latency_periods : int
        Whole control periods of delay.
    """

    noise_std: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    bias: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    latency_periods: int = 0


@dataclass(frozen=True)
class EncoderSettings:
    """Encoder errors, the same for the three wheels.

    Attributes
    ----------
    counts_per_rev : int
        Counts per wheel revolution; 0 reads the speed of eq. (16) exactly.
    noise_std_radps : float
        Gaussian noise on each measured speed, rad/s.
    bias_radps : float
        Offset of each measured speed, rad/s.
    latency_periods : int
        Whole control periods of delay.
    """

    counts_per_rev: int = 0
    noise_std_radps: float = 0.0
    bias_radps: float = 0.0
    latency_periods: int = 0


@dataclass(frozen=True)
class SensorSettings:
    """Both sensors and the seed of their noise generators."""

    imu: ImuSettings = field(default_factory=ImuSettings)
    encoders: EncoderSettings = field(default_factory=EncoderSettings)
    seed: int = 0
