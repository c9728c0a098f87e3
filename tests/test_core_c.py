"""The control core's C unit tests (tests/c/test_core.c), under gcc and clang, plain and sanitized."""
from __future__ import annotations

import shutil

import pytest

import ctools

CORE = ctools.REPO / "firmware" / "core"
PROGRAM = ctools.TESTS_C / "test_core.c"
SOURCES = [PROGRAM, CORE / "pb_control.c"]


@pytest.fixture(params=ctools.COMPILERS)
def cc(request) -> str:
    if shutil.which(request.param) is None:
        pytest.skip(f"{request.param} is not installed; install it to run this test")
    return request.param


def test_core_unit_tests_pass(cc, tmp_path):
    exe = ctools.compile_c(SOURCES, tmp_path / "test_core", cc=cc, include_dirs=(CORE, ctools.TESTS_C))
    assert ctools.assert_all_passed(ctools.run(exe), PROGRAM) >= 12


def test_core_unit_tests_pass_under_asan_and_ubsan(cc, tmp_path):
    """extreme_coefficients_and_inputs_do_not_overflow is only a proof with UBSan watching."""
    ctools.require_sanitizers(cc, tmp_path)
    exe = ctools.compile_c(SOURCES, tmp_path / "test_core_san", cc=cc, include_dirs=(CORE, ctools.TESTS_C),
                           extra_flags=(*ctools.SANITIZE_FLAGS, "-O1"))
    ctools.assert_all_passed(ctools.run(exe, timeout=120.0), PROGRAM)


def test_core_is_integer_only_and_has_no_state(tmp_path):
    """No float/double in the core's text, and no writable data in its object."""
    for path in CORE.glob("pb_control.*"):
        text = path.read_text()
        assert "float" not in text and "double" not in text, path.name
    if shutil.which("nm") is None:
        pytest.skip("nm (binutils) is not installed")
    import subprocess
    obj = ctools.compile_c([CORE / "pb_control.c"], tmp_path / "pb_control.o", include_dirs=(CORE,),
                           extra_flags=("-c",))
    syms = subprocess.run(["nm", str(obj)], capture_output=True, text=True, timeout=30, check=True).stdout
    kinds = {line.split()[-2] for line in syms.splitlines()}
    assert not kinds & set("bBdDcC"), syms
    undefined = {line.split()[-1] for line in syms.splitlines() if line.split()[-2] == "U"}
    assert undefined <= {"memset", "memcpy"}, undefined
