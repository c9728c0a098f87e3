"""``[[faults]]`` and ``[actuators]`` in a scenario: every bad entry is one line naming ``faults[i].key``."""
from __future__ import annotations

import pytest

from pipebot.hil.contract.fault_schema import DEFAULT_HOLD_PERIODS, KINDS, FaultPlan, parse
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.robot.scenario import ScenarioError

BASE = """
name = "t"
duration_s = 1.0
[setpoint]
profile = [[0.0, 0.5]]
"""


def load(extra: str):
    return scenarios.parse(BASE + extra, "t.toml")


def test_a_scenario_without_faults_has_an_empty_plan_and_the_default_hold():
    sc = load("")
    assert not sc.faults and sc.faults == FaultPlan() and sc.faults.hold_periods == DEFAULT_HOLD_PERIODS


def test_every_kind_parses_with_its_own_keys():
    extra = {"drop": "probability = 0.5", "delay": "periods = 2\nextra_periods = 3", "duplicate": "", "reorder": "",
             "cut": "", "serial_ber": "ber = 1e-3", "can_corrupt": "probability = 0.1", "payload_error": "ber = 0.01",
             "silent": 'sensor = "imu"', "stuck": 'sensor = "wheels"', "bias": 'sensor = "imu"\nvalue = 0.1',
             "noise": 'sensor = "imu"\nstd = 0.01', "beyond_range": "angle_deg = 60.0", "kill": "",
             "restart": "periods = 5", "future_step": 'messages = ["WHEELS"]\noffset = 20000',
             "absurd_status": "state = 4\nreason = 7", "torque_beyond": "torque_Nm = -16.0", "foreign_hash": ""}
    assert set(extra) == set(KINDS)
    for kind, keys in extra.items():
        sc = load(f'[[faults]]\nkind = "{kind}"\nstart_s = 0.1\nseed = 3\n{keys}\n')
        f = sc.faults.faults[0]
        assert f.kind == kind and f.seed == 3 and f.steps(0.001, 1000)[0] == 100


def test_step_ranges_and_time_ranges_resolve_to_steps():
    sc = load('[[faults]]\nkind = "cut"\nstart_step = 10\nend_step = 20\n'
              '[[faults]]\nkind = "cut"\nstart_s = 0.25\nend_s = 0.5\n'
              '[[faults]]\nkind = "restart"\nstart_s = 0.5\nperiods = 7\n')
    a, b, c = sc.faults.faults
    assert a.steps(0.001, 1000) == (10, 20)
    assert b.steps(0.001, 1000) == (250, 500)
    assert c.steps(0.001, 1000) == (500, 507)  # a restart's fault lasts while the firmware is down
    assert a.steps(0.001, 15) == (10, 15)      # clipped to the run


