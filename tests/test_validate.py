"""One set of value rules (pipebot.common.validate), said in the same words by every schema that uses it.

A config, a scenario, its faults and a sweep spec each raise their own error class; the same broken rule
must read the same in all four, so a user who learnt one message reads the others.
"""
from __future__ import annotations

import copy
import re
import tomllib

import pytest

from pipebot.common.errors import UserError
from pipebot.common.validate import Validator, range_problem, span
from pipebot.designer import config
from pipebot.hil.contract import sweep_schema
from pipebot.hil.robot import scenario

SCENARIO = {"name": "probe", "duration_s": 1.0, "setpoint": {"profile": [[0.0, 0.1]]}}
SPEC = {"name": "probe", "scenario": "paper-3"}


def _config_error(section: str, key: str, value) -> str:
    raw = copy.deepcopy(tomllib.loads(config.preset_text("paper")))
    raw[section][key] = value
    with pytest.raises(UserError) as err:
        config.validate(raw, "probe")
    return str(err.value)


def _scenario_error(**tables) -> str:
    raw = copy.deepcopy(SCENARIO)
    for key, value in tables.items():
        raw[key] = value
    with pytest.raises(UserError) as err:
        scenario.validate(raw)
    return str(err.value)


def _spec_error(**tables) -> str:
    with pytest.raises(UserError) as err:
        sweep_schema.validate({**SPEC, **tables}, builtin_scenarios=("paper-3",))
    return str(err.value)


def test_an_integer_out_of_its_range_reads_alike_in_every_schema():
    lines = [
        _config_error("fixed_point", "signal_bits", 40),
        _scenario_error(sensors={"imu": {"latency_periods": 2000}}),
        _scenario_error(faults=[{"kind": "drop", "seed": -1}]),
        _spec_error(monte_carlo={"draws": 0}),
    ]
    for line in lines:
        assert re.fullmatch(r"[\w.\[\]]+: must be an integer from \d+ to \d+( \(.+\))?, got -?\d+", line), line


def test_a_number_out_of_its_range_reads_alike_in_every_schema():
    lines = [
        _config_error("pipe", "flow_velocity_mps", 11.0),
        _scenario_error(flow_velocity_mps=11.0),
        _scenario_error(initial={"phi_deg": 200.0}),
        _scenario_error(faults=[{"kind": "drop", "probability": 1.5}]),
        _spec_error(grid=[{"key": "scenario.initial.phi_deg", "linspace": [0.0, 1e300, 3]}]),
    ]
    for line in lines:
        assert re.fullmatch(r"[\w.\[\]]+: must be from -?[\de+.]+ to [\de+.]+( m/s)?( \(.+\))?, got [\de+.]+", line), line
    assert lines[0].split(": ", 1)[1] == lines[1].split(": ", 1)[1]  # the config's flow and the scenario's: one rule


def test_a_choice_and_a_non_number_read_alike_in_every_schema():
    choices = [
        _config_error("fixed_point", "rounding", "banker"),
        _scenario_error(faults=[{"kind": "explode"}]),
        _scenario_error(checks=[{"name": "c", "metric": "v_settle_s", "compare": "=<", "threshold": 1.0}]),
        _spec_error(engine="gpu"),
    ]
    for line in choices:
        assert re.fullmatch(r"[\w.\[\]]+: must be one of [^']+, got '[^']+'", line), line
    for line in (_config_error("robot", "mass_kg", "heavy"), _scenario_error(duration_s="long"),
                 _scenario_error(faults=[{"kind": "drop", "probability": "often"}])):
        assert re.fullmatch(r"[\w.\[\]]+: must be a number, got '\w+'", line), line


@pytest.mark.parametrize("value", [10**400, 10**5000], ids=["400 digits", "5000 digits"])
def test_a_huge_integer_is_told_by_its_size_in_every_schema(value):
    """A fault's value went through repr() alone: 10**5000 (a dict from the pytest plug-in, which no TOML
    parser lets through) made repr itself raise, a traceback instead of the line."""
    lines = [_config_error("robot", "mass_kg", value), _scenario_error(duration_s=value),
             _scenario_error(faults=[{"kind": "drop", "probability": value}]),
             _scenario_error(faults=[{"kind": "drop", "seed": value}])]
    digits = 401 if value == 10**400 else 5001
    for line in lines:
        assert f"got an integer of about {digits} digits" in line and len(line) < 200, line


def test_the_range_words_follow_docs_config_md():
    assert span(-180.0, 180.0) == "from -180 to 180"
    assert span(0.0, 600.0, low_open=True, unit="s", why="10 minutes") == "> 0 and at most 600 s (10 minutes)"
    assert span(0.0) == ">= 0" and span(0.0, low_open=True) == "> 0" and span(hi=2000, unit="characters") == \
        "at most 2000 characters"
    assert span(0, 1000, integer=True) == "an integer from 0 to 1000"
    assert range_problem(0.0, 0.0, 1.0, low_open=True) == "must be > 0 and at most 1"
    assert range_problem(1.0, 0.0, 1.0, low_open=True) is None and range_problem(0.0, 0.0, 1.0) is None


def test_bools_are_neither_numbers_nor_integers():
    v = Validator(UserError)
    for check in (v.number, v.integer):
        with pytest.raises(UserError, match="k: must be"):
            check("k", True)
    assert v.integer("k", 3, 0, 3) == 3 and v.number("k", 3) == 3.0 and isinstance(v.number("k", 3), float)
