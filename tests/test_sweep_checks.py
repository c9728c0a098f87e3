"""A sweep judges the checks its spec chooses ([checks]), or none; progress, summary and table agree.

Before: paper-3's seven nominal checks were judged on every grid point whatever the spec said, so `pipebot
sweep roa` printed "passed 0 of 1681" beside "1681 failed so far" in the progress and "failed 0" in the
summary, and a spec could not say which checks it meant.
"""
from __future__ import annotations

import io
import json

import pyarrow.parquet as pq
import pytest

from pipebot import cli
from pipebot.hil.contract.sweep_schema import SpecError
from pipebot.hil.robot import scenario
from pipebot.hil.sweep import plan, spec_files as specs
from pipebot.hil.sweep.runner import run_sweep

BASE = """
name = "checks"
scenario = "paper-3"
[fixed]
"scenario.duration_s" = 1.5
[[grid]]
key = "scenario.initial.phi_deg"
values = [-40.0, -10.0, 0.0, 30.0]
"""
CHOSEN = """
[checks]
use = ["phi stabilized"]
[[checks.add]]
name = "<b>phi</b> settles in 0.9 s"
metric = "phi_settle_s"
compare = "<="
threshold = 0.9
claim = "a claim of the sweep's own"
"""


def _spec(extra: str = "") -> specs.Spec:
    return specs.parse(BASE + extra, "probe")


@pytest.fixture(scope="module")
def none_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("none")
    bar = io.StringIO()
    result = run_sweep(_spec(), out, workers=1, plots=False, progress=bar, progress_enabled=True)
    return out, result, bar.getvalue()


@pytest.fixture(scope="module")
def chosen_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("chosen")
    bar = io.StringIO()
    result = run_sweep(_spec(CHOSEN), out, workers=1, plots=False, progress=bar, progress_enabled=True)
    return out, result, bar.getvalue()


def _last_progress(text: str) -> str:
    return [ln for ln in text.split("\r") if ln.startswith("sweep: ") and "/" in ln][-1]


def test_without_checks_nothing_is_judged_and_the_words_agree(none_run):
    out, result, progress = none_run
    s = json.loads((out / "summary.json").read_text())
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert s["checks"] == [] and s["passed"] is None and s["pass_rate"] is None and s["failed_checks"] is None
    assert s["pass_rate_per_check"] == {}
    assert not [k for k in rows[0] if k.startswith("check.")]
    assert all(r["passed"] is None for r in rows)
    failed = sum(r["outcome"] == "failed" for r in rows)
    assert failed == s["outcomes"]["failed"]
    # the progress counts what the summary calls failed: the outcome, not paper-3's nominal checks
    assert "4/4 runs" in _last_progress(progress) and f", {failed} failed so far" in _last_progress(progress)
    assert "failed a check" not in progress


def test_without_checks_the_summary_says_no_checks_not_passed_0(tmp_path, capsys):
    spec = tmp_path / "s.toml"
    spec.write_text(BASE)
    assert cli.main(["sweep", str(spec), "-o", str(tmp_path / "out"), "--workers", "1", "--plots", "none"]) == 0
    text = capsys.readouterr().out
    assert "no checks" in text and "passed 0" not in text and "passed" not in text
    assert "velocity reaches V_d" not in text


def test_chosen_checks_only_are_judged_and_progress_summary_table_agree(chosen_run):
    out, result, progress = chosen_run
    names = ["phi stabilized", "<b>phi</b> settles in 0.9 s"]
    s = json.loads((out / "summary.json").read_text())
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert s["checks"] == names and set(s["pass_rate_per_check"]) == set(names)
    assert [k for k in rows[0] if k.startswith("check.")] == [f"check.{n}" for n in names]
    for r in rows:
        assert r["passed"] == (r["check.phi stabilized"] and r["check.<b>phi</b> settles in 0.9 s"])
        # the added check is the scenario's rule: phi_settle_s <= 0.9 (a run that never settles fails it)
        settle = r["metric.phi_settle_s"]
        assert r["check.<b>phi</b> settles in 0.9 s"] == (settle is not None and settle <= 0.9)
    failed_checks = sum(r["passed"] is False for r in rows)
    assert 0 < failed_checks < len(rows)  # the grid spans both sides of the added check
    assert s["failed_checks"] == failed_checks and s["passed"] == len(rows) - failed_checks
    line = _last_progress(progress)
    assert f", {s['outcomes']['failed']} failed, {failed_checks} failed a check so far" in line