@pytest.mark.parametrize("entry, key, words", [
    ('kind = "explode"', "faults[0].kind", "must be one of"),
    ('start_s = 0.1', "faults[0].kind", "missing"),
    ('kind = "drop"\nprobability = 1.5', "faults[0].probability", "must be from 0 to 1, got 1.5"),
    ('kind = "drop"\nprobability = inf', "faults[0].probability", "finite"),
    ('kind = "drop"\nprobability = nan', "faults[0].probability", "finite"),
    ('kind = "drop"\nprobability = true', "faults[0].probability", "must be a number"),
    ('kind = "drop"\nseed = -1', "faults[0].seed", "an integer from 0 to"),
    ('kind = "drop"\nseed = 1.5', "faults[0].seed", "integer"),
    ('kind = "delay"', "faults[0].periods", "periods or extra_periods > 0"),
    ('kind = "delay"\nperiods = 100000000', "faults[0].periods", "an integer from 0 to 100000"),
    ('kind = "delay"\nperiods = 1\nextra_periods = inf', "faults[0].extra_periods", "integer"),
    ('kind = "restart"', "faults[0].periods", "missing"),
    ('kind = "restart"\nperiods = 3\nend_s = 0.9', "faults[0].end_s", "unknown key"),
    ('kind = "kill"\nend_step = 9', "faults[0].end_step", "unknown key"),
    ('kind = "serial_ber"', "faults[0].ber", "missing"),
    ('kind = "serial_ber"\nber = 0.0', "faults[0].ber", "> 0"),
    ('kind = "serial_ber"\nber = 0.9', "faults[0].ber", "> 0 and at most 0.5"),
    ('kind = "silent"', "faults[0].sensor", "must be one of imu, wheels"),
    ('kind = "silent"\nsensor = "gps"', "faults[0].sensor", "must be one of"),
    ('kind = "stuck"\nsensor = "imu"\nsignals = ["OMEGA1"]', "faults[0].signals", "not one of"),
    ('kind = "noise"\nsensor = "imu"', "faults[0].std", "missing"),
    ('kind = "noise"\nsensor = "imu"\nstd = -1.0', "faults[0].std", "from 0 to 1000"),
    ('kind = "bias"\nsensor = "imu"\nvalue = 1e308', "faults[0].value", "from -1000 to 1000"),
    ('kind = "beyond_range"\nangle_deg = 1e400', "faults[0].angle_deg", "finite"),
    ('kind = "drop"\nstart_s = 2.0', "faults[0].start_s", "not before duration_s"),
    ('kind = "drop"\nstart_s = 0.5\nend_s = 0.4', "faults[0].end_s", "after the start"),
    ('kind = "drop"\nstart_s = 0.1\nstart_step = 5', "faults[0]", "not both"),
    ('kind = "drop"\nstart_step = 100000000000', "faults[0].start_step", "an integer from 0 to 1000000000"),
    ('kind = "drop"\nmessages = "IMU"', "faults[0].messages", "list of 1 to 16 names"),
    ('kind = "drop"\nmessages = []', "faults[0].messages", "list of 1 to 16 names"),
    ('kind = "drop"\nmessages = ["IMU\\u0000"]', "faults[0].messages", "not a message or signal name"),
    ('kind = "drop"\ndirection = "sideways"', "faults[0].direction", "must be one of"),
    ('kind = "drop"\nber = 0.1', "faults[0].ber", "unknown key for kind 'drop'"),
    ('kind = "cut"\nprobability = 0.5', "faults[0].probability", "unknown key"),
])
def test_a_bad_fault_entry_is_one_line_naming_the_key(entry, key, words):
    with pytest.raises(ScenarioError) as err:
        load(f"[[faults]]\n{entry}\n")
    text = str(err.value)
    assert "\n" not in text and text.startswith("t.toml: ") and key in text and words in text


def test_an_integer_beyond_the_float_range_is_one_line():
    with pytest.raises(ScenarioError, match=r"faults\[0\]\.probability: must be finite, got an integer of about 401 "
                                            r"digits \(beyond the float range\)"):
        load(f"[[faults]]\nkind = \"drop\"\nprobability = {10**400}\n")


def test_faults_must_be_tables_and_bounded_in_number():
    with pytest.raises(ScenarioError, match=r"faults: must be an array of tables"):
        scenarios.parse('faults = "drop"\n' + BASE, "t.toml")
    with pytest.raises(ScenarioError, match=r"faults\[0\]: must be a table"):
        scenarios.parse("faults = [1]\n" + BASE, "t.toml")
    with pytest.raises(ScenarioError, match=r"faults: at most 64 entries"):
        load('[[faults]]\nkind = "cut"\n' * 65)


@pytest.mark.parametrize("entry, words", [
    ("hold_periods = -1", "actuators.hold_periods: must be an integer from 0 to 100000, got -1"),
    ("hold_periods = 1.5", "actuators.hold_periods: must be an integer"),
    ("hold_periods = 1000000000", "actuators.hold_periods: must be an integer from 0 to 100000"),
    ("timeout = 2", "actuators.timeout: unknown key"),
])
def test_a_bad_actuators_table_is_one_line(entry, words):
    with pytest.raises(ScenarioError) as err:
        load(f"[actuators]\n{entry}\n")
    assert words in str(err.value) and "\n" not in str(err.value)


def test_actuators_hold_periods_is_taken():
    assert load("[actuators]\nhold_periods = 0\n").faults.hold_periods == 0


def test_fault_metrics_are_known_to_checks():
    sc = load('[[checks]]\nname = "x"\nmetric = "fault_periods_to_safe"\ncompare = "<="\nthreshold = 2\n')
    assert sc.checks[0].metric == "fault_periods_to_safe"
    with pytest.raises(ScenarioError, match="did you mean 'fault_periods_to_safe'"):
        load('[[checks]]\nname = "x"\nmetric = "fault_periods_to_saf"\ncompare = "<="\nthreshold = 2\n')


def test_parse_directly_rejects_a_non_table_actuators():
    from pipebot.hil.contract.fault_schema import FaultSpecError

    with pytest.raises(FaultSpecError, match="actuators: must be a table"):
        parse([], 3, 1.0)
