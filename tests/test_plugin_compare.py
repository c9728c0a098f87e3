"""The plug-in's baselines (pipebot/pytest_plugin/baseline.py, docs/plugin.md): ``result.assert_matches``.

A user's test file in a pytester session of its own: a run against a baseline folder made from an earlier run
(passes), a run of another initial angle against it (fails, the message names what differs), sil against
serial inside one test (passes: the same torques), a missing baseline (says how to make one), a bad ``tol``
(the one line of ``pipebot compare --tol``).
"""
from __future__ import annotations

from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

QUIET = ("-p", "no:cacheprovider", "-p", "no:hypothesispytest")

USER_TESTS = """
import shutil
from pathlib import Path

import pytest

SHORT = {"name": "short", "duration_s": 0.2, "setpoint": {"profile": [[0.0, 0.3]]},
         "initial": {"phi_deg": -6.0, "psi_deg": 4.0}}
BASELINE = Path(__file__).parent / "baselines" / "short"


def test_1_make_the_baseline(pipebot_hil):
    r = pipebot_hil(SHORT)
    shutil.copytree(r.folder, BASELINE)


def test_2_matches_the_baseline(pipebot_hil):
    c = pipebot_hil(SHORT).assert_matches(BASELINE)
    assert c.ok and c.differences == 0


def test_3_another_angle_does_not(pipebot_hil):
    pipebot_hil(SHORT, initial={"phi_deg": -5.0}).assert_matches(BASELINE)


def test_4_within_a_tolerance_it_does(pipebot_hil):
    r = pipebot_hil(SHORT, initial={"phi_deg": -5.0})
    r.assert_matches(BASELINE, tol={"signals": {"abs": 0.2}, "metrics": {"abs": 2.0},
                                    "frames": {"compare": False}})


def test_5_serial_gives_the_run_of_sil(pipebot_hil):
    sil = pipebot_hil(SHORT, transport="sil")
    serial = pipebot_hil(SHORT, transport="serial")
    c = serial.assert_matches(sil)
    assert {r["name"]: (r["a"], r["b"]) for r in c.pairs[0].info}["transport"] == ("serial", "sil")
    assert serial.compare(sil).ok


def test_6_no_baseline(pipebot_hil, tmp_path):
    pipebot_hil(SHORT).assert_matches(tmp_path / "nothing-here")


def test_7_bad_tol(pipebot_hil):
    pipebot_hil(SHORT).assert_matches(BASELINE, tol={"signals": {"phi_deg": {"abs": 1e-6}}})
"""


@pytest.fixture(autouse=True)
def autoload(monkeypatch: pytest.MonkeyPatch) -> None:
    """The inner session finds the plug-in by its entry point, as a user's does."""
    monkeypatch.delenv("PYTEST_DISABLE_PLUGIN_AUTOLOAD", raising=False)


def test_assert_matches_compares_with_a_baseline_and_between_transports(pytester: pytest.Pytester,
                                                                        tmp_path_factory):
    out = tmp_path_factory.mktemp("pipebot-out")
    pytester.makepyfile(test_baseline=USER_TESTS)
    pytester.makeini("[pytest]\n")
    result = pytester.runpytest(*QUIET, "-W", "ignore::pytest.PytestAssertRewriteWarning", f"--pipebot-out={out}")
    result.assert_outcomes(passed=4, failed=3)
    text = result.stdout.str()
    baseline = Path(pytester.path) / "baselines" / "short"
    assert (baseline / "metrics.json").is_file()
    # the differing rows, as the table shows them: the angle's signal from t = 0, the peak angle metric
    result.stdout.fnmatch_lines(["*AssertionError: * difference(s) beyond tolerance (defaults (exact)); A *",
                                 "*| phi_rad | 0.0174533 | 0 | * | DIFFERS |*",
                                 "*| phi_peak_deg | 5 | 6 | -1 | exact | DIFFERS |*"])
    section = text[text.index("test_3_another_angle_does_not"):text.index("test_6_no_baseline")]
    assert "| v_ref_mps |" not in section  # rows that agree are left out of the message
    result.stdout.fnmatch_lines(["*AssertionError: no baseline at */nothing-here: to make this run the baseline, "
                                 "copy its folder there (cp -r * *)"])
    result.stdout.fnmatch_lines(["*_ test_7_bad_tol[[]sil[]] _*",
                                 "tol: signals.phi_deg: unknown key (did you mean 'phi_rad'?)"])