def test_the_sil_engine_judges_the_chosen_checks_too(tmp_path):
    spec = specs.parse('name = "c"\nscenario = "paper-3"\nengine = "sil"\n[checks]\nuse = ["phi stabilized"]\n'
                       '[fixed]\n"scenario.duration_s" = 0.4\n[[grid]]\nkey = "scenario.initial.phi_deg"\n'
                       'values = [-10.0]\n', "probe")
    result = run_sweep(spec, tmp_path, workers=1, plots=False)
    row = result.rows[0]
    assert [k for k in row if k.startswith("check.")] == ["check.phi stabilized"]
    assert row["passed"] is False  # 0.4 s: phi has not settled for good within the run


def test_use_all_judges_every_check_of_the_scenario():
    p = plan.make_plan(_spec('[checks]\nuse = "all"\n'))
    assert p.check_names == [c.name for c in scenario.load("paper-3").checks]
    assert plan.make_plan(_spec()).checks == () and plan.make_plan(_spec("[checks]\nuse = []\n")).checks == ()


@pytest.mark.parametrize("text, says", [
    ('[[checks]]\nname = "x"\n', "checks: a sweep's checks are a table: [checks] use = ["),
    ('[checks]\nuse = "some"\n', "checks.use: must be \"all\" or a list"),
    ('[checks]\nuse = ["phi stabilized", "phi stabilized"]\n', "checks.use: 'phi stabilized' named twice"),
    ('[checks]\nkeep = 1\n', "checks.keep: unknown key"),
])
def test_a_bad_checks_table_is_one_line(text, says):
    with pytest.raises(SpecError) as err:
        _spec(text)
    assert str(err.value).startswith("probe: " + says) and "\n" not in str(err.value)


@pytest.mark.parametrize("text, says", [
    ('[checks]\nuse = ["phi stabilised"]\n', "checks.use: scenario paper-3 has no check 'phi stabilised' (did you "
                                             "mean 'phi stabilized'?); its checks: 'velocity reaches V_d',"),
    ('[checks]\n[[checks.add]]\nname = "x"\nmetric = "phi_setle_s"\ncompare = "<"\nthreshold = 1.0\n',
     "checks.add[0].metric: unknown metric 'phi_setle_s' (did you mean 'phi_settle_s'?) (the sweep's [checks], "
     "over scenario paper-3)"),
    ('[checks]\nuse = ["phi stabilized"]\n[[checks.add]]\nname = "phi stabilized"\nmetric = "phi_settle_s"\n'
     'compare = "<"\nthreshold = 1.0\n', "duplicate check name 'phi stabilized'"),
])
def test_a_check_the_scenario_refuses_is_told_before_anything_runs(text, says, tmp_path):
    with pytest.raises(SpecError) as err:
        plan.make_plan(_spec(text), tmp_path)
    assert says in str(err.value) and "\n" not in str(err.value)
    assert not (tmp_path / "designs").exists()


def test_the_builtin_specs_state_their_checks():
    assert plan.make_plan(specs.load("roa")).checks == ()  # the outcome is the region of attraction's verdict
    for name in ("diameter", "monte-carlo"):
        assert specs.load(name).checks.use == ("velocity reaches V_d", "phi stabilized", "psi stabilized")


def test_a_known_deviation_fails_a_run_only_once_it_holds(tmp_path):
    """The one rule of every command (hil/contract/checks.py): KNOWN does not fail a run, XPASS does."""
    known = ('[checks]\n[[checks.add]]\nname = "phi settles in 0.9 s"\nmetric = "phi_settle_s"\ncompare = "<="\n'
             'threshold = 0.9\nknown = "a declared deviation"\n')
    rows = run_sweep(_spec(known), tmp_path, workers=1, plots=False).rows
    held = {r["scenario.initial.phi_deg"]: r["check.phi settles in 0.9 s"] for r in rows}
    assert held == {-40.0: False, -10.0: True, 0.0: True, 30.0: False}
    # failing as declared: passed; holding although declared known (an unexpected pass): not passed
    assert {r["scenario.initial.phi_deg"]: r["passed"] for r in rows} == {-40.0: True, -10.0: False, 0.0: False,
                                                                         30.0: True}
