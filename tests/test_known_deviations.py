"""Known deviations: a check declared ``known`` is KNOWN while it fails and XPASS once it holds (issue 17, §1).

One rule (hil/contract/checks.py) for ``pipebot hil``, ``reproduce``'s claim rows, ``faults``' verdicts, the
JUnit files and the pytest plug-in. paper-3's "torques converge within 0.02 s" is the built-in one
(docs/errata.md, E9): the first ``pipebot hil`` of a new user exits 0 and says why the check fails.
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

import ctools
from pipebot.hil.contract import checks
from pipebot.hil.contract.outcome import RunOutcome
from pipebot.hil.results.claims_table import table_lines
from pipebot.hil.results.metrics import CheckResult, evaluate
from pipebot.hil.results.result_files import SuiteRun, junit_suite
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.runners.claim_rows import Row
from pipebot.hil.runners.session import RunResult

CLI = [sys.executable, "-m", "pipebot.cli"]
TIMEOUT_S = 600
XPASS_SCENARIO = """
name = "known-but-holds"
duration_s = 0.5
[setpoint]
profile = [[0.0, 0.3]]
[[checks]]
name = "velocity reaches V_d"
metric = "v_settle_s"
compare = "<"
threshold = 0.5
known = "issue 99: thought too slow"
"""


def pipebot(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=TIMEOUT_S, cwd=cwd)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """A user's folder with a design (``pipebot design``): ``pipebot hil`` there builds into build/pipebot."""
    root = tmp_path_factory.mktemp("known")
    r = pipebot("design", cwd=root)
    assert r.returncode == 0, r.stderr
    return root


@pytest.fixture(scope="module")
def first_hil(work) -> tuple[subprocess.CompletedProcess, Path]:
    """A new user's first ``pipebot hil``: paper-3 over sil, every default."""
    r = pipebot("hil", "-o", "run", "--plots", "none", cwd=work)
    return r, work / "run"


def test_paper_3_torque_convergence_is_the_known_deviation_of_e9(first_hil):
    r, run = first_hil
    assert r.returncode == 0, r.stdout + r.stderr  # exit 1 before: the documented 0.074 s against 0.02 s
    line = next(ln for ln in r.stdout.splitlines() if "torques converge within 0.02 s" in ln)
    assert line.split()[0] == "KNOWN" and "known deviation: docs/errata.md E9" in line
    assert "checks: 6 pass, 1 known deviation (does not fail the run)" in r.stdout
    m = json.loads((run / "metrics.json").read_text())
    (late,) = [c for c in m["checks"] if c["metric"] == "tau_converge_s"]
    assert late["verdict"] == "KNOWN" and not late["passed"] and late["measured"] > 0.02
    assert late["known"].startswith("docs/errata.md E9")
    assert [c["verdict"] for c in m["checks"] if c is not late] == ["PASS"] * 6
    # the errata entry it names exists and says what was measured
    errata = (ctools.REPO / "docs" / "errata.md").read_text()
    assert re.search(r"^## E9\. .*0\.02", errata, re.M) and "0.074 s" in errata.split("## E9.")[1]


def test_junit_has_the_known_deviation_as_a_skipped_xfail_with_its_reason(first_hil):
    _, run = first_hil
    suite = ET.parse(run / "junit.xml").getroot()
    assert (suite.get("failures"), suite.get("skipped"), suite.get("errors")) == ("0", "1", "0")
    (case,) = [c for c in suite.iter("testcase") if c.find("skipped") is not None]
    skipped = case.find("skipped")
    assert case.get("name") == "torques converge within 0.02 s" and skipped.get("type") == "pytest.xfail"
    assert skipped.get("message").startswith("known deviation: docs/errata.md E9")
    assert "tau_converge_s = 0.074" in skipped.get("message")


def test_a_known_check_that_holds_is_an_unexpected_pass_and_exit_1(work):
    (work / "xpass.toml").write_text(XPASS_SCENARIO)
    r = pipebot("hil", "--scenario", "xpass.toml", "-o", "xpass", "--plots", "none", cwd=work)
    assert r.returncode == 1, r.stdout + r.stderr
    (line,) = [ln for ln in r.stdout.splitlines() if "velocity reaches V_d" in ln]
    assert line.split()[0] == "XPASS" and "unexpected pass, remove `known` (issue 99: thought too slow)" in line
    case = ET.parse(work / "xpass" / "junit.xml").getroot().find("testcase")
    assert case.find("failure").get("message").startswith("unexpected pass, remove `known`")
    assert json.loads((work / "xpass" / "metrics.json").read_text())["checks"][0]["verdict"] == "XPASS"


@pytest.mark.parametrize("value, says", [
    ('""', "checks[0].known: give the reason the check is known not to hold"),
    ('"   "', "checks[0].known: give the reason"),
    ("3", "checks[0].known: must be a string"),
    ('"line\\nbreak"', "checks[0].known: must be printable"),
])
def test_known_must_be_a_reason(work, value, says):
    (work / "bad.toml").write_text(XPASS_SCENARIO.replace('"issue 99: thought too slow"', value))
    r = pipebot("hil", "--scenario", "bad.toml", "-o", "bad", cwd=work)
    assert r.returncode == 2 and r.stdout == "" and r.stderr.count("\n") == 1, r.stderr
    assert says in r.stderr and "Traceback" not in r.stderr


