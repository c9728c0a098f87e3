"""Scenario files: the built-in Table 4 scenarios, the format, and one-line errors naming the key."""
from __future__ import annotations

import dataclasses
import importlib.resources
import math

import pytest

from pipebot.common.errors import UserError
from pipebot.designer.model import RobotParams
from pipebot.hil.robot import scenario
from pipebot.hil.contract.checks import CHECK_METRICS
from pipebot.hil.robot.scenario import ScenarioError

TABLE_4 = {"paper-1": (0.1, -10.0, 10.0), "paper-2": (0.3, 20.0, 20.0), "paper-3": (0.5, -23.0, -25.0)}

GOOD = """
name = "custom"
duration_s = 1.5
flow_velocity_mps = 0.2

[setpoint]
profile = [[0.0, 0.1], [0.5, 0.3], [1.0, 0.0]]

[initial]
phi_deg = 5.0
psidot_radps = 0.5

[sensors]
seed = 42
[sensors.imu]
noise_std = [1e-4, 1e-3, 1e-4, 1e-3]
bias = [0.0, 0.01, 0.0, 0.0]
latency_periods = 2
[sensors.encoders]
counts_per_rev = 2048
noise_std_radps = 0.01
latency_periods = 1

[metrics]
v_band_pct = 5.0

[[checks]]
name = "fast"
metric = "v_settle_s"
compare = "<="
threshold = 0.3
claim = "made up"

[[checks]]
name = "torque"
metric = "tau_initial_max_abs_Nm"
compare = "between"
threshold = [1, 2]
"""


def test_builtins_are_table_4():
    assert {"paper-1", "paper-2", "paper-3"} <= set(scenario.builtin_names())
    for name, (vd, phi, psi) in TABLE_4.items():
        sc = scenario.load(name)
        assert sc.name == name and sc.duration_s == 2.0
        assert sc.profile == ((0.0, vd),)
        assert (sc.initial.phi_deg, sc.initial.psi_deg) == (phi, psi)
        assert sc.initial.phidot_radps == sc.initial.psidot_radps == sc.initial.v_mps == 0.0
        assert sc.flow_velocity_mps is None
        assert {c.metric for c in sc.checks} >= {"v_settle_s", "phi_settle_s", "psi_settle_s"}
        assert all(c.claim.startswith("Section 5") for c in sc.checks)


def test_paper_3_carries_the_torque_claims_of_fig_4d():
    checks = {c.metric: c for c in scenario.load("paper-3").checks}
    assert checks["tau_initial_max_abs_Nm"].threshold == (10.8, 13.2)
    assert checks["tau_converge_s"].threshold == 0.02
    assert checks["tau_ripple_dev_Nm"].threshold == 0.03
    assert "12000" in checks["tau_initial_max_abs_Nm"].claim


def test_builtin_files_are_package_resources():
    folder = importlib.resources.files("pipebot.hil.robot").joinpath("scenarios")
    assert sorted(p.name for p in folder.iterdir() if p.name.endswith(".toml")) == \
        [f"{n}.toml" for n in scenario.builtin_names()]


def test_a_full_file_loads(tmp_path):
    path = tmp_path / "custom.toml"
    path.write_text(GOOD)
    sc = scenario.load(path)
    assert sc.source == str(path)
    assert [sc.setpoint(t) for t in (0.0, 0.499, 0.5, 0.9, 1.0, 1.4)] == [0.1, 0.1, 0.3, 0.3, 0.0, 0.0]
    assert sc.initial_state().tolist() == [0.0, 0.0, math.radians(5.0), 0.0, 0.0, 0.5]
    assert sc.sensors.seed == 42
    assert sc.sensors.imu.latency_periods == 2 and sc.sensors.imu.bias[1] == 0.01
    assert sc.sensors.encoders.counts_per_rev == 2048 and sc.sensors.encoders.bias_radps == 0.0
    assert sc.metric_options.v_band_pct == 5.0 and sc.metric_options.angle_tol_deg == 0.5
    assert sc.checks[1].threshold == (1.0, 2.0) and sc.checks[1].claim == ""
    assert sc.periods(0.001) == 1500


def test_flow_velocity_overrides_the_design(paper_config):
    base = RobotParams.from_config(paper_config)
    sc = scenario.parse(GOOD, "custom")
    assert sc.params(base) == dataclasses.replace(base, flow_velocity_mps=0.2)
    assert scenario.load("paper-1").params(base) is base


def test_setpoint_steps_at_sampled_times():
    """At 3 kHz, step k = 300 sees a step at 0.1 s although 300 * (1/3000) < 0.1 in floats."""
    sc = scenario.parse(GOOD.replace("[0.5, 0.3]", "[0.1, 0.3]"), "custom")
    T = 1.0 / 3000.0
    assert 300 * T < 0.1, "the product falls short of the step time"
    assert sc.setpoint(300 * T) == 0.3 and sc.setpoint(299 * T) == 0.1


