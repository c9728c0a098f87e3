"""The scenario's [plant] table and `pipebot hil --set` (hil/contract/scenario_schema.py, hil/robot/scenario.py)."""
from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings, strategies as st

from pipebot.hil.robot import scenario
from pipebot.hil.robot.plant import params_from_design


def test_plant_overrides_the_true_robot_only(paper_design):
    sc = scenario.load("paper-3", {"plant.mass_kg": 2.5, "plant.diameter_m": 0.3, "flow_velocity_mps": 0.2})
    base = params_from_design(paper_design.doc)
    p = sc.params(base)
    assert (p.mass_kg, p.diameter_m, p.flow_velocity_mps) == (2.5, 0.3, 0.2)
    assert dataclasses.replace(p, mass_kg=base.mass_kg, diameter_m=base.diameter_m, flow_velocity_mps=0.0) == base
    assert p.arm_angle_rad != base.arm_angle_rad  # the geometry follows the pipe
    assert scenario.load("paper-3").params(base) is base


@pytest.mark.parametrize("over, names", [
    ({"plant.mass_kg": 0.0}, "plant.mass_kg: must be > 0"),
    ({"plant.mass_kg": 1e4}, "plant.mass_kg: must be > 0 and at most 1000"),
    ({"plant.drag_coefficient": -0.1}, "plant.drag_coefficient: must be from 0 to 100"),
    ({"plant.mass": 2.0}, "plant.mass: unknown key (did you mean 'mass_kg'?)"),
    ({"plant.mass_kg": "heavy"}, "plant.mass_kg: must be a number"),
    ({"sensors.imu.bias[4]": 0.1}, "sensors.imu.bias has no element 4"),
])
def test_a_bad_override_is_one_line_naming_the_key(over, names):
    with pytest.raises(scenario.ScenarioError) as info:
        scenario.load("paper-3", over)
    assert names in str(info.value) and "\n" not in str(info.value)


def test_a_pipe_the_arm_cannot_reach_is_one_line(paper_design):
    sc = scenario.load("paper-3", {"plant.diameter_m": 0.5})
    with pytest.raises(scenario.ScenarioError, match=r"^plant.diameter_m: an arm of 0.17 m with wheels of radius "
                                                     r"0.05 m fits pipes from 0.1 to 0.44 m, got 0.5 m$"):
        sc.params(params_from_design(paper_design.doc))


def test_overrides_leave_the_parsed_tables_alone():
    import tomllib

    raw = tomllib.loads(scenario.builtin_text("paper-3"))
    before = repr(raw)
    out = scenario.with_overrides(raw, {"initial.phi_deg": 1.0, "sensors.imu.bias[1]": 0.5, "plant.mass_kg": 2.0})
    assert repr(raw) == before
    assert out["initial"]["phi_deg"] == 1.0 and out["sensors"]["imu"]["bias"] == [0.0, 0.5, 0.0, 0.0]


@settings(max_examples=300, deadline=None)
@given(key=st.sampled_from(["initial.phi_deg", "plant.mass_kg", "sensors.seed", "sensors.imu.noise_std"]),
       value=st.one_of(st.floats(allow_nan=False, allow_infinity=False), st.integers(0, 2**64 - 1),
                       st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=4, max_size=4)))
def test_set_assignments_read_back_bit_for_bit(key, value):
    k, v = scenario.parse_assignment(scenario.format_assignment(key, value))
    assert k == key and type(v) is type(value)
    if isinstance(value, float):
        assert math.copysign(1, v) == math.copysign(1, value) and v == value
    else:
        assert v == value


def test_set_values_are_toml_and_bad_ones_are_told():
    assert scenario.parse_assignment("sensors.imu.noise_std=[0.001,0,0,0]") == \
        ("sensors.imu.noise_std", [0.001, 0, 0, 0])
    assert scenario.parse_assignment("name = probe run") == ("name", "probe run")
    with pytest.raises(scenario.ScenarioError, match="expected KEY=VALUE"):
        scenario.parse_assignment("initial.phi_deg")


def test_pipebot_hil_set_refuses_an_unreachable_pipe_in_one_line(tmp_path, paper_design, capsys):
    from pipebot.designer.design_file import canonical_json
    from pipebot import cli

    design = tmp_path / "design.json"
    design.write_text(canonical_json(paper_design.doc))
    assert cli.main(["hil", "--set", "plant.diameter_m=0.5", "--design", str(design), "-o", str(tmp_path / "run"),
                     "--build-dir", str(tmp_path / "build")]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "pipebot hil: plant.diameter_m: an arm of 0.17 m with wheels of radius 0.05 m fits pipes from 0.1 to "
        "0.44 m, got 0.5 m"]
    assert not (tmp_path / "run").exists() and not (tmp_path / "build").exists()  # told before anything ran
    assert cli.main(["hil", "--set", "initial.phi_deg", "--design", str(design)]) == 2
    assert "--set 'initial.phi_deg': expected KEY=VALUE" in capsys.readouterr().err
