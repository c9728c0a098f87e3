"""Paper-1..3 over serial and over CAN against an ASan+UBSan build of the host firmware.

The host program is built with the Makefile and ctools.STRICT_FLAGS +
SANITIZE_FLAGS + -O1 (hostfw.build_host, variant "sanitized") by clang into
a tmp folder, and hil.runners.session.run drives it exactly as ``pipebot
hil`` does (the pty, or the socketcand hub with the program as its second
client). The sanitizers write their reports to files (ASAN_OPTIONS and
UBSAN_OPTIONS log_path, inherited by the firmware process), so nothing is
lost in the firmware's stderr pipe; LeakSanitizer reports at the program's
exit, which SIGTERM reaches (pb_host_main.c stops its loop and returns).
clang, not gcc: gcc 12's libubsan, linked beside libasan, ignores
UBSAN_OPTIONS log_path and writes its reports to stderr (tried here: the
report of a signed overflow never reached the file), and the firmware's
stderr is a pipe nobody reads after the start-up line. clang's runtime
honours it. (With -fno-sanitize-recover=all a UB report also stops the
firmware, which would end the run with an error; the log catches what
happens at exit too, and says what it was.)

Each run must complete all its steps without error, give the torques of the
sil run bit for bit and the same check verdicts (paper-3 has one claim that
does not hold on any transport: README), and leave no sanitizer report.
A first test shows the log files do catch a report here.
"""
from __future__ import annotations

import csv
import shutil
import subprocess

import pytest

import ctools
import hostfw
from pipebot.designer.firmware_build import Artifacts, build_firmware
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.runners.session import TransportOptions, run

SCENARIOS = ("paper-1", "paper-2", "paper-3")
CC = "clang"
TORQUES = ("tau1_Nm", "tau2_Nm", "tau3_Nm")


def sanitizer_env(log_dir) -> dict[str, str]:
    """ASan/LSan/UBSan options that send every report to files log_dir/{asan,ubsan}.PID."""
    return {
        "ASAN_OPTIONS": f"log_path={log_dir}/asan:detect_leaks=1:abort_on_error=0:halt_on_error=1",
        "UBSAN_OPTIONS": f"log_path={log_dir}/ubsan:halt_on_error=1:print_stacktrace=1",
    }


def reports(log_dir) -> dict[str, str]:
    return {p.name: p.read_text(errors="replace") for p in sorted(log_dir.glob("*san.*"))}


@pytest.fixture(scope="module")
def sanitized(paper_design, tmp_path_factory) -> Artifacts:
    root = tmp_path_factory.mktemp("fw-asan")
    try:
        program, gen = hostfw.build_host(paper_design.doc, root, variant="sanitized", cc=CC)
    except hostfw.BuildSkipped as exc:
        pytest.skip(str(exc))
    return Artifacts(program, root / "no-sil-library", gen, regenerated=True)


@pytest.fixture(scope="module")
def sil_runs(paper_design, tmp_path_factory):
    if shutil.which("gcc") is None:
        pytest.skip("gcc is not installed")
    art = build_firmware(paper_design.doc, tmp_path_factory.mktemp("fw-sil"), "gcc", targets=("sil",))
    return {name: run(paper_design.doc, scenarios.load(name), art, TransportOptions(transport="sil"),
                      tmp_path_factory.mktemp(f"sil-{name}"), plot=False, progress=False)
            for name in SCENARIOS}


def torques(folder) -> list[tuple[str, ...]]:
    with open(folder / "trajectories.csv", newline="") as f:
        return [tuple(row[c] for c in TORQUES) for row in csv.DictReader(f)]


def test_the_sanitizer_log_files_catch_a_report(tmp_path, monkeypatch):
    """The same options on a program that leaks and overflows: both reports land in the log folder."""
    if shutil.which(CC) is None:
        pytest.skip(f"{CC} is not installed")
    ctools.require_sanitizers(CC, tmp_path)
    src = tmp_path / "bad.c"
    src.write_text("#include <stdlib.h>\n#include <limits.h>\n"
                   "int main(int argc, char **argv) { (void)argv; char *p = malloc(8); p[0] = 1;\n"
                   "  if (argc > 1) { int x = INT_MAX; x += argc; return x; } return 0; }\n")
    exe = ctools.compile_c([src], tmp_path / "bad", cc=CC, include_dirs=(),
                           extra_flags=(*ctools.SANITIZE_FLAGS, "-O0", "-Wno-error"))
    logs = tmp_path / "logs"
    logs.mkdir()
    for k, v in sanitizer_env(logs).items():
        monkeypatch.setenv(k, v)
    leak = subprocess.run([str(exe)], capture_output=True, timeout=60, check=False)
    assert leak.returncode != 0 and leak.stderr == b""
    assert any("LeakSanitizer: detected memory leaks" in t for t in reports(logs).values()), reports(logs)
    for p in logs.iterdir():
        p.unlink()
    ub = subprocess.run([str(exe), "x"], capture_output=True, timeout=60, check=False)
    assert ub.returncode != 0
    assert any("signed integer overflow" in t for t in reports(logs).values()), reports(logs)


@pytest.mark.parametrize("transport", ["serial", "can"])
@pytest.mark.parametrize("name", SCENARIOS)
def test_paper_scenario_against_the_sanitized_firmware(name, transport, sanitized, sil_runs, paper_design,
                                                       tmp_path, monkeypatch):
    logs = tmp_path / "sanitizer-logs"
    logs.mkdir()
    for k, v in sanitizer_env(logs).items():
        monkeypatch.setenv(k, v)  # the firmware process inherits them
    sc = scenarios.load(name)
    r = run(paper_design.doc, sc, sanitized, TransportOptions(transport=transport), tmp_path / "run",
            plot=False, progress=False)
    ref = sil_runs[name]
    assert r.outcome.error is None, r.outcome.error
    steps = round(sc.duration_s * float(paper_design.doc["sampled"]["rate_hz"]))
    assert r.outcome.steps_done == ref.outcome.steps_done == steps
    assert [(c.name, c.passed) for c in r.checks] == [(c.name, c.passed) for c in ref.checks]
    if name != "paper-3":  # paper-3's 0.02 s convergence claim fails everywhere (README)
        assert r.passed
    got, want = torques(r.folder), torques(ref.folder)
    assert len(got) == steps and got == want
    # The run is over and the firmware stopped (SIGTERM: it exits, LeakSanitizer runs): no report at all.
    assert reports(logs) == {}, reports(logs)