def test_unknown_name_lists_the_builtins():
    with pytest.raises(ScenarioError) as err:
        scenario.load("paper-4")
    msg = str(err.value)
    assert "paper-4" in msg and "paper-1, paper-2, paper-3" in msg and "\n" not in msg


def test_missing_file_is_one_line(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        scenario.load(tmp_path / "nope.toml")


def edit(old: str, new: str) -> str:
    assert old in GOOD
    return GOOD.replace(old, new, 1)


BAD = [
    # (what, text, words the one-line message must contain)
    ("unknown top-level key", edit("duration_s = 1.5", "duration_s = 1.5\nduraton = 2"), ["duraton", "unknown key"]),
    ("unknown key in a section", edit("phi_deg = 5.0", "phi_dg = 5.0"), ["initial.phi_dg", "unknown", "phi_deg"]),
    ("unknown sensor key", edit("latency_periods = 2", "latency = 2"), ["sensors.imu.latency", "unknown"]),
    ("wrong type", edit("duration_s = 1.5", 'duration_s = "1.5 s"'), ["duration_s", "number"]),
    ("negative duration", edit("duration_s = 1.5", "duration_s = -1.0"), ["duration_s", "> 0"]),
    ("zero duration", edit("duration_s = 1.5", "duration_s = 0"), ["duration_s", "> 0"]),
    ("non-monotonic profile", edit("[1.0, 0.0]", "[0.4, 0.0]"), ["setpoint.profile[2]", "increase"]),
    ("profile not from 0", edit("[[0.0, 0.1]", "[[0.2, 0.1]"), ["setpoint.profile[0]", "t_s = 0"]),
    ("profile beyond the run", edit("[1.0, 0.0]", "[1.5, 0.0]"), ["setpoint.profile[2]", "duration_s"]),
    ("profile step not a pair", edit("[0.5, 0.3]", "[0.5]"), ["setpoint.profile[1]", "pair"]),
    ("missing profile", edit("profile = [[0.0, 0.1], [0.5, 0.3], [1.0, 0.0]]", ""), ["setpoint.profile", "missing"]),
    ("missing name", edit('name = "custom"', ""), ["name", "missing"]),
    ("unknown metric", edit('metric = "v_settle_s"', 'metric = "v_setle_s"'),
     ["checks[0].metric", "unknown metric", "v_settle_s"]),
    ("unknown comparison", edit('compare = "<="', 'compare = "=<"'), ["checks[0].compare", "one of"]),
    ("between needs two", edit("threshold = [1, 2]", "threshold = 1.5"), ["checks[1].threshold", "2 numbers"]),
    ("between reversed", edit("threshold = [1, 2]", "threshold = [2, 1]"), ["checks[1].threshold", "low <= high"]),
    ("unknown check key", edit('claim = "made up"', 'claim = "made up"\nunit = "s"'), ["checks[0].unit", "unknown"]),
    ("duplicate check", edit('name = "torque"', 'name = "fast"'), ["checks[1].name", "duplicate"]),
    ("negative latency", edit("latency_periods = 1", "latency_periods = -1"),
     ["sensors.encoders.latency_periods", "an integer from 0 to 1000"]),
    ("bool for int", edit("counts_per_rev = 2048", "counts_per_rev = true"),
     ["sensors.encoders.counts_per_rev", "integer"]),
    ("float for int", edit("seed = 42", "seed = 4.2"), ["sensors.seed", "integer"]),
    ("noise list length", edit("noise_std = [1e-4, 1e-3, 1e-4, 1e-3]", "noise_std = [1e-4]"),
     ["sensors.imu.noise_std", "4 numbers"]),
    ("negative noise", edit("noise_std_radps = 0.01", "noise_std_radps = -0.01"),
     ["sensors.encoders.noise_std_radps", "from 0 to 1000"]),
    ("bad metric option", edit("v_band_pct = 5.0", "v_band_pct = 0.0"), ["metrics.v_band_pct", "> 0"]),
    ("section not a table", edit("[initial]\nphi_deg = 5.0\npsidot_radps = 0.5", "").replace(
        "flow_velocity_mps = 0.2", "flow_velocity_mps = 0.2\ninitial = 3"), ["initial: must be a table"]),
    ("checks not an array", GOOD.split("[[checks]]")[0].replace("duration_s = 1.5", "duration_s = 1.5\nchecks = 1"),
     ["checks: must be an array"]),
    ("nan", edit("flow_velocity_mps = 0.2", "flow_velocity_mps = nan"), ["flow_velocity_mps", "finite"]),
    ("not TOML", "name = \n[[", ["not valid TOML"]),
]


@pytest.mark.parametrize("what,text,words", BAD, ids=[b[0] for b in BAD])
def test_bad_scenario_is_one_line_naming_the_key(tmp_path, what, text, words):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as err:
        scenario.load(path)
    assert isinstance(err.value, UserError)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: ")
    for word in words:
        assert word in msg, (what, msg)


def test_every_check_metric_exists():
    for name in scenario.builtin_names():
        assert all(c.metric in CHECK_METRICS for c in scenario.load(name).checks)
