"""The discretized wheel PID (float reference): coefficients and behaviour."""
from __future__ import annotations

import numpy as np
import pytest

from pipebot.designer import config
from pipebot.designer.controller import FloatControllerState, step
from pipebot.designer.pid import discretize

ZERO_K = np.zeros((3, 4))
R = 0.05


def cfg_with(**pid):
    cfg = config.load(preset="paper")
    raw = {s: dict(v) for s, v in cfg.values.items()}
    raw["pid"].update(pid)
    return config.validate(raw, "test")


def run(c, speeds, refs, limit=15.0):
    s = FloatControllerState()
    return [step(ZERO_K, c, R, limit, s, np.zeros(4), np.full(3, w), v)[0] for w, v in zip(speeds, refs)], s


def test_coefficients_follow_their_formulas_with_explicit_sample_time():
    c = discretize(cfg_with(), rate_hz=250.0)
    ts, tf = 1 / 250.0, 1 / 100.0
    assert c.ts == ts
    assert c.ki_ts == pytest.approx(322.4160 * ts)
    assert c.d_pole == pytest.approx(tf / (tf + ts))
    assert c.d_gain == pytest.approx(0.0072 / (tf + ts))


def test_pure_p_controller_gives_kp_times_error():
    c = discretize(cfg_with(ki=0.0, kd=0.0))
    out, _ = run(c, [0.0], [0.4])
    assert out[0] == pytest.approx(8.7313 * 0.4)


def test_derivative_on_measurement_does_not_kick_on_a_setpoint_step():
    c = discretize(cfg_with(ki=0.0, kp=0.0))
    out, _ = run(c, [0.0, 0.0, 0.0], [0.0, 0.5, 0.5])
    assert out == [0.0, 0.0, 0.0]


def test_derivative_on_error_kicks_on_a_setpoint_step():
    c = discretize(cfg_with(ki=0.0, kp=0.0, derivative_on="error"))
    out, _ = run(c, [0.0, 0.0], [0.0, 0.5])
    assert out[1] == pytest.approx(c.d_gain * 0.5)


def test_derivative_filter_decays_by_its_pole():
    c = discretize(cfg_with(ki=0.0, kp=0.0))
    out, _ = run(c, [0.0, 1.0, 1.0, 1.0], [0.0] * 4)
    assert out[1] == pytest.approx(-c.d_gain * R)
    assert out[3] / out[2] == pytest.approx(c.d_pole)


def test_integrator_is_clamped_at_its_limit():
    c = discretize(cfg_with(kp=0.0, kd=0.0, integrator_limit_Nm=2.0))
    out, s = run(c, [0.0] * 100, [1.0] * 100)
    assert s.wheels[0].integ == 2.0 and out[-1] == 2.0


def test_integrator_does_not_wind_up_while_the_output_saturates():
    """Conditional integration: once the torque hits its limit the integral stops growing."""
    c = discretize(cfg_with(kd=0.0, integrator_limit_Nm=10.0))
    out, s = run(c, [0.0] * 50, [1.5] * 50, limit=10.0)  # kp * 1.5 = 13 N*m > 10: saturated at once
    assert out[-1] == 10.0
    assert s.wheels[0].integ == pytest.approx(c.ki_ts * 1.5)  # only the first step integrated
    out2, _ = run(c, [0.0] * 50, [1.5] * 50, limit=1e9)
    assert out2[-1] > 13.0  # without the limit the integral keeps growing
