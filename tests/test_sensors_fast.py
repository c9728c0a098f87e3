"""The plain-float sensors read what the numpy sensors (before issue 11) read, bit for bit.

The reference below is the numpy code hil/robot/sensors.py ran per period (one ``standard_normal`` draw per
period, array arithmetic); the sensors under test draw their noise in blocks and compute on Python floats.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipebot.hil.robot import sensors as sensors_mod
from pipebot.hil.robot.sensors import (NOISE_BLOCK_PERIODS, EncoderSettings, ImuSettings, SensorSettings, Sensors,
                               _Delay)


@pytest.fixture(scope="module")
def doc(paper_design):
    return paper_design.doc


class OldSensors:
    """The numpy sensors of before issue 11, sharing only the channels (their rounding) with the new ones."""

    def __init__(self, new: Sensors, settings: SensorSettings) -> None:
        imu_seed, enc_seed = np.random.SeedSequence(settings.seed).spawn(2)
        self.imu_rng, self.enc_rng = np.random.default_rng(imu_seed), np.random.default_rng(enc_seed)
        self.imu_ch, self.enc_ch = new.imu.channels, new.encoders.channels
        self.imu_std, self.imu_bias = np.asarray(settings.imu.noise_std), np.asarray(settings.imu.bias)
        e = settings.encoders
        self.cpr, self.std, self.bias, self.period = e.counts_per_rev, e.noise_std_radps, e.bias_radps, new.period_s
        self.imu_delay, self.enc_delay = _Delay(settings.imu.latency_periods), _Delay(e.latency_periods)
        self.prev = None

    def counts(self, angles):
        return np.floor(np.asarray(angles, dtype=float) * self.cpr / (2.0 * math.pi))

    def sample(self, state, angles, speeds):
        true = np.asarray(state, dtype=float)[2:6]
        noisy = true + self.imu_bias + self.imu_std * self.imu_rng.standard_normal(4)
        imu = self.imu_delay.push(tuple(c.to_raw(float(v)) for c, v in zip(self.imu_ch, noisy)))
        speeds = np.asarray(speeds, dtype=float)
        if self.cpr:
            now = self.counts(angles)
            if self.prev is None:
                self.prev = self.counts(np.asarray(angles, dtype=float) - speeds * self.period)
            speeds = (now - self.prev) * (2.0 * math.pi / (self.cpr * self.period))
            self.prev = now
        noisy = speeds + self.bias + self.std * self.enc_rng.standard_normal(3)
        return imu, self.enc_delay.push(tuple(c.to_raw(float(v)) for c, v in zip(self.enc_ch, noisy)))


@pytest.fixture(scope="module")
def seen():
    """Every float handed to Channel.to_raw, as ``float.hex``: the values before rounding must be equal too
    (a one-ulp difference flips a raw word only near a tie, which random inputs rarely hit)."""
    log: list[str] = []
    real = sensors_mod.Channel.to_raw

    def to_raw(self, value):
        log.append(float(value).hex())
        return real(self, value)
    patch = pytest.MonkeyPatch()
    patch.setattr(sensors_mod.Channel, "to_raw", to_raw)
    yield log
    patch.undo()


class Plantish:
    def __init__(self, state, radius):
        self.state = np.asarray(state, dtype=float)
        self.wheel_angles_rad = np.full(3, self.state[0] / radius)
        self.wheel_speeds_radps = np.full(3, self.state[1] / radius)


small = st.floats(-1e-3, 1e-3)
sensor_settings = st.builds(
    SensorSettings,
    imu=st.builds(ImuSettings, noise_std=st.tuples(*[st.sampled_from([0.0, 1e-4, 0.01, 0.3])] * 4),
                  bias=st.tuples(*[st.one_of(st.just(0.0), small)] * 4), latency_periods=st.integers(0, 3)),
    encoders=st.builds(EncoderSettings, counts_per_rev=st.sampled_from([0, 1, 64, 1024, 2**24]),
                       noise_std_radps=st.sampled_from([0.0, 0.05, 1.0]), bias_radps=st.one_of(st.just(0.0), small),
                       latency_periods=st.integers(0, 2)),
    seed=st.integers(0, 2**64 - 1))


@settings(max_examples=40, deadline=None)
@given(settings_=sensor_settings, x0=st.floats(-5, 5), v=st.floats(-2, 2), tilt=st.floats(-1.5, 1.5),
       steps=st.integers(1, 2 * NOISE_BLOCK_PERIODS + 3))
def test_plain_float_sensors_read_what_the_numpy_sensors_read(doc, seen, settings_, x0, v, tilt, steps):
    """Over more than two noise blocks, with noise, bias, latency, counting encoders and out-of-range values."""
    new = Sensors(doc, settings_)
    old = OldSensors(new, settings_)
    for k in range(steps):
        t = k * new.period_s
        state = [x0 + v * t, v, tilt * math.cos(7 * t), 30 * math.sin(t), -tilt, 25 * tilt]
        plant = Plantish(state, 0.05)
        seen.clear()
        want = old.sample(plant.state, plant.wheel_angles_rad, plant.wheel_speeds_radps)
        old_values = list(seen)
        seen.clear()
        frame = new.sample(plant)
        assert seen == old_values and len(seen) == 7
        assert (frame.imu, frame.omega) == want


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**64 - 1), width=st.sampled_from([3, 4]), periods=st.integers(1, 700))
def test_one_block_of_draws_is_the_stream_of_one_draw_per_period(seed, width, periods):
    """What the block drawing rests on: numpy fills an array from the stream value after value."""
    per_period = np.random.default_rng(seed)
    one = [per_period.standard_normal(width) for _ in range(periods)]
    block = np.random.default_rng(seed).standard_normal(width * periods)
    assert np.concatenate(one).tobytes() == block.tobytes()


def test_sample_raw_is_sample(doc):
    s = SensorSettings(ImuSettings(noise_std=(0.01, 0.02, 0.03, 0.04)), EncoderSettings(counts_per_rev=512), seed=5)
    a, b = Sensors(doc, s), Sensors(doc, s)
    for k in range(300):
        p = Plantish([0.001 * k, 0.5, 0.1, -0.2, 0.3, -0.4], 0.05)
        f = a.sample(p)
        assert (f.imu, f.omega) == b.sample_raw(p)


@settings(max_examples=300, deadline=None)
@given(value=st.one_of(st.floats(allow_nan=False), st.integers(-2**70, 2**70),
                       st.sampled_from([0.5, -0.5, 0.0, -0.0, math.inf, -math.inf])),
       lsbs=st.floats(-3e5, 3e5), which=st.sampled_from(["phi", "phidot", "psi", "psidot"]))
def test_channel_rounding_is_qformat_rounding_then_the_dbc_clamp(doc, value, lsbs, which):
    """Channel.to_raw inlines QFormat.to_raw: the old composition (clip, QFormat.to_raw, clamp) gives the same."""
    ch = Sensors(doc).imu.channels[["phi", "phidot", "psi", "psidot"].index(which)]
    for v in (value, lsbs * ch.fmt.lsb, (math.floor(lsbs) + 0.5) * ch.fmt.lsb):
        bound = (max(abs(ch.signal.raw_min), abs(ch.signal.raw_max)) + 1) * ch.fmt.lsb
        want = max(ch.signal.raw_min, min(ch.signal.raw_max, ch.fmt.to_raw(min(bound, max(-bound, v)))))
        assert ch.to_raw(v) == want
