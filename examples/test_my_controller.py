"""A user's own HIL tests of the pipebot firmware, through the pipebot pytest plug-in (docs/plugin.md).

Copy this file next to your own tests. With pipebot installed the plug-in is loaded by itself:

    pytest examples/ --pipebot-transport sil,can --junitxml=hil.xml

Each test that uses ``pipebot_hil`` runs once per transport given; the JUnit report carries the design hash
and the transport of every test case. Every bound below is computed from the design under test
(``pipebot_design``), so the tests still mean something after Q, R, the PID gains or the torque limit change.
"""
from __future__ import annotations

import numpy as np
import pytest

# A scenario of our own (not one of the paper's): a gentler tilt at a slower set-point. The same keys as a
# scenario TOML file (`pipebot scenarios`, hil/contract/scenario_schema.py).
GENTLE = {
    "name": "gentle-tilt",
    "duration_s": 1.0,
    "setpoint": {"profile": [[0.0, 0.3]]},            # V_d = 0.3 m/s from t = 0
    "initial": {"phi_deg": -10.0, "psi_deg": 8.0},
    "checks": [{"name": "velocity reaches V_d", "metric": "v_settle_s", "compare": "<", "threshold": 0.5},
               {"name": "phi stabilized", "metric": "phi_settle_s", "compare": "<=", "threshold": 1.0},
               {"name": "psi stabilized", "metric": "psi_settle_s", "compare": "<=", "threshold": 1.0}],
}


def first_command_Nm(design, scenario: dict) -> np.ndarray:
    """The torques the controller must answer at t = 0: eq. (6)'s ``-K x0`` plus each wheel's PID on
    ``e = V_d`` (the wheels are still), its integral's first step included (designer/controller.py)."""
    init = scenario["initial"]
    x0 = np.radians([init.get("phi_deg", 0.0), 0.0, init.get("psi_deg", 0.0), 0.0])
    pid = design.doc["pid"]
    v_d = scenario["setpoint"]["profile"][0][1]
    return -np.asarray(design.doc["lqr"]["K"]) @ x0 + (pid["kp"] + pid["ki_ts"]) * v_d


def test_gentle_tilt_is_stabilized_and_its_torque_peak_is_the_first_command(pipebot_hil, pipebot_design):
    result = pipebot_hil(GENTLE)
    assert result.passed, result.summary()

    limit = pipebot_design.doc["pid"]["torque_limit_Nm"]
    lsb = pipebot_design.doc["fixed_point"]["formats"]["tau"]["lsb"]
    expected = np.abs(first_command_Nm(pipebot_design, GENTLE)).max()
    assert expected < limit  # this scenario must not saturate, or the bound below says nothing
    peak = result.metrics["tau_peak_Nm"]
    # the firmware's fixed-point answer is within a few LSBs of the real-valued one; the peak is the first
    # command (the tilt decays from there), and it stays below the design's saturation
    assert abs(peak - expected) <= 4 * lsb
    tau = np.abs(np.stack([result.trajectory[f"tau{i}"] for i in (1, 2, 3)]))
    assert result.units["tau1"] == "N*m"
    assert tau.max() == pytest.approx(peak) and tau[:, 0].max() == pytest.approx(peak)
    assert np.abs(np.degrees(result.trajectory["phi"][-1])) < 0.5 and result.units["phi"] == "rad"


def test_torques_on_the_wire_are_the_torques_applied(pipebot_hil):
    """The TORQUE frames the firmware sent, decoded with the design's DBC, are what the plant got."""
    result = pipebot_hil(GENTLE, duration_s=0.2)
    torque = result.messages("TORQUE")
    assert len(torque) == len(result.trajectory["t"])
    sent = np.array([[f.signals[f"TAU{i}"] for i in (1, 2, 3)] for f in torque])
    applied = np.stack([result.trajectory[f"tau{i}"] for i in (1, 2, 3)], axis=1)
    np.testing.assert_allclose(sent, applied, atol=1e-9)
    assert all(f.direction == "from_firmware" for f in torque)


@pytest.mark.pipebot_skip_transports("pil")  # 1 s of QEMU per run: the fault is checked on the host transports
def test_imu_silence_puts_the_firmware_safe_within_its_watchdog(pipebot_hil, pipebot_design):
    """The IMU stops for 50 ms mid-run: zero torque within watchdog_periods + 1, RUN again after it."""
    silent = {"kind": "silent", "sensor": "imu", "start_s": 0.4, "end_s": 0.45}
    result = pipebot_hil(GENTLE, faults=[silent], actuators={"hold_periods": 2})
    m = result.metrics
    assert m["fault_safe_excess_periods"] <= 0  # safe at most watchdog_periods + 1 periods after the fault
    assert m["fault_recover_s"] is not None and m["fault_recover_s"] <= 2 / pipebot_design.doc["sampled"]["rate_hz"]
    assert m["fault_model_mismatch"] == 0       # every answer equals the firmware's own model
    states = result.trajectory["firmware_state"]
    t = result.trajectory["t"]
    assert "SAFE" in set(states[(t >= 0.4) & (t < 0.45)])
    assert states[-1] == "RUN"
    assert result.passed, result.summary()      # and the gentle tilt's own checks still hold


@pytest.mark.pipebot_transports("sil")  # the paper's run once, on the reference transport
def test_paper_iteration_3_velocity_claim(pipebot_hil):
    result = pipebot_hil("paper-3")
    velocity = next(c for c in result.checks if c.metric == "v_settle_s")
    assert velocity.passed, result.summary()


def test_design_is_stable_at_the_firmware_rate(pipebot_design):
    """No run needed: the sampled loops of the design under test are stable (spectral radius < 1)."""
    sampled = pipebot_design.doc["sampled"]
    assert sampled["stabilizer"]["spectral_radius"] < 1.0
    assert sampled["velocity"]["spectral_radius"] < 1.0
