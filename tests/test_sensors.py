"""Sensor models: wire integers in the design's formats, DBC saturation, seeded noise, latency, encoders."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pipebot.designer.qformat import QFormat
from pipebot.designer.wire import by_name
from pipebot.hil.robot.sensors import (IMU_FORMATS, IMU_SIGNALS, EncoderSettings, Encoders, Imu, ImuSettings,
                         SensorSettings, Sensors, setpoint_raw)

T = 0.001


@pytest.fixture(scope="module")
def doc(paper_design):
    return paper_design.doc


def fmt(doc, name: str) -> QFormat:
    f = doc["fixed_point"]["formats"][name]
    return QFormat(f["word_bits"], f["frac_bits"])


def signal(doc, message: str, name: str):
    return {s.name: s for s in by_name(doc)[message].signals}[name]


class FakePlant:
    """What Sensors.sample reads from hil.robot.plant.Plant."""

    def __init__(self, state, radius=0.05):
        self.state = np.asarray(state, dtype=float)
        self.wheel_angles_rad = np.full(3, self.state[0] / radius)
        self.wheel_speeds_radps = np.full(3, self.state[1] / radius)


def imu(doc, seed=0, **kw) -> Imu:
    return Imu(doc, ImuSettings(**kw), np.random.default_rng(seed))


def encoders(doc, seed=0, **kw) -> Encoders:
    return Encoders(doc, EncoderSettings(**kw), T, np.random.default_rng(seed))


@settings(max_examples=200, deadline=None)
@given(st.floats(-0.8, 0.8), st.floats(-20, 20), st.floats(-0.8, 0.8), st.floats(-20, 20))
def test_ideal_imu_is_qformat_rounding(doc, phi, phidot, psi, psidot):
    """No noise, bias or latency: each raw word is QFormat.to_raw of the true value."""
    raw = imu(doc).sample([0.0, 0.0, phi, phidot, psi, psidot])
    expected = tuple(fmt(doc, f).to_raw(v) for f, v in zip(IMU_FORMATS, (phi, phidot, psi, psidot)))
    assert raw == expected


def test_ties_round_half_away_from_zero(doc):
    lsb = fmt(doc, "phi").lsb
    raw = imu(doc).sample([0, 0, 10.5 * lsb, 0, -10.5 * lsb, 0])
    assert (raw[0], raw[2]) == (11, -11)


def test_ideal_sensors_read_the_rounded_truth(doc):
    state = [0.3, 0.42, -0.1, 0.7, 0.2, -1.3]
    frame = Sensors(doc).sample(FakePlant(state))
    assert frame.imu == tuple(fmt(doc, f).to_raw(v) for f, v in zip(IMU_FORMATS, state[2:]))
    assert frame.omega == (fmt(doc, "omega").to_raw(0.42 / 0.05),) * 3


@pytest.mark.parametrize("big", [0.9, 5.0, math.inf])
def test_saturates_at_the_dbc_range_not_the_word(doc, big):
    """Rates and wheel speeds saturate at the design range (the DBC limit, inside the word); the angles'
    DBC range is their whole word, so |phi| = 0.9 rad (beyond the design range 0.8 rad, inside Q0.15's
    0.99997) reaches the firmware as it is (and faults it), and a larger one saturates at the word."""
    phi, rate = signal(doc, "IMU", "PHI"), signal(doc, "IMU", "PHIDOT")
    assert (phi.raw_min, phi.raw_max) == (fmt(doc, "phi").raw_min, fmt(doc, "phi").raw_max)
    assert rate.raw_max < fmt(doc, "phidot").raw_max
    hi = imu(doc).sample([0, 0, big, 30 * big, big, -30 * big])
    lo = imu(doc).sample([0, 0, -big, -30 * big, -big, 30 * big])
    a_hi = min(fmt(doc, "phi").to_raw(big), phi.raw_max) if big < math.inf else phi.raw_max
    a_lo = max(fmt(doc, "phi").to_raw(-big), phi.raw_min) if big < math.inf else phi.raw_min
    assert hi == (a_hi, rate.raw_max, a_hi, rate.raw_min)
    assert lo == (a_lo, rate.raw_min, a_lo, rate.raw_max)
    wheel = signal(doc, "WHEELS", "OMEGA1")
    assert encoders(doc).sample([0.0] * 3, [big * 100] * 3) == (wheel.raw_max,) * 3


def test_nan_is_refused(doc):
    with pytest.raises(ValueError, match="NaN"):
        imu(doc).sample([0, 0, math.nan, 0, 0, 0])


def test_setpoint_is_rounded_and_saturated_like_a_sensor(doc):
    f, sig = fmt(doc, "v_ref"), signal(doc, "SETPOINT", "V_REF")
    assert setpoint_raw(doc, 0.5) == 8192 == f.to_raw(0.5)
    assert setpoint_raw(doc, 0.1) == f.to_raw(0.1) == round(0.1 * 2 ** f.frac_bits)
    assert setpoint_raw(doc, 1.9) == sig.raw_max == int(1.5 / f.lsb)
    assert setpoint_raw(doc, -1.9) == sig.raw_min


def noisy_run(doc, seed, n=400, **imu_kw):
    s = Sensors(doc, SensorSettings(ImuSettings(**imu_kw), EncoderSettings(noise_std_radps=0.05), seed))
    return [s.sample(FakePlant([0.0, 0.2, 0.1, 0.0, -0.1, 0.0])) for _ in range(n)]


def test_seeded_noise_repeats_and_another_seed_differs(doc):
    noise = dict(noise_std=(1e-3, 1e-2, 1e-3, 1e-2))
    a, b, c = noisy_run(doc, 7, **noise), noisy_run(doc, 7, **noise), noisy_run(doc, 8, **noise)
    assert a == b
    assert [f.imu for f in a] != [f.imu for f in c]
    assert [f.omega for f in a] != [f.omega for f in c]


def test_imu_settings_do_not_change_the_encoder_noise(doc):
    a = noisy_run(doc, 3, noise_std=(1e-3, 1e-2, 1e-3, 1e-2))
    b = noisy_run(doc, 3)
    assert [f.omega for f in a] == [f.omega for f in b]
    assert [f.imu for f in a] != [f.imu for f in b]


def test_noise_and_bias_have_their_statistics(doc):
    std, bias = (2e-3, 0.05, 1e-3, 0.0), (1e-3, 0.0, -2e-3, 0.1)
    sensor = imu(doc, seed=11, noise_std=std, bias=bias)
    truth = np.array([0.1, 1.0, -0.2, 0.5])
    lsb = np.array([fmt(doc, f).lsb for f in IMU_FORMATS])
    err = np.array([sensor.sample([0, 0, *truth]) for _ in range(4000)]) * lsb - truth
    np.testing.assert_allclose(err.mean(axis=0), bias, atol=4 * max(std) / math.sqrt(4000) + lsb.max())
    np.testing.assert_allclose(err.std(axis=0)[:3], std[:3], rtol=0.06)
    assert err.std(axis=0)[3] < lsb[3]  # zero noise: only the rounding of a constant


@pytest.mark.parametrize("n", [0, 1, 3])
def test_latency_delays_by_exactly_n_periods(doc, n):
    states = [[0.0, 0.0, 0.01 * k, 0.1 * k, -0.01 * k, 0.0] for k in range(10)]
    ideal = [imu(doc).sample(s) for s in [states[0]] + states][1:]
    delayed_imu = imu(doc, latency_periods=n)
    got = [delayed_imu.sample(s) for s in states]
    assert got == [ideal[max(0, k - n)] for k in range(10)]
    enc, late = encoders(doc), encoders(doc, latency_periods=n)
    speeds = [[0.5 * k] * 3 for k in range(10)]
    ideal_w = [enc.sample([0.0] * 3, w) for w in speeds]
    assert [late.sample([0.0] * 3, w) for w in speeds] == [ideal_w[max(0, k - n)] for k in range(10)]


def test_encoder_speed_is_count_differences(doc):
    """C counts per rev at period T: speeds are multiples of 2 pi / (C T) and average to the truth."""
    cpr, omega = 4096, 7.3
    enc = encoders(doc, counts_per_rev=cpr)
    step = 2 * math.pi / (cpr * T)
    assert enc.speed_lsb_radps == pytest.approx(step)
    theta0, n = 0.123, 500
    raw = np.array([enc.sample([theta0 + omega * k * T] * 3, [omega] * 3) for k in range(n)])
    speeds = raw[:, 0] * fmt(doc, "omega").lsb
    multiples = np.round(speeds / step)
    assert set(multiples) <= {math.floor(omega / step), math.ceil(omega / step)}
    np.testing.assert_allclose(speeds, multiples * step, atol=fmt(doc, "omega").lsb / 2)
    # the counts telescope: the mean speed is the truth within one count over the run
    assert abs(multiples.sum() * step - omega * n) <= step * 1.0001
    assert speeds[0] > 0, "a robot moving at the start reads its speed at once"


def test_slow_wheel_reads_zero_between_counts(doc):
    cpr = 64
    enc = encoders(doc, counts_per_rev=cpr)
    omega = 0.25 * 2 * math.pi / (cpr * T)  # a quarter count per period
    raw = [enc.sample([omega * k * T] * 3, [omega] * 3)[0] for k in range(40)]
    assert raw.count(0) == 30 and len(set(raw)) == 2


@pytest.mark.parametrize("kw", [dict(counts_per_rev=-1), dict(counts_per_rev=1.5), dict(noise_std_radps=-1.0),
                                dict(latency_periods=-2)])
def test_bad_encoder_settings_raise(doc, kw):
    with pytest.raises(ValueError):
        encoders(doc, **kw)


def test_bad_imu_settings_raise(doc):
    with pytest.raises(ValueError):
        imu(doc, noise_std=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        imu(doc, noise_std=(0.0, -1.0, 0.0, 0.0))


def test_signal_order_is_the_imu_message(doc):
    assert tuple(s.name for s in by_name(doc)["IMU"].signals) == IMU_SIGNALS
