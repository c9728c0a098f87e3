"""The simulated robot: RK4 on the equations of designer.model, ZOH torques, and the closed loop."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import pipebot.designer.model
from pipebot.designer.model import RobotParams
from pipebot.hil.runners import float_model
from pipebot.hil.results import metrics
from pipebot.hil.robot import scenario
from pipebot.hil.robot.plant import Plant, params_from_design
from pipebot.hil.results.recorder import NUMERIC_COLUMNS

TILTED = [0.0, 0.3, 0.3, 1.0, -0.2, -2.0]
UNEQUAL = [0.02, -0.01, 0.03]


@pytest.fixture()
def params(paper_config) -> RobotParams:
    return dataclasses.replace(RobotParams.from_config(paper_config), flow_velocity_mps=0.1)


def frictionless(p: RobotParams) -> RobotParams:
    return dataclasses.replace(p, flow_velocity_mps=0.0, drag_coefficient=0.0)


def run(p: RobotParams, substeps: int, periods: int = 20, dt: float = 0.01,
        state=TILTED, tau=UNEQUAL) -> np.ndarray:
    plant = Plant(p, state, substeps=substeps)
    for _ in range(periods):
        plant.step(tau, dt)
    return plant.state


def test_plant_calls_the_designers_model_function(params, monkeypatch):
    """Four evaluations of the designer's model per RK4 sub-step, looked up at call time.

    The Python plant runs designer.model.rk4_substep on the backend-generic
    equations (the source the C plant is traced from; tests/test_plant_c.py
    holds the two to the same bits)."""
    calls = []
    real = pipebot.designer.model._derivatives

    def counting(*args):
        calls.append(args)
        return real(*args)

    monkeypatch.setattr(pipebot.designer.model, "_derivatives", counting)
    Plant(params, TILTED, substeps=7, compiled=False).step(UNEQUAL, 0.001)
    assert len(calls) == 4 * 7
    assert all(c[0] is params.model_constants for c in calls)


def test_rk4_error_falls_16_times_when_the_step_halves(params):
    """Fourth order: against a fine reference, each halving of h divides the error by about 2**4."""
    reference = run(params, substeps=2000)
    errors = [np.abs(run(params, substeps=n) - reference).max() for n in (1, 2, 4)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert errors[0] > 1e-9, "the test must see truncation error, not round-off"
    for r in ratios:
        assert 12.0 < r < 20.0, (errors, ratios)


def test_zero_torque_without_drag_keeps_velocity_and_rates(params):
    """No torque, no flow, no drag: v and both rates are constant, x and the angles linear in t."""
    p = frictionless(params)
    t = 0.5
    state = run(p, substeps=10, periods=500, dt=t / 500, tau=[0.0, 0.0, 0.0])
    x0, v, phi0, phidot, psi0, psidot = TILTED
    np.testing.assert_allclose(state, [x0 + v * t, v, phi0 + phidot * t, phidot, psi0 + psidot * t, psidot],
                               rtol=0, atol=1e-12)


def test_equal_torques_drive_without_tilting(params):
    """Equal torques from the upright pose make no moment (eqs. 3-4) and accelerate by eq. (2)."""
    p = frictionless(params)
    tau, t = 0.4, 0.2
    plant = Plant(p)
    for _ in range(200):
        plant.step([tau, tau, tau], t / 200)
    assert plant.phi_rad == pytest.approx(0.0, abs=1e-13)
    assert plant.psi_rad == pytest.approx(0.0, abs=1e-13)
    accel = 3 * tau / (p.wheel_radius_m * p.mass_kg)
    assert plant.v_mps == pytest.approx(accel * t, rel=1e-12)
    assert plant.x_m == pytest.approx(accel * t * t / 2, rel=1e-10)


def test_torque_is_held_over_the_period(params):
    """One period of 10 sub-steps is ten periods of one sub-step with the same torque (ZOH)."""
    once = Plant(params, TILTED, substeps=10)
    once.step(UNEQUAL, 0.001)
    tenfold = Plant(params, TILTED, substeps=1)
    for _ in range(10):
        tenfold.step(UNEQUAL, 0.0001)
    np.testing.assert_allclose(once.state, tenfold.state, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(once.torque_Nm, UNEQUAL)
    assert once.t_s == pytest.approx(0.001)


def test_wheels_follow_eq16(params):
    plant = Plant(params, [0.25, 0.4, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(plant.wheel_speeds_radps, 0.4 / params.wheel_radius_m)
    np.testing.assert_allclose(plant.wheel_angles_rad, 0.25 / params.wheel_radius_m)


def test_flow_pushes_a_robot_at_rest(paper_design):
    """A variant of the design with another V_f: drag of eq. (1) along the flow (E5)."""
    p = params_from_design(paper_design.doc, flow_velocity_mps=0.3)
    assert p.flow_velocity_mps == 0.3
    assert dataclasses.replace(p, flow_velocity_mps=0.0) == paper_design.params
    plant = Plant(p)
    plant.step([0.0, 0.0, 0.0], 0.01)
    assert plant.v_mps > 0
    backwards = Plant(params_from_design(paper_design.doc, flow_velocity_mps=-0.3))
    backwards.step([0.0, 0.0, 0.0], 0.01)
    assert backwards.v_mps == pytest.approx(-plant.v_mps)


@pytest.mark.parametrize("tau,dt", [([1.0, 2.0], 0.001), ([1.0, math.nan, 0.0], 0.001),
                                    ([0.0, 0.0, 0.0], 0.0), ([0.0, 0.0, 0.0], -1.0)])
def test_bad_step_arguments_raise(params, tau, dt):
    with pytest.raises(ValueError):
        Plant(params).step(tau, dt)


# --- closed loop with the designer's floating-point controller ---------------

def float_run(sc: scenario.Scenario, design) -> metrics.Trajectory:
    """The plant in closed loop with designer/controller.py, true states as measurements."""
    r = float_model.run(sc, design)
    return metrics.Trajectory.from_arrays(*(r[c] for c in NUMERIC_COLUMNS))


@pytest.fixture(scope="module")
def paper_runs(paper_design):
    out = {}
    for name in ("paper-1", "paper-2", "paper-3"):
        sc = scenario.load(name)
        traj = float_run(sc, paper_design)
        out[name] = (sc, traj, metrics.compute(traj, sc.metric_options))
    return out


@pytest.mark.parametrize("name", ["paper-1", "paper-2", "paper-3"])
def test_float_controller_stabilizes_and_tracks(paper_runs, name):
    """Table 4: angles below 1 deg from 1 s on, velocity within 5 % of V_d from 0.5 s on."""
    sc, traj, m = paper_runs[name]
    vd = sc.setpoint(0.0)
    late = traj.t_s >= 0.5
    assert np.abs(traj.v_mps[late] - vd).max() < 0.05 * vd
    assert m["phi_max_after_deg"] < 1.0 and m["psi_max_after_deg"] < 1.0
    assert abs(m["v_ss_error_pct"]) < 0.1


@pytest.mark.parametrize("name", ["paper-1", "paper-2", "paper-3"])
def test_float_controller_meets_the_velocity_and_angle_claims(paper_runs, name):
    """Section 5: V_d within 0.5 s, phi and psi within 1 s (the scenario's own checks)."""
    sc, _, m = paper_runs[name]
    results = {r.metric: r for r in metrics.evaluate(sc.checks, m)}
    for metric in ("v_settle_s", "phi_settle_s", "psi_settle_s"):
        assert results[metric].passed, results[metric]


def test_paper_3_initial_torque_is_that_of_errata_e4(paper_runs):
    """11.06 N*m on wheel 3 at t = 0 (docs/errata.md, E4), near Fig. 4d's 12 N*m."""
    _, _, m = paper_runs["paper-3"]
    assert m["tau3_initial_Nm"] == pytest.approx(11.06, abs=0.005)
    assert m["tau_initial_max_abs_Nm"] == m["tau3_initial_Nm"]


def test_paper_3_torque_of_wheel_3_converges_later_than_claimed(paper_runs):
    """Finding: wheels 1 and 2 are within 30 N*mm of their final mean by 0.02 s, wheel 3 is not.

    The psi transient swings wheel 3 to about -47 mN*m near 0.05 s; it is within the band
    only from about 0.075 s. The torques do converge to nearly zero (drag only) and then stay
    within +-30 N*mm, as Section 5 says.
    """
    _, _, m = paper_runs["paper-3"]
    assert m["tau1_converge_s"] <= 0.02 and m["tau2_converge_s"] <= 0.02
    assert 0.02 < m["tau3_converge_s"] < 0.1
    assert m["tau_final_max_abs_Nm"] < 0.03 and m["tau_ripple_dev_Nm"] <= 0.03


def test_hil_substeps_follow_a_fine_solution(paper_design):
    """HIL_SUBSTEPS follow the 40-sub-step closed loop (paper-3) to 1/10^4 of each state LSB, 1/5000 of the torque LSB."""
    from pipebot.hil.robot.plant import HIL_SUBSTEPS
    sc = scenario.load("paper-3")
    coarse = float_model.run(sc, paper_design, HIL_SUBSTEPS)
    fine = float_model.run(sc, paper_design, 40)
    f = paper_design.fixed.formats
    lsb = {"phi_rad": f["phi"].lsb, "psi_rad": f["psi"].lsb, "phidot_radps": f["phidot"].lsb,
           "psidot_radps": f["psidot"].lsb, "v_mps": f["omega"].lsb * paper_design.params.wheel_radius_m}
    for name, q in lsb.items():
        assert np.abs(coarse[name] - fine[name]).max() < q / 1e4, name
    for i in (1, 2, 3):
        assert np.abs(coarse[f"tau{i}_Nm"] - fine[f"tau{i}_Nm"]).max() < f["tau"].lsb / 5e3