def test_the_one_rule():
    assert [checks.verdict(held, known) for held in (True, False) for known in ("", "E9")] == \
        ["PASS", "XPASS", "FAIL", "KNOWN"]
    assert [checks.fails(v) for v in ("PASS", "FAIL", "KNOWN", "XPASS")] == [False, True, False, True]
    assert set(checks.VERDICTS) == {"PASS", "FAIL", "KNOWN", "XPASS"}
    # a missing metric fails, and so is KNOWN when declared
    (c,) = evaluate([checks.Check("late", "tau_converge_s", "<=", 0.02, "", known="E9")], {"tau_converge_s": None})
    assert c.verdict == "KNOWN" and not c.fails and c.note == "known deviation: E9"
    assert CheckResult.from_dict(c.as_dict()) == c and c.as_dict()["verdict"] == "KNOWN"


def test_a_run_with_a_known_failure_passes_and_one_with_an_unexpected_pass_does_not(tmp_path):
    def run(*results: CheckResult) -> RunResult:
        return RunResult(tmp_path, "sil", RunOutcome(), {}, list(results), [])

    ok = CheckResult("v", "", "v_settle_s", "<", 0.1, 0.5, True)
    known = CheckResult("late", "", "tau_converge_s", "<=", 0.074, 0.02, False, "E9")
    xpass = CheckResult("late", "", "tau_converge_s", "<=", 0.01, 0.02, True, "E9")
    fail = CheckResult("late", "", "tau_converge_s", "<=", 0.074, 0.02, False)
    assert run(ok, known).passed and not run(ok, xpass).passed and not run(ok, fail).passed
    suite = junit_suite(SuiteRun("s", [ok, known, xpass, fail], None, 0.1))
    assert (suite.get("failures"), suite.get("skipped")) == ("2", "1")
    assert [[e.tag for e in case if e.tag != "system-out"] for case in suite] == [[], ["skipped"], ["failure"],
                                                                                  ["failure"]]


def test_claim_rows_follow_the_same_rule():
    known = Row("paper-3: late", "<= 0.02 s", {"float model": "0.075", "sil": "0.074"},
                {"float model": False, "sil": False}, known="docs/errata.md E9")
    assert known.verdict == "known deviation" and not known.fails
    assert known.verdicts() == {"float model": "KNOWN", "sil": "KNOWN"}
    holds = Row("paper-3: late", "<= 0.02 s", {"sil": "0.01"}, {"sil": True}, known="docs/errata.md E9")
    assert holds.verdict == "unexpected pass" and holds.fails
    plain = Row("paper-3: late", "<= 0.02 s", {"sil": "0.074"}, {"sil": False})
    assert plain.verdict == "does not hold" and plain.fails
    table = {"columns": ["float model", "sil"], "rows": [known.as_dict(), holds.as_dict()], "bit_identical": {},
             "errors": {}, "notes": []}
    lines = table_lines(table)
    assert "float: 0.075 known; sil: 0.074 known" in " ".join(lines)
    assert any(ln.startswith("known deviation: paper-3: late (docs/errata.md E9)") for ln in lines)
    assert any(ln.startswith("unexpected pass: paper-3: late holds although declared known") for ln in lines)


def test_the_built_in_declaration_is_paper_3s_convergence_only():
    declared = {(n, c.name): c.known for n in scenarios.builtin_names() for c in scenarios.load(n).checks if c.known}
    assert list(declared) == [("paper-3", "torques converge within 0.02 s")]
    assert all(v.startswith("docs/errata.md E9") for v in declared.values())


PLUGIN_TESTS = """
HOLDS = {"name": "holds", "duration_s": 0.5, "setpoint": {"profile": [[0.0, 0.3]]},
         "checks": [{"name": "fast", "metric": "v_settle_s", "compare": "<", "threshold": 0.5, "known": "issue 99"}]}

def test_known_is_not_a_failure(pipebot_hil):
    r = pipebot_hil("paper-3")
    assert r.passed and r.failed_checks == [] and [c.name for c in r.known_checks] == ["torques converge within 0.02 s"]

def test_unexpected_pass_fails(pipebot_hil):
    r = pipebot_hil(HOLDS)
    assert r.passed, r.summary()
"""


def test_the_plugin_treats_known_as_passing_and_xpass_as_failing(pytester: pytest.Pytester, tmp_path, monkeypatch):
    monkeypatch.delenv("PYTEST_DISABLE_PLUGIN_AUTOLOAD", raising=False)  # found by its entry point, as a user's
    pytester.makepyfile(test_known=PLUGIN_TESTS)
    result = pytester.runpytest("-p", "no:cacheprovider", "-p", "no:hypothesispytest",
                                "-W", "ignore::pytest.PytestAssertRewriteWarning", f"--pipebot-out={tmp_path / 'out'}")
    result.assert_outcomes(passed=1, failed=1)
    result.stdout.fnmatch_lines(["*XPASS fast: v_settle_s = * (needs < 0.5); unexpected pass, remove `known` (issue 99)*"])


pytest_plugins = ["pytester"]
