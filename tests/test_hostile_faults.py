"""Hostile-frame cases in the fault layer and in `pipebot faults` (issue 17 §2): a stranger's well-formed frames.

future_step (a SYNC or WHEELS stamped k + offset, to the firmware), absurd_status (STATE/REASON outside their
tables), torque_beyond (TAU beyond the design's limit) and foreign_hash (another design's hash in a STATUS), on
the way back from the firmware. Each has a built-in scenario (hil/robot/scenarios/) whose checks say: the run
completes, the refusals are counted, nothing corrupt is acted on, and, for future_step, the firmware answers
the next real step.

Before: none of these could be written down; the three on the way back crashed the harness (absurd STATUS) or
reached the plant (16 N*m) or were taken silently (foreign hash), and one future SYNC left 500 of the run's
1,000 steps unanswered (the firmware of the tree before issue 17: "the next real step answered" measured 500).
"""
from __future__ import annotations

import pytest

from pipebot.designer.firmware_build import build_firmware
from pipebot.hil.contract.answers import AnswerGuard
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.robot.scenario import ScenarioError
from pipebot.hil.runners.fault_runs import fault_scenarios
from pipebot.hil.runners.run_folders import same_torques
from pipebot.hil.runners.session import TransportOptions, run

HOSTILE = ("future-sync-step", "future-wheels-step", "absurd-status", "torque-beyond-limit", "foreign-hash")
BASE = """
name = "t"
duration_s = 1.0
[setpoint]
profile = [[0.0, 0.5]]
"""


@pytest.fixture(scope="module")
def art(paper_design, tmp_path_factory):
    return build_firmware(paper_design.doc, tmp_path_factory.mktemp("build"), "gcc")


def run_on(doc, name, art, transport, folder):
    return run(doc, scenarios.load(name), art, TransportOptions(transport), folder, plot=False, progress=False)


def test_pipebot_faults_lists_the_hostile_scenarios():
    assert set(HOSTILE) <= set(fault_scenarios())


@pytest.mark.parametrize("entry, words", [
    ('kind = "future_step"\noffset = 0', "faults[0].offset: must be an integer from 1 to 65535"),
    ('kind = "future_step"\nmessages = ["IMU"]', "faults[0].messages: 'IMU' carries no STEP (one of SYNC, WHEELS)"),
    ('kind = "future_step"\ndirection = "from_firmware"', "faults[0].direction: unknown key"),
    ('kind = "absurd_status"\nstate = 256', "faults[0].state: must be an integer from 0 to 255"),
    ('kind = "absurd_status"\nmessages = ["TORQUE"]', "faults[0].messages: unknown key"),
    ('kind = "torque_beyond"\ntorque_Nm = nan', "faults[0].torque_Nm: must be finite"),
    ('kind = "foreign_hash"\nstate = 3', "faults[0].state: unknown key"),
])
def test_a_bad_hostile_entry_is_one_line_naming_the_key(entry, words):
    with pytest.raises(ScenarioError) as err:
        scenarios.parse(BASE + f"[[faults]]\n{entry}\n", "t.toml")
    assert words in str(err.value) and "\n" not in str(err.value)


def test_the_hostile_kinds_act_on_their_own_messages_and_direction():
    sc = scenarios.parse(BASE + '[[faults]]\nkind = "future_step"\n[[faults]]\nkind = "absurd_status"\n'
                                '[[faults]]\nkind = "torque_beyond"\n[[faults]]\nkind = "foreign_hash"\n', "t.toml")
    fs, ab, tb, fh = sc.faults.faults
    assert (fs.direction, fs.messages, fs.offset) == ("to_firmware", ("SYNC",), 1000)
    assert (ab.direction, ab.messages, ab.state, ab.reason) == ("from_firmware", ("STATUS",), 200, 99)
    assert (tb.direction, tb.messages, tb.torque_Nm) == ("from_firmware", ("TORQUE",), None)
    assert (fh.direction, fh.messages) == ("from_firmware", ("STATUS",))


@pytest.mark.parametrize("name", HOSTILE)
def test_each_hostile_scenario_holds_its_checks_on_sil(paper_design, art, tmp_path, name):
    r = run_on(paper_design.doc, name, art, "sil", tmp_path)
    assert r.outcome.error is None and r.outcome.steps_done == 1000
    failed = [f"{c.name}: {c.measured}" for c in r.checks if not c.passed]
    assert not failed, failed
    m = r.metrics
    assert m["fault_hostile_frames"] >= 1 and m["fault_hostile_accepted"] == 0
    assert m["fault_model_mismatch"] == 0 and m["fault_corrupt_accepted"] == 0
    if name.startswith("future-"):
        assert m["fault_far_step_rejected"] == 1 and m["fault_missed_steps"] == 0
    else:
        assert m["fault_refused_answers"] == m["fault_hostile_frames"]  # every stranger's answer refused, counted
        assert sum(r.outcome.refused_answers.values()) == m["fault_refused_answers"]


@pytest.mark.parametrize("name", ["future-sync-step", "torque-beyond-limit", "foreign-hash"])
def test_the_hostile_cases_give_the_same_torques_over_serial_and_can(paper_design, art, tmp_path, name):
    runs = [run_on(paper_design.doc, name, art, t, tmp_path / t) for t in ("sil", "serial", "can")]
    for r in runs:
        assert r.outcome.error is None and r.passed, [(c.name, c.measured) for c in r.checks if not c.passed]
        assert r.metrics["fault_model_mismatch"] == 0
    assert same_torques(runs) is True
    assert len({tuple(sorted(r.outcome.refused_answers.items())) for r in runs}) == 1


def test_a_harness_that_took_every_answer_would_fail_these_checks(paper_design, art, tmp_path, monkeypatch):
    """The checks can fail: with the answer checks switched off, the stranger's torque reaches the plant."""
    import pipebot.hil.runners.lockstep as lockstep

    monkeypatch.setattr(lockstep.AnswerGuard, "of", classmethod(lambda cls, wire, hash32=None: AnswerGuard([])))
    r = run_on(paper_design.doc, "torque-beyond-limit", art, "sil", tmp_path)
    got = {c.name: c.passed for c in r.checks}
    assert got["every one refused"] is False and got["within the torque limit"] is False
    assert r.metrics["fault_hostile_accepted"] == r.metrics["fault_hostile_frames"] > 0
    assert r.metrics["tau_peak_Nm"] > 15.0
