"""The sanitizer probe (tests/ctools.py): it names the step that failed, and never skips in CI.

Failures are made real, not mocked: a compiler wrapper that fails at the
link step as a missing runtime does, and an address-space limit (ulimit -v)
under which ASan cannot map its shadow memory, one of the causes found for
a probe that fails on one machine and passes on another.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

import ctools

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed")


def wrapper(tmp_path, name: str, compiles: bool) -> str:
    """A `cc` that fails like a missing sanitizer runtime; with `compiles`, ``-c`` still goes to gcc."""
    path = tmp_path / name
    passthrough = 'case " $* " in *" -c "*) exec gcc "$@";; esac\n' if compiles else ""
    path.write_text("#!/bin/sh\n" + passthrough +
                    'echo "/usr/bin/ld: cannot find libasan_preinit.o: No such file or directory" >&2\n'
                    "exit 1\n")
    path.chmod(0o755)
    return str(path)


@needs_gcc
def test_gcc_passes_the_probe_here(tmp_path):
    probe = ctools.probe_sanitizers("gcc", tmp_path)
    assert probe.ok, probe.message()


@needs_gcc
def test_a_link_failure_is_named_with_its_output(tmp_path):
    cc = wrapper(tmp_path, "cc-nolink", compiles=True)
    probe = ctools.probe_sanitizers(cc, tmp_path)
    assert probe.stage == "link"
    assert "cannot find libasan_preinit.o" in probe.detail and "exit 1" in probe.detail
    assert probe.message().startswith(f"{cc} cannot link an ASan/UBSan program here:")


@needs_gcc
def test_a_compile_failure_is_named(tmp_path):
    cc = wrapper(tmp_path, "cc-nocompile", compiles=False)
    assert ctools.probe_sanitizers(cc, tmp_path).stage == "compile"


@needs_gcc
def test_a_run_failure_says_what_the_program_printed_and_the_environment(tmp_path):
    # A child process with a 4 GB address-space limit: ASan's shadow reservation fails.
    code = ("import json, resource, sys, pathlib; sys.path.insert(0, sys.argv[1]); import ctools; "
            "resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30)); "
            "p = ctools.probe_sanitizers('gcc', pathlib.Path(sys.argv[2])); "
            "print(json.dumps([p.stage, p.detail]))")
    out = subprocess.run([sys.executable, "-c", code, str(ctools.REPO / "tests"), str(tmp_path)],
                         capture_output=True, text=True, timeout=180, check=True).stdout
    stage, detail = json.loads(out)
    assert stage == "run"
    assert "AddressSanitizer" in detail and "ulimit -v" in detail, detail
    assert "RLIMIT_AS=4294967296" in detail and "vm.mmap_rnd_bits=" in detail, detail


@needs_gcc
@pytest.mark.parametrize("ci, outcome", [("1", pytest.fail.Exception), ("", pytest.skip.Exception)])
def test_a_failing_probe_fails_in_ci_and_skips_elsewhere(tmp_path, monkeypatch, ci, outcome):
    cc = wrapper(tmp_path, f"cc-ci-{ci or 'none'}", compiles=True)
    monkeypatch.setenv("CI", ci)
    with pytest.raises(outcome, match="cannot link an ASan/UBSan program here"):
        ctools.require_sanitizers(cc, tmp_path)


def test_ci_is_read_as_ci_runners_set_it(monkeypatch):
    for value, expected in (("1", True), ("true", True), ("", False), ("0", False), ("false", False)):
        monkeypatch.setenv("CI", value)
        assert ctools.in_ci() is expected, value
    monkeypatch.delenv("CI")
    assert ctools.in_ci() is False
    assert os.environ.get("CI") is None
