"""What the batched engine's C loop reads: per design, per robot, per block of steps.

Each value is made here exactly as the single run makes it (hil/runners/rig.py
``rig``, hil/robot/sensors.py ``Sensors``), so the C loop starts from the same
numbers:

- the design: the period ``1.0 / rate_hz``, the TORQUE scale read from the
  DBC (``Wire.scale``), each sensor channel's quantization (``Channel.of``);
- per robot: ``scenario.params(params_from_design(doc))`` (a ``[plant]``
  override included) as the plant model's constants (hil/robot/plant_c.py),
  ``scenario.initial_state()``, the sensor settings with the checks of
  ``Imu``/``Encoders``, the step count, the actuators' hold, and the
  set-point as segments ``(first step, raw V_REF)``;
- per block: the noise, drawn from generators spawned exactly as
  ``Sensors`` spawns them (``SeedSequence(seed).spawn(2)``, IMU first), one
  ``standard_normal`` array per robot and block, which is the same stream as
  one call per step (numpy fills an array in order).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from pipebot.common.errors import UserError
from pipebot.designer.model import RobotParams
from pipebot.hil.batch.clib import CFG_DTYPE, CHANNELS, Chan
from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.robot.plant_c import plant_params
from pipebot.hil.robot.scenario import Scenario, ScenarioError
from pipebot.hil.robot.sensors import (IMU_FORMATS, IMU_SIGNALS, MAX_COUNTS_PER_REV, MAX_LATENCY_PERIODS, WHEEL_SIGNALS,
                               Channel)

SETPOINT_EPS_S = 1e-9
"""``Scenario.setpoint`` looks a step up at ``t + 1e-9`` (a step at t_s = k T is taken at step k)."""


class BatchInputError(UserError, ValueError):
    """A scenario the batched engine cannot run: one line naming it."""


@dataclass(frozen=True)
class DesignConstants:
    """What is the same for every robot of one design."""

    period_s: float
    tau_lsb: float
    channels: tuple[Channel, ...]  # PHI, PHIDOT, PSI, PSIDOT, OMEGA1, OMEGA2, OMEGA3
    setpoint: Channel

    def c_channels(self) -> Any:
        """The channels as the C array ``pb_batch_chan_t[7]``."""
        out = (Chan * CHANNELS)()
        for c, ch in zip(out, self.channels):
            c.scale = float(1 << ch.fmt.frac_bits)  # QFormat.to_raw multiplies by the int 1 << frac: exact
            c.bound = (max(abs(ch.signal.raw_min), abs(ch.signal.raw_max)) + 1) * ch.fmt.lsb  # Channel.to_raw
            c.fmt_min, c.fmt_max = ch.fmt.raw_min, ch.fmt.raw_max
            c.sig_min, c.sig_max = ch.signal.raw_min, ch.signal.raw_max
        return out


def design_constants(doc: dict[str, Any], wire: Wire) -> DesignConstants:
    """The period, torque scale and channels of a design, as ``rig`` and ``Sensors`` make them."""
    imu = [Channel.of(doc, "IMU", s, f) for s, f in zip(IMU_SIGNALS, IMU_FORMATS)]
    wheels = [Channel.of(doc, "WHEELS", s, "omega") for s in WHEEL_SIGNALS]
    return DesignConstants(1.0 / float(doc["sampled"]["rate_hz"]), wire.scale("TORQUE", "TAU1"),
                           tuple(imu + wheels), Channel.of(doc, "SETPOINT", "V_REF", "v_ref"))


def first_step_at(t_s: float, period_s: float) -> int:
    """The first step k whose ``Scenario.setpoint(k * T)`` sees a profile step at ``t_s``.

    ``setpoint`` takes the step at ``t_s`` once ``t_s <= k * T + 1e-9`` (floats, as
    it computes them); that test only turns true as k grows.
    """
    k = max(0, math.floor((t_s - SETPOINT_EPS_S) / period_s) - 1)
    while k * period_s + SETPOINT_EPS_S < t_s:
        k += 1
    while k > 0 and (k - 1) * period_s + SETPOINT_EPS_S >= t_s:
        k -= 1
    return k


def setpoint_segments(scenario: Scenario, period_s: float, n_steps: int, channel: Channel) -> list[tuple[int, int]]:
    """``(first step, raw V_REF)`` of each profile step the run reaches, in order.

    At step k the raw set-point is that of the last segment starting at or
    before k: ``channel.to_raw(scenario.setpoint(k * T))``, the single run's
    ``setpoint_raw``. Profile steps closer than a period share a step; the
    later wins, as in ``setpoint``.
    """
    out: list[tuple[int, int]] = []
    for t, v in scenario.profile:
        k = first_step_at(t, period_s)
        if k >= n_steps:
            break  # times increase: the rest come later still
        raw = channel.to_raw(float(v))
        if out and out[-1][0] == k:
            out[-1] = (k, raw)
        else:
            out.append((k, raw))
    return out


def v_ref_column(scenario: Scenario, t_s: np.ndarray) -> np.ndarray:
    """``scenario.setpoint(t)`` of every recorded ``t`` (the recorder's ``v_ref_mps``), vectorized.

    ``searchsorted(..., side="right")`` is ``bisect_right`` on the same floats.
    """
    times = np.array([t for t, _ in scenario.profile], dtype=float)
    values = np.array([v for _, v in scenario.profile], dtype=float)
    k = np.searchsorted(times, t_s + SETPOINT_EPS_S, side="right") - 1
    return values[np.maximum(k, 0)]


@dataclass
class RobotInputs:
    """The per-robot arrays of one batch (``pb_batch_robot_cfg_t`` and what they point into)."""

    cfg: np.ndarray                 # CFG_DTYPE, one per robot
    params: np.ndarray              # (N, len(PLANT_PARAMS)) float64
    robot_params: list[RobotParams]
    seg_step: np.ndarray            # uint32
    seg_raw: np.ndarray             # int32
    imu_fifo_words: int
    enc_fifo_words: int
    imu_rngs: list[tuple[int, np.random.Generator]]  # (robot, generator) per IMU noise row
    enc_rngs: list[tuple[int, np.random.Generator]]

    @property
    def n_steps(self) -> np.ndarray:
        """Steps each robot runs (``scenario.periods``), uint32."""
        return self.cfg["n_steps"]


def _sensor_settings(sc: Scenario) -> tuple[tuple[float, ...], tuple[float, ...], int, int, float, float, int]:
    """The checks of ``Imu`` and ``Encoders`` (plain floats: this runs once per robot), one line naming the scenario."""
    imu, enc = sc.sensors.imu, sc.sensors.encoders

    def bad(what: str) -> BatchInputError:
        return BatchInputError(f"{sc.name}: sensors.{what}")
    try:
        std, bias = tuple(float(v) for v in imu.noise_std), tuple(float(v) for v in imu.bias)
    except (TypeError, ValueError):
        raise bad(f"imu.noise_std and imu.bias must be 4 numbers each, got {imu.noise_std!r}, {imu.bias!r}") from None
    if len(std) != 4 or not all(math.isfinite(v) and v >= 0 for v in std):
        raise bad(f"imu.noise_std must be 4 finite numbers >= 0, got {imu.noise_std!r}")
    if len(bias) != 4 or not all(math.isfinite(v) for v in bias):
        raise bad(f"imu.bias must be 4 finite numbers, got {imu.bias!r}")
    for what, n in (("imu.latency_periods", imu.latency_periods), ("encoders.latency_periods", enc.latency_periods)):
        if int(n) != n or not 0 <= n <= MAX_LATENCY_PERIODS:
            raise bad(f"{what} must be an integer from 0 to {MAX_LATENCY_PERIODS}, got {n!r}")
    if int(enc.counts_per_rev) != enc.counts_per_rev or not 0 <= enc.counts_per_rev <= MAX_COUNTS_PER_REV:
        raise bad(f"encoders.counts_per_rev must be an integer from 0 to {MAX_COUNTS_PER_REV}, "
                  f"got {enc.counts_per_rev!r}")
    if not (math.isfinite(enc.noise_std_radps) and enc.noise_std_radps >= 0):
        raise bad(f"encoders.noise_std_radps must be >= 0, got {enc.noise_std_radps!r}")
    if not math.isfinite(enc.bias_radps):
        raise bad(f"encoders.bias_radps must be finite, got {enc.bias_radps!r}")
    return (std, bias, int(imu.latency_periods), int(enc.latency_periods), float(enc.noise_std_radps),
            float(enc.bias_radps), int(enc.counts_per_rev))


def robot_inputs(base: RobotParams, scenarios: Sequence[Scenario], const: DesignConstants) -> RobotInputs:
    """The C loop's per-robot inputs for ``scenarios`` (one robot each, in order).

    ``base`` is ``params_from_design(doc)``; each robot's are ``scenario.params(base)``.

    Raises
    ------
    BatchInputError
        A scenario with ``[[faults]]`` (the batched engine has no fault layer: run
        it with ``pipebot hil``), bad sensor settings, or a duration the run cannot take.
    """
    ts = const.period_s
    cols: dict[str, list[Any]] = {name: [] for name in CFG_DTYPE.names}
    params: list[Any] = []
    robot_params: list[RobotParams] = []
    seg_step: list[int] = []
    seg_raw: list[int] = []
    imu_rngs: list[tuple[int, np.random.Generator]] = []
    enc_rngs: list[tuple[int, np.random.Generator]] = []
    imu_words = enc_words = 0
    for i, sc in enumerate(scenarios):
        if sc.faults:
            raise BatchInputError(f"{sc.name}: a scenario with [[faults]] cannot run in the batched engine "
                                  "(it has no fault layer); run it alone with `pipebot hil`")
        std, bias, imu_lat, enc_lat, enc_std, enc_bias, cpr = _sensor_settings(sc)
        p = sc.params(base)
        try:
            n_steps = sc.periods(ts)
        except ScenarioError as exc:
            raise BatchInputError(f"{sc.name}: {exc}") from None
        segments = setpoint_segments(sc, ts, n_steps, const.setpoint)
        imu_row = enc_row = -1
        # Noise is drawn only where some std is > 0 (pb_sil_batch_sensors.c shows why a zero std needs no draw); the
        # two generators are independent, so skipping one does not shift the other.
        if any(v > 0 for v in std) or enc_std > 0:
            imu_seed, enc_seed = np.random.SeedSequence(sc.sensors.seed).spawn(2)  # as Sensors.__init__
            if any(v > 0 for v in std):
                imu_row = len(imu_rngs)
                imu_rngs.append((i, np.random.default_rng(imu_seed)))
            if enc_std > 0:
                enc_row = len(enc_rngs)
                enc_rngs.append((i, np.random.default_rng(enc_seed)))
        for name, value in (
                ("y0", sc.initial_state()), ("wheel_radius_m", p.wheel_radius_m), ("imu_bias", bias),
                ("imu_std", std), ("enc_bias", enc_bias), ("enc_std", enc_std), ("enc_cpr", float(cpr)),
                ("enc_lsb_radps", 2.0 * math.pi / (cpr * ts) if cpr else 0.0),  # Encoders.speed_lsb_radps
                ("imu_noise_row", imu_row), ("enc_noise_row", enc_row), ("imu_latency", imu_lat),
                ("enc_latency", enc_lat), ("imu_fifo_off", imu_words), ("enc_fifo_off", enc_words),
                ("n_steps", n_steps), ("hold_periods", sc.faults.hold_periods), ("seg_off", len(seg_step)),
                ("seg_n", len(segments))):
            cols[name].append(value)
        imu_words += 4 * imu_lat
        enc_words += 3 * enc_lat
        seg_step.extend(k for k, _ in segments)
        seg_raw.extend(r for _, r in segments)
        params.append(plant_params(p))
        robot_params.append(p)
    cfg = np.zeros(len(scenarios), dtype=CFG_DTYPE)
    for name, values in cols.items():
        cfg[name] = values
    return RobotInputs(cfg, np.ascontiguousarray(np.array(params, dtype=np.float64).reshape(len(scenarios), -1)),
                       robot_params, np.array(seg_step, dtype=np.uint32), np.array(seg_raw, dtype=np.int32),
                       imu_words, enc_words, imu_rngs, enc_rngs)


def draw_noise(rngs: list[tuple[int, np.random.Generator]], out: np.ndarray, n_steps: np.ndarray,
               k0: int, k1: int) -> None:
    """Fill ``out[row, :m]`` with the standard normal draws of steps ``k0 .. k0 + m - 1`` of each row's robot.

    ``m`` is the steps of ``[k0, k1)`` that robot runs; a robot past its end
    draws nothing (its generator is not needed again).
    """
    for row, (robot, rng) in enumerate(rngs):
        m = min(k1, int(n_steps[robot])) - k0
        if m > 0:
            rng.standard_normal(out=out[row, :m])
