"""The pytest plug-in (pipebot/pytest_plugin, docs/plugin.md), run as a user runs it.

examples/ goes through a real ``python -m pytest`` found by the installed entry point (no ``-p``), over sil
and can with ``--junitxml``; marker selection, bad options and the factory's result run in pytester
sessions of their own. All share one ``--pipebot-out``, so the firmware is compiled once for the module.
"""
from __future__ import annotations

import importlib.metadata
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

import ctools
from pipebot.hil.results.run_folder import safe_slug
from pipebot.pytest_plugin.firmware import pil_missing

pytest_plugins = ["pytester"]

TIMEOUT_S = 300.0
QUIET = ("-p", "no:cacheprovider", "-p", "no:hypothesispytest")
"""For the inner sessions: no cache to write, and not hypothesis's plug-in (its summary costs seconds)."""


@pytest.fixture(autouse=True)
def autoload(monkeypatch: pytest.MonkeyPatch) -> None:
    """The inner sessions find the plug-in by its entry point, as a user's do (not by ``-p``)."""
    monkeypatch.delenv("PYTEST_DISABLE_PLUGIN_AUTOLOAD", raising=False)


@pytest.fixture(scope="module")
def out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("pipebot-out")


@pytest.fixture(scope="module")
def examples_run(out: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess, Path]:
    xml = tmp_path_factory.mktemp("junit") / "examples.xml"
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_DISABLE_PLUGIN_AUTOLOAD"}  # the entry point loads it
    proc = subprocess.run([sys.executable, "-m", "pytest", *QUIET, "-rs", "examples/",
                           "--pipebot-transport", "sil,can", f"--pipebot-out={out}", f"--junitxml={xml}"],
                          cwd=ctools.REPO, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
    return proc, xml


def _cases(xml: Path) -> dict[str, ET.Element]:
    return {tc.get("name"): tc for tc in ET.parse(xml).getroot().iter("testcase")}


def _props(tc: ET.Element) -> list[tuple[str, str]]:
    return [(p.get("name"), p.get("value")) for p in tc.iter("property")]


def test_the_entry_point_names_the_plugin():
    eps = {ep.name: ep.value for ep in importlib.metadata.entry_points(group="pytest11")}
    assert eps.get("pipebot") == "pipebot.pytest_plugin"


def test_examples_pass_over_sil_and_can_with_one_marker_skip(examples_run):
    proc, xml = examples_run
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    suite = ET.parse(xml).getroot().find("testsuite")
    # 4 tests over 2 transports, one of them sil-only by its marker, and one test of the design alone
    counts = {k: int(suite.get(k)) for k in ("tests", "failures", "errors", "skipped")}
    assert counts == {"tests": 9, "failures": 0, "errors": 0, "skipped": 1}
    skipped = _cases(xml)["test_paper_iteration_3_velocity_claim[can]"].find("skipped")
    assert "pipebot_transports('sil'): not over can" in skipped.get("message")


def test_every_junit_case_carries_the_design_hash_and_its_transport(examples_run, paper_design):
    proc, xml = examples_run
    ran = {name: tc for name, tc in _cases(xml).items() if tc.find("skipped") is None}
    over = [n for n in ran if n.endswith(("[sil]", "[can]"))]
    assert len(over) == 7
    for name in over:
        transport = name[name.index("[") + 1:-1]
        assert _props(ran[name]) == [("pipebot_design_hash", paper_design.hash), ("pipebot_transport", transport)]
    assert _props(ran["test_design_is_stable_at_the_firmware_rate"]) == [("pipebot_design_hash", paper_design.hash)]


def test_each_run_has_its_own_folder(examples_run, out):
    runs = out / "runs" / safe_slug("examples/test_my_controller.py", 120)
    folders = sorted(p.parent.name for p in runs.rglob("metrics.json"))
    # 3 tests over sil and can, and paper-3 over sil
    assert folders == ["1-gentle-tilt-can"] * 3 + ["1-gentle-tilt-sil"] * 3 + ["1-paper-3-sil"]


MARKED = """
import pytest

@pytest.mark.pipebot_transports("sil", "can")
def test_only(pipebot_transport):
    assert pipebot_transport in ("sil", "can")

@pytest.mark.pipebot_skip_transports("serial")
class TestSkipped:
    def test_skip(self, pipebot_transport):
        assert pipebot_transport != "serial"

def test_all(pipebot_transport):
    pass

@pytest.mark.parametrize("pipebot_transport", ["can"], indirect=True)
def test_own(pipebot_transport):
    assert pipebot_transport == "can"

def test_untouched():
    pass
"""


def test_markers_select_and_skip_transports_with_a_reason(pytester: pytest.Pytester):
    pytester.makepyfile(test_marked=MARKED)
    result = pytester.runpytest(*QUIET, "-rs", "--pipebot-transport", "serial,sil,can,pil")
    outcomes = {r.nodeid.split("::", 1)[1]: r.outcome
                for r in result.reprec.getreports("pytest_runtest_logreport") if r.when == "call" or r.skipped}
    missing = pil_missing()  # pil runs where QEMU and the ARM toolchain are, and is skipped saying why elsewhere
    pil = "skipped" if missing else "passed"
    assert outcomes == {
        "test_only[serial]": "skipped", "test_only[sil]": "passed", "test_only[can]": "passed",
        "test_only[pil]": "skipped",
        "TestSkipped::test_skip[serial]": "skipped", "TestSkipped::test_skip[sil]": "passed",
        "TestSkipped::test_skip[can]": "passed", "TestSkipped::test_skip[pil]": pil,
        "test_all[serial]": "passed", "test_all[sil]": "passed", "test_all[can]": "passed", "test_all[pil]": pil,
        "test_own[can]": "passed", "test_untouched": "passed"}
    result.stdout.fnmatch_lines(["*@pytest.mark.pipebot_transports('sil', 'can'): not over serial",
                                 "*@pytest.mark.pipebot_skip_transports: not over serial"])
    if missing:
        result.stdout.fnmatch_lines([f"SKIPPED [[]1[]] test_marked.py:9: {missing}",
                                     f"SKIPPED [[]1[]] test_marked.py:12: {missing}"])


def test_a_marker_naming_no_transport_is_a_one_line_collection_error(pytester: pytest.Pytester):
    pytester.makepyfile(test_bad="""
import pytest

@pytest.mark.pipebot_transports("sil", "cann")
def test_x(pipebot_transport):
    pass
""")
    result = pytester.runpytest(*QUIET)
    assert result.ret == pytest.ExitCode.INTERRUPTED  # a collection error stops the session
    result.stdout.fnmatch_lines(["test_bad.py::test_x: @pytest.mark.pipebot_transports('sil', 'cann'): 'cann' is "
                                 "not a transport; name one or more of sil, serial, can, pil, socketcan"])
    assert "Traceback" not in result.stdout.str() and "pytest_plugin" not in result.stdout.str()


@pytest.mark.parametrize("args, line", [
    (["--pipebot-transport", "sil,cann"],
     "ERROR: --pipebot-transport sil,cann: 'cann' is not a transport; choose from sil, serial, can, pil, socketcan"),
    (["--pipebot-transport", "sil,"], "ERROR: --pipebot-transport 'sil,': give a comma list of *"),
    (["--pipebot-cc", "tcc"], "ERROR: --pipebot-cc tcc: choose gcc or clang"),
    (["--pipebot-preset", "nope"], "ERROR: --pipebot-preset nope: preset 'nope' does not exist; choose one of: *"),
    (["--pipebot-config", "missing.toml"], "ERROR: --pipebot-config missing.toml: missing.toml: no such config file*"),
    (["--pipebot-config", "c.toml", "--pipebot-preset", "paper"], "ERROR: --pipebot-config and --pipebot-preset: *"),
    (["--pipebot-out", "c.toml"], "ERROR: --pipebot-out c.toml: exists and is not a folder"),
])
def test_a_bad_option_is_one_line_and_a_usage_error(pytester: pytest.Pytester, args, line):
    pytester.makefile(".toml", c="[robot]\n")
    pytester.makepyfile(test_x="def test_x(pipebot_transport):\n    pass\n")
    result = pytester.runpytest(*QUIET, *args)
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    lines = [ln for ln in result.errlines if ln.strip()]
    assert len(lines) == 1, lines
    result.stderr.fnmatch_lines([line])


def test_a_compiler_named_but_not_installed_is_a_usage_error(pytester: pytest.Pytester, monkeypatch):
    monkeypatch.setenv("PATH", str(pytester.mkdir("empty")))  # no clang (nor anything else) on PATH
    pytester.makepyfile(test_x="def test_x(pipebot_transport):\n    pass\n")
    result = pytester.runpytest(*QUIET, "--pipebot-cc", "clang")
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    assert [ln for ln in result.errlines if ln.strip()] == [
        "ERROR: --pipebot-cc clang: clang is not installed (apt-get install clang)"]


FACTORY = """
import numpy as np
import pytest
from pipebot.pytest_plugin.result import HilResult

SHORT = {"name": "short", "duration_s": 0.05, "setpoint": {"profile": [[0.0, 0.4]]}, "initial": {"phi_deg": 5.0}}

def test_result(pipebot_hil, pipebot_design):
    r = pipebot_hil(SHORT)
    assert isinstance(r, HilResult) and r.transport == "sil" and r.design_hash == pipebot_design.hash
    assert len(r.trajectory["t"]) == 50 and r.trajectory["t"][1] == pytest.approx(1e-3)
    assert r.units == {"t": "s", "v": "m/s", "phi": "rad", "phidot": "rad/s", "psi": "rad", "psidot": "rad/s",
                       "tau1": "N*m", "tau2": "N*m", "tau3": "N*m", "v_ref": "m/s", "firmware_state": "",
                       "firmware_reason": ""}
    assert r.trajectory["phi"][0] == pytest.approx(np.radians(5.0))
    assert r.checks == [] and r.metrics["tau_peak_Nm"] > 0 and (r.folder / "can.log").exists()
    names = {f.name for f in r.frames}
    assert {"IMU", "WHEELS", "SETPOINT", "SYNC", "TORQUE", "STATUS"} <= names and None not in names
    status = r.messages("STATUS")[-1]
    assert status.direction == "from_firmware" and status.signals["STATE"] == "RUN"
    imu = r.messages("IMU")
    assert imu[0].t_s == 0 and imu[0].signals["PHI"] == pytest.approx(np.radians(5.0), abs=3.1e-5)
    assert [f.t_s for f in imu] == pytest.approx(list(r.trajectory["t"]))

def test_overrides_merge_into_a_builtin(pipebot_hil):
    r = pipebot_hil("paper-3", duration_s=0.02, initial={"phi_deg": -4.0})
    assert r.scenario.name == "paper-3" and r.scenario.initial.phi_deg == -4.0 and r.scenario.initial.psi_deg == -25.0
    assert len(r.trajectory["t"]) == 20 and len(r.checks) == 7

def test_pil_gives_the_torques_of_sil(pipebot_hil, request):
    sil = pipebot_hil(SHORT)
    pil = pipebot_hil(SHORT, transport="pil")  # skipped here where QEMU or the ARM toolchain is missing
    assert pil.transport == "pil" and pil.folder.name == "2-short-pil"
    for i in (1, 2, 3):
        assert np.array_equal(sil.trajectory[f"tau{i}"], pil.trajectory[f"tau{i}"])
    assert ("pipebot_transport", "pil") in request.node.user_properties

def test_bad_key(pipebot_hil):
    pipebot_hil(dict(SHORT, initail={"phi_deg": 1.0}))

def test_bad_fault(pipebot_hil):
    pipebot_hil(SHORT, faults=[{"kind": "silent", "sensor": "gps"}])

def test_bad_transport(pipebot_hil):
    pipebot_hil(SHORT, transport="usb")
"""


def test_the_factory_returns_the_run_and_refuses_bad_input_in_one_line(pytester: pytest.Pytester, out):
    pytester.makepyfile(test_factory=FACTORY)
    pytester.makeini("[pytest]\n")  # the rootdir, which names the run folders: runs/test_factory.py/...
    # a run folder an earlier session left where test_result's first run goes: replaced, not mixed with
    stale = out / "runs" / "test_factory.py" / safe_slug("test_result[sil]", 120) / "1-short-sil"
    stale.mkdir(parents=True)
    (stale / "metrics.json").write_text("{}")
    (stale / "fig4.png").write_text("an earlier run's")
    # in-process: after other tests imported designer, pytest warns that it cannot rewrite it; that warnings
    # section would stand between the failures and the summary that the consecutive match below expects
    result = pytester.runpytest(*QUIET, "-W", "ignore::pytest.PytestAssertRewriteWarning", f"--pipebot-out={out}")
    pil = pil_missing()
    result.assert_outcomes(passed=2 if pil else 3, failed=3, skipped=1 if pil else 0)
    # each failure's report is its one line
    result.stdout.fnmatch_lines([
        "*_ test_bad_key[[]sil[]] _*", "scenario dict: initail: unknown key (did you mean 'initial'?)",
        "*_ test_bad_fault[[]sil[]] _*", "scenario dict: faults[[]0[]].sensor: must be one of imu, wheels, got 'gps'",
        "*_ test_bad_transport[[]sil[]] _*", "pipebot_hil(transport='usb'): choose one of sil, serial, can, pil, socketcan",
        "*= short test summary info =*"], consecutive=True)
    assert sorted(p.name for p in stale.iterdir()) == ["can.asc", "can.log", "junit.xml", "metrics.json",
                                                      "trajectories.csv"]
