"""Build and run the C unit tests of the serial framer (firmware/codec).

The C program tests/c/test_serial_frame.c is compiled with the strict flags
under gcc and clang and must report every one of its tests passed; the codec
must also pass cppcheck and stay free of host headers.
"""
from __future__ import annotations

import re
import shutil
import subprocess

import pytest

import ctools

CODEC_SOURCES = sorted(ctools.FIRMWARE_CODEC.glob("pb_*.c"))
FRAMER_SOURCES = [ctools.FIRMWARE_CODEC / f for f in
                  ("pb_crc16.c", "pb_cobs.c", "pb_serial_frame.c")]
TEST_PROGRAM = ctools.TESTS_C / "test_serial_frame.c"
ALLOWED_INCLUDES = {"stdint.h", "stddef.h", "stdbool.h", "string.h"}
SUMMARY = re.compile(r"^(\d+) passed, (\d+) failed$")


def _compiler(cc: str) -> str:
    if shutil.which(cc) is None:
        pytest.skip(f"{cc} is not installed (on PATH); install it to run this test")
    return cc


@pytest.fixture(params=ctools.COMPILERS)
def cc(request) -> str:
    return _compiler(request.param)


def _expected_test_count() -> int:
    """How many tests main() runs: one PB_RUN per test function."""
    return len(re.findall(r"^\s*PB_RUN\(\w+\);", TEST_PROGRAM.read_text(), re.M))


def _assert_all_passed(proc: subprocess.CompletedProcess[bytes]) -> None:
    out = proc.stdout.decode()
    lines = out.splitlines()
    assert proc.returncode == 0, f"exit {proc.returncode}\n{out}{proc.stderr.decode()}"
    assert lines, "the test program printed nothing"
    m = SUMMARY.match(lines[-1])
    assert m, f"last line is not 'N passed, M failed': {lines[-1]!r}"
    expected = _expected_test_count()
    assert expected >= 20
    assert (int(m.group(1)), int(m.group(2))) == (expected, 0), out
    results = [ln for ln in lines[:-1] if ln.startswith(("PASS ", "FAIL "))]
    assert len(results) == expected and all(r.startswith("PASS ") for r in results), out


def test_c_unit_tests_pass(cc, tmp_path):
    exe = ctools.compile_c([*FRAMER_SOURCES, TEST_PROGRAM], tmp_path / f"test_serial_frame_{cc}",
                           cc=cc)
    _assert_all_passed(ctools.run(exe))


def test_c_unit_tests_pass_under_asan_and_ubsan(cc, tmp_path):
    ctools.require_sanitizers(cc, tmp_path)
    exe = ctools.compile_c([*FRAMER_SOURCES, TEST_PROGRAM], tmp_path / f"test_serial_frame_asan_{cc}",
                           cc=cc, extra_flags=(*ctools.SANITIZE_FLAGS, "-O1"))
    _assert_all_passed(ctools.run(exe, timeout=120.0))


def test_each_codec_file_and_header_compiles_on_its_own(cc, tmp_path):
    for src in CODEC_SOURCES:
        ctools.compile_c([src], tmp_path / f"{src.stem}.o", cc=cc, extra_flags=("-c",))
    for header in sorted(ctools.FIRMWARE_CODEC.glob("pb_*.h")):
        tu = tmp_path / f"only_{header.stem}.c"
        tu.write_text(f'#include "{header.name}"\n#include "{header.name}"\n'
                      "typedef int pb_not_empty;\n")
        ctools.compile_c([tu], tmp_path / f"only_{header.stem}.o", cc=cc, extra_flags=("-c",))


def test_codec_uses_only_freestanding_headers():
    assert CODEC_SOURCES, "no C sources in firmware/codec"
    for path in [*CODEC_SOURCES, *ctools.FIRMWARE_CODEC.glob("pb_*.h")]:
        system = set(re.findall(r'^\s*#\s*include\s*<([^>]+)>', path.read_text(), re.M))
        assert system <= ALLOWED_INCLUDES, f"{path.name} includes {system - ALLOWED_INCLUDES}"


def test_codec_objects_have_no_state_and_call_nothing_but_string_h(tmp_path):
    """No writable data (.data/.bss/common symbols) and no external calls
    except the codec's own functions and the <string.h> memory functions."""
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("nm (binutils) is not installed")
    cc = _compiler(ctools.available_compilers()[0] if ctools.available_compilers() else "gcc")
    allowed_external = {"memcpy", "memset", "memcmp", "memmove"}
    defined: set[str] = set()
    undefined: set[str] = set()
    for src in CODEC_SOURCES:
        obj = ctools.compile_c([src], tmp_path / f"{src.stem}.o", cc=cc, extra_flags=("-c",))
        proc = subprocess.run([nm, str(obj)], capture_output=True, text=True, timeout=30,
                              check=True)
        for line in proc.stdout.splitlines():
            kind, name = line.split()[-2:]
            assert kind not in "bBdDcCgGsS", f"{src.name}: writable symbol {name} ({kind})"
            (undefined if kind == "U" else defined).add(name)
    assert undefined - defined <= allowed_external, undefined - defined


def test_harness_reports_a_failing_test(tmp_path):
    """pb_test.h must turn a failed check into a FAIL line and exit 1."""
    cc = _compiler(ctools.available_compilers()[0] if ctools.available_compilers() else "gcc")
    src = tmp_path / "fails.c"
    src.write_text('#include "pb_test.h"\n'
                   "static void one_is_two(void) { PB_CHECK_EQ(1u, 2u); }\n"
                   "static void truth(void) { PB_CHECK(1); }\n"
                   "int main(void) { PB_RUN(one_is_two); PB_RUN(truth); return pb_test_summary(); }\n")
    proc = ctools.run(ctools.compile_c([src], tmp_path / "fails", cc=cc))
    lines = proc.stdout.decode().splitlines()
    assert proc.returncode == 1
    assert "FAIL one_is_two (1 checks failed)" in lines
    assert "PASS truth" in lines
    assert lines[-1] == "1 passed, 1 failed"


def test_compile_c_raises_with_compiler_stderr(tmp_path):
    cc = _compiler(ctools.available_compilers()[0] if ctools.available_compilers() else "gcc")
    src = tmp_path / "warns.c"
    src.write_text("int main(void) { int unused_variable_here; return 0; }\n")
    with pytest.raises(ctools.CompileError, match="unused_variable_here"):
        ctools.compile_c([src], tmp_path / "warns", cc=cc)


def test_compile_c_refuses_to_write_into_the_source_tree(tmp_path):
    with pytest.raises(ValueError, match="source tree"):
        ctools.compile_c([TEST_PROGRAM], ctools.TESTS_C / "test_serial_frame")
    assert not (ctools.TESTS_C / "test_serial_frame").exists()


def test_cppcheck_reports_nothing():
    if shutil.which("cppcheck") is None:
        pytest.skip("cppcheck is not installed; apt-get install cppcheck to run this check")
    cmd = ["cppcheck", "--enable=warning,style,performance,portability",
           "--error-exitcode=1", "--inline-suppr", "--quiet", "firmware/codec"]
    proc = subprocess.run(cmd, cwd=ctools.REPO, capture_output=True, text=True,
                          timeout=300, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stderr.strip() == "", proc.stderr
