"""benchmarks/bench_vs_simulators.py compares like with like: python-control and solve_ivp give pipebot's trajectory.

The benchmark times the paper-3 closed loop (designer/model.py's plant,
designer/controller.py's float controller sampled at 1 kHz, zero-order hold)
in pipebot's float loop, in python-control and in a solve_ivp loop. Its
times mean something only if the three compute the same trajectory: here,
on 0.2 s (200 periods, the large first torques and the fastest transient),
every simulator stays within :data:`TOLERANCE` of pipebot's at every period.
The tolerances are far below what the firmware sees on the wire (angle LSB
3.1e-5 rad, rate 9.8e-4 rad/s, torque 4.9e-4 N*m) and far above the gap
left by pipebot's RK4 with 2 sub-steps (about 3e-11 rad, 2e-8 rad/s, 6e-8
N*m: hil/robot/plant.py's HIL_SUBSTEPS note). Timings are not tested.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import ctools

HORIZON_S = 0.2
TOLERANCE = {"v_mps": 1e-9, "angle_rad": 1e-9, "rate_radps": 1e-6, "tau_Nm": 1e-6}
"""Largest difference to pipebot's trajectory allowed, per group of the benchmark's GROUPS."""


def _bench():
    return ctools.benchmark_module("bench_vs_simulators.py", "pipebot_bench_vs_simulators")


@pytest.fixture(scope="module")
def loop_and_reference():
    bench = _bench()
    loop = bench.make_loop("paper-3", HORIZON_S)
    return loop, bench.run_pipebot(loop)


def _within(diff: dict[str, float]) -> list[str]:
    return [f"{g}: {diff[g]:.2e} > {TOLERANCE[g]:.0e}" for g in TOLERANCE if not diff[g] <= TOLERANCE[g]]


def test_reference_is_the_scenario_cut_to_the_horizon(loop_and_reference):
    loop, ref = loop_and_reference
    assert loop.periods == 200 and len(ref["t_s"]) == 200
    assert ref["phi_rad"][0] == pytest.approx(np.radians(-23.0)) and ref["psi_rad"][0] == pytest.approx(np.radians(-25.0))
    # the horizon holds the transient: the first torques are large, the tilt has moved far from its start
    assert np.max(np.abs([ref["tau1_Nm"], ref["tau2_Nm"], ref["tau3_Nm"]])) > 5.0
    assert abs(ref["phi_rad"][-1] - ref["phi_rad"][0]) > 0.1


@pytest.mark.parametrize("which", ["control", "control_tight", "solve_ivp", "solve_ivp_tight"])
def test_simulator_agrees_with_pipebot(loop_and_reference, which):
    bench = _bench()
    loop, ref = loop_and_reference
    run = {"control": lambda: bench.run_control(loop),
           "control_tight": lambda: bench.run_control(loop, **bench.TIGHT),
           "solve_ivp": lambda: bench.run_solve_ivp(loop),
           "solve_ivp_tight": lambda: bench.run_solve_ivp(loop, **bench.TIGHT)}[which]
    out = run()
    assert np.array_equal(out["t_s"], ref["t_s"]) and np.array_equal(out["v_ref_mps"], ref["v_ref_mps"])
    assert _within(bench.max_differences(out, ref)) == []


def test_compiled_plant_loop_is_pipebots_bit_for_bit(loop_and_reference):
    """The benchmark's two pipebot rows (Python and compiled plant) are one trajectory, so one reference."""
    bench = _bench()
    why = bench.compiled_plant_missing()
    if why is not None:
        pytest.skip(f"the compiled plant: {why}")
    loop, _ = loop_and_reference
    py, c = bench.run_pipebot(loop, "python"), bench.run_pipebot(loop, "c")
    for col in py:
        assert np.array_equal(py[col], c[col]), col


def test_tolerance_tells_another_trajectory_apart(loop_and_reference):
    """A loop that differs by far less than a wire LSB (phi0 moved by 1e-4 deg, 1.7e-6 rad) fails the tolerance."""
    bench = _bench()
    loop, ref = loop_and_reference
    moved = replace(loop, sc=replace(loop.sc, initial=replace(loop.sc.initial, phi_deg=-23.0001)))
    assert _within(bench.max_differences(bench.run_pipebot(moved), ref)) != []


def test_differences_need_the_same_periods(loop_and_reference):
    bench = _bench()
    _, ref = loop_and_reference
    short = {k: v[:-1] for k, v in ref.items()}
    with pytest.raises(ValueError, match="same periods"):
        bench.max_differences(short, ref)


def test_control_systems_are_a_continuous_plant_and_a_sampled_controller(loop_and_reference):
    """The python-control row uses nlsys as documented: dt 0 plant, dt = period controller, not interconnectable.

    If python-control ever interconnects the two, the benchmark should let it
    run the whole loop in one ``input_output_response``: this test says so.
    """
    import control

    bench = _bench()
    loop, _ = loop_and_reference
    plant, ctrl = bench.control_systems(loop)
    assert isinstance(plant, control.NonlinearIOSystem) and isinstance(ctrl, control.NonlinearIOSystem)
    assert plant.dt == 0 and ctrl.dt == loop.ts == 0.001
    assert (plant.nstates, plant.ninputs, ctrl.nstates, ctrl.ninputs, ctrl.noutputs) == (6, 3, 16, 8, 3)
    with pytest.raises(ValueError, match="timebase"):
        control.interconnect([plant, ctrl], connections=[["robot.u[0]", "controller.y[0]"]],
                             inplist=[], outlist=["robot.y[0]"])
