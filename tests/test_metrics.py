"""Metrics on synthetic signals whose answers are known in closed form."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pipebot.hil.contract.checks import METRICS, Check, MetricOptions
from pipebot.hil.results.metrics import Trajectory, compute, evaluate

DT = 1e-4


def traj(t, v=None, phi=None, psi=None, tau=None, vd=None) -> Trajectory:
    z = np.zeros_like(t)
    tau = np.zeros((len(t), 3)) if tau is None else tau
    return Trajectory.from_arrays(t, z if v is None else v, z if phi is None else phi, z,
                                  z if psi is None else psi, z, tau[:, 0], tau[:, 1], tau[:, 2],
                                  z if vd is None else vd)


def test_first_order_step(tau_s=0.05, vd=0.4):
    """v = V_d (1 - exp(-t/tau)): rise ln(9) tau, 90 % at ln(10) tau, 2 % band at ln(50) tau."""
    t = np.arange(0, 1.0, DT)
    m = compute(traj(t, v=vd * (1 - np.exp(-t / tau_s)), vd=np.full_like(t, vd)))
    assert m["v_rise_time_s"] == pytest.approx(math.log(9) * tau_s, rel=1e-5)
    assert m["v_time_to_90pct_s"] == pytest.approx(math.log(10) * tau_s, rel=1e-5)
    assert m["v_reach_s"] == pytest.approx(math.log(50) * tau_s, abs=DT)
    assert m["v_settle_s"] == pytest.approx(math.log(50) * tau_s, abs=DT)
    assert m["v_overshoot_pct"] == 0.0
    assert m["v_ss_error_mps"] == pytest.approx(0.0, abs=1e-7)
    assert m["v_setpoint_mps"] == vd and m["v_step_time_s"] == 0.0


def test_rise_time_of_a_falling_step():
    """A step down is measured the same way (the normalized step rises)."""
    t = np.arange(0, 1.0, DT)
    m = compute(traj(t, v=0.5 - 0.4 * (1 - np.exp(-t / 0.02)), vd=np.full_like(t, 0.1)))
    assert m["v_rise_time_s"] == pytest.approx(math.log(9) * 0.02, rel=1e-5)


def test_second_order_overshoot_and_settling():
    """Underdamped step: overshoot exp(-zeta pi / sqrt(1 - zeta^2)); 2 % settle at the last exit."""
    zeta, wn, vd = 0.3, 40.0, 0.5
    wd = wn * math.sqrt(1 - zeta ** 2)
    t = np.arange(0, 2.0, DT)
    phase = math.acos(zeta)
    v = vd * (1 - np.exp(-zeta * wn * t) * np.sin(wd * t + phase) / math.sqrt(1 - zeta ** 2))
    m = compute(traj(t, v=v, vd=np.full_like(t, vd)))
    overshoot = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2))
    assert m["v_overshoot_pct"] == pytest.approx(overshoot, rel=1e-3)
    outside = np.flatnonzero(np.abs(v - vd) > 0.02 * vd)
    assert m["v_settle_s"] == pytest.approx(t[outside[-1] + 1])
    assert m["v_reach_s"] < m["v_time_to_90pct_s"] + 0.01 < m["v_settle_s"]
    # the envelope bounds the settling time from above
    assert m["v_settle_s"] <= math.log(50 / math.sqrt(1 - zeta ** 2)) / (zeta * wn) + DT


def test_metrics_refer_to_the_last_set_point_step():
    t = np.arange(0, 1.0, DT)
    vd = np.where(t < 0.5, 0.2, 0.5)
    v = np.where(t < 0.5, 0.2, 0.2 + 0.3 * (1 - np.exp(-(t - 0.5) / 0.01)))
    m = compute(traj(t, v=v, vd=vd))
    assert m["v_step_time_s"] == pytest.approx(0.5)
    assert m["v_rise_time_s"] == pytest.approx(math.log(9) * 0.01, rel=1e-4)
    assert m["v_settle_s"] == pytest.approx(math.log(50) * 0.01, abs=DT)


def test_no_step_has_no_velocity_timing():
    t = np.arange(0, 1.0, DT)
    m = compute(traj(t))
    assert m["v_rise_time_s"] is None and m["v_settle_s"] is None and m["v_ss_error_pct"] is None


def test_velocity_error_over_the_final_part():
    t = np.arange(0, 1.0, DT)
    v = np.where(t < 0.8, 0.0, 0.49)
    m = compute(traj(t, v=v, vd=np.full_like(t, 0.5)))
    assert m["v_ss_error_mps"] == pytest.approx(-0.01)
    assert m["v_ss_error_pct"] == pytest.approx(-2.0)
    assert m["v_settle_s"] is None  # never within 2 % of the step (0.01 m/s)


def test_angle_settling_of_an_exponential():
    """|phi| = phi0 exp(-t/tau) < tol from tau ln(phi0/tol) on; the peak is phi0."""
    tau_s, phi0, psi0 = 0.2, math.radians(-23), math.radians(25)
    t = np.arange(0, 2.0, DT)
    m = compute(traj(t, phi=phi0 * np.exp(-t / tau_s), psi=psi0 * np.exp(-t / tau_s)),
                MetricOptions(angle_tol_deg=0.5, after_s=1.0))
    assert m["phi_settle_s"] == pytest.approx(tau_s * math.log(23 / 0.5), abs=DT)
    assert m["psi_settle_s"] == pytest.approx(tau_s * math.log(25 / 0.5), abs=DT)
    assert m["phi_peak_deg"] == pytest.approx(23.0)
    assert m["phi_max_after_deg"] == pytest.approx(23 * math.exp(-1 / tau_s), rel=1e-3)
    assert m["phi_ss_deg"] < 0 < m["psi_ss_deg"]


def test_an_angle_that_never_settles_has_no_settling_time():
    t = np.arange(0, 1.0, DT)
    m = compute(traj(t, phi=np.full_like(t, math.radians(2.0))))
    assert m["phi_settle_s"] is None and m["psi_settle_s"] == 0.0
    failed, = evaluate([Check("phi", "phi_settle_s", "<", 1.0, "")], m)
    assert not failed.passed and failed.measured is None


def test_torque_convergence_and_ripple():
    """Wheel 1: A exp(-t/tc) + c converges at tc ln(A/band). Wheel 2: -A until 0.1 s, then c and
    a +-r square ripple: converges at 0.1 s, ripple 2r peak-to-peak, r from the mean."""
    t = np.arange(0, 1.0, DT)
    a, tc, c, r, band = 12.0, 0.002, 0.008, 0.01, 0.03
    square = r * np.sign(np.sin(2 * np.pi * 50 * t + 0.1))
    tau = np.column_stack([a * np.exp(-t / tc) + c, np.where(t < 0.1, -a, c + square), np.full_like(t, c)])
    m = compute(traj(t, tau=tau), MetricOptions(torque_band_Nm=band))
    assert m["tau1_initial_Nm"] == pytest.approx(a + c) and m["tau2_initial_Nm"] == -a
    assert m["tau2_converge_s"] == pytest.approx(0.1)
    assert m["tau_initial_max_abs_Nm"] == pytest.approx(a + c)
    assert m["tau1_final_mean_Nm"] == pytest.approx(c, abs=1e-12)
    assert m["tau1_converge_s"] == pytest.approx(tc * math.log(a / band), abs=DT)
    assert m["tau3_converge_s"] == 0.0 and m["tau3_ripple_pp_Nm"] == 0.0
    assert m["tau2_ripple_pp_Nm"] == pytest.approx(2 * r, abs=1e-6)
    assert m["tau2_ripple_dev_Nm"] == pytest.approx(r, abs=5e-4)
    # wheel 1's tail is the rest of its exponential: from the band edge down to ~0
    assert m["tau1_ripple_pp_Nm"] == pytest.approx(band, rel=0.02)
    assert m["tau_ripple_pp_Nm"] == max(m[f"tau{i}_ripple_pp_Nm"] for i in (1, 2, 3)) == m["tau1_ripple_pp_Nm"]
    assert m["tau_converge_s"] == max(m[f"tau{i}_converge_s"] for i in (1, 2, 3))
    assert m["tau_peak_Nm"] == pytest.approx(a + c, abs=1e-9)


def test_every_metric_is_listed_and_json_ready():
    t = np.arange(0, 1.0, DT)
    m = compute(traj(t, v=0.1 * (1 - np.exp(-t / 0.01)), vd=np.full_like(t, 0.1)))
    assert set(m) == set(METRICS)
    json.dumps(m, allow_nan=False)
    assert all(v is None or type(v) is float for v in m.values())


def test_evaluate_comparisons():
    m = {"a": 1.0, "b": None}
    checks = [Check("lt", "a", "<", 1.0, "c1"), Check("le", "a", "<=", 1.0, "c2"),
              Check("gt", "a", ">", 0.5, ""), Check("ge", "a", ">=", 1.5, ""),
              Check("in", "a", "between", (0.9, 1.1), ""), Check("out", "a", "between", (1.1, 2.0), ""),
              Check("missing", "b", "<", 1.0, "")]
    results = evaluate(checks, m)
    assert [r.passed for r in results] == [False, True, True, False, True, False, False]
    assert results[1].claim == "c2" and results[1].measured == 1.0 and results[1].threshold == 1.0
    assert json.loads(json.dumps(results[4].as_dict()))["threshold"] == [0.9, 1.1]


@pytest.mark.parametrize("t", [np.array([0.0]), np.array([0.0, 0.0, 0.1])])
def test_bad_trajectories_raise(t):
    with pytest.raises(ValueError):
        traj(t)
