"""The socketcand protocol in C (firmware/ports/posix/pb_socketcand_proto.c), on its own.

tests/c/test_socketcand_proto.c is compiled with the strict flags under gcc
and clang, plain and with ASan/UBSan, and must report every test passed;
deliberate mutations of the parser and the writer must make the tests that
guard them fail. The protocol file must stay pure: no header beyond the
freestanding ones and <string.h>, no writable state, no call but the
<string.h> functions, and it builds for the Cortex-M as well (it is not in
that image, but nothing in it is host-only).
"""
from __future__ import annotations

import re
import shutil
import subprocess

import pytest

import ctools

POSIX = ctools.REPO / "firmware" / "ports" / "posix"
PROTO = POSIX / "pb_socketcand_proto.c"
PROGRAM = ctools.TESTS_C / "test_socketcand_proto.c"
INCLUDES = (POSIX, ctools.TESTS_C)
PURE_INCLUDES = {"stdint.h", "stddef.h", "stdbool.h", "string.h"}


@pytest.fixture(params=ctools.COMPILERS)
def cc(request) -> str:
    if shutil.which(request.param) is None:
        pytest.skip(f"{request.param} is not installed; install it to run this test")
    return request.param


def _results(proc: subprocess.CompletedProcess[bytes]) -> dict[str, bool]:
    lines = proc.stdout.decode().splitlines()
    assert lines, f"the test program printed nothing (exit {proc.returncode}) {proc.stderr.decode()}"
    assert re.match(ctools.SUMMARY_LINE, lines[-1]), lines[-1]
    return {ln.split()[1]: ln.startswith("PASS ") for ln in lines if ln.startswith(("PASS ", "FAIL "))}


def test_c_unit_tests_pass(cc, tmp_path):
    exe = ctools.compile_c([PROTO, PROGRAM], tmp_path / f"test_socketcand_proto_{cc}", cc=cc,
                           include_dirs=INCLUDES)
    assert ctools.assert_all_passed(ctools.run(exe), PROGRAM) >= 20


def test_c_unit_tests_pass_under_asan_and_ubsan(cc, tmp_path):
    ctools.require_sanitizers(cc, tmp_path)
    exe = ctools.compile_c([PROTO, PROGRAM], tmp_path / f"test_socketcand_proto_asan_{cc}", cc=cc,
                           include_dirs=INCLUDES, extra_flags=(*ctools.SANITIZE_FLAGS, "-O1"))
    ctools.assert_all_passed(ctools.run(exe, timeout=120.0), PROGRAM)


# Each mutation is a plausible bug; the tests named must catch it.
MUTATIONS = [
    ("extended = (tok[1].n == 8u);", "extended = (tok[1].n >= 7u);",
     {"eight_id_digits_make_an_extended_id_and_fewer_a_standard_one"}),
    ("if (id > (extended ? EFF_MASK : SFF_MASK)) {", "if (id > EFF_MASK) {",
     {"ids_out_of_range_or_not_hex_are_bad"}),
    ("if (tok[3].n % 2u != 0u || tok[3].n > 2u * sizeof data) {", "if (tok[3].n > 2u * sizeof data) {",
     {"odd_or_non_hex_data_is_bad"}),
    ("    return before > 0u && after > 0u;", "    return true;", {"bad_timestamps_are_bad"}),
    ("        } else if (S->elem_len < sizeof S->elem) {", "        } else if (S->elem_len <= sizeof S->elem - 2u) {",
     {"an_element_of_exactly_the_maximum_is_kept"}),
    ("                S->bad_pending++; /* a '>' without its '<' ends a run of garbage */\n", "",
     {"a_close_without_an_open_ends_a_run_of_garbage"}),
    ("            S->bad_pending++; /* the element so far is broken: start again here */\n", "",
     {"an_open_inside_an_element_drops_the_part_before_it"}),
    ("(id > SFF_MASK) ? 8u : 3u", "(id > 0xFFFu) ? 8u : 3u",
     {"send_writes_larger_ids_as_extended_with_eight_digits"}),
    ("static const char HEX_DIGITS[] = \"0123456789ABCDEF\";", "static const char HEX_DIGITS[] = \"0123456789abcdef\";",
     {"send_writes_standard_ids_with_three_digits_and_upper_case_bytes"}),
    ("        len = PB_SOCKETCAND_DATA_MAX; /*", "        len = len; /*",
     {"send_cuts_more_than_eight_bytes_and_fits_its_buffer"}),
    ("if (ch[i] <= ' ' || ch[i] > '~' || ch[i] == '<' || ch[i] == '>') {", "if (ch[i] < ' ' || ch[i] == '<') {",
     {"channel_names_are_printable_without_space_or_brackets"}),
]


@pytest.mark.parametrize("old, new, caught", MUTATIONS, ids=[sorted(m[2])[0] for m in MUTATIONS])
def test_a_mutated_protocol_fails_the_tests_that_guard_it(tmp_path, old, new, caught):
    cc = (ctools.available_compilers() or pytest.skip("no C compiler"))[0]
    text = PROTO.read_text()
    assert text.count(old) == 1, f"mutation site not found once: {old!r}"
    mutated = tmp_path / PROTO.name
    mutated.write_text(text.replace(old, new))
    # -Wno-error: a mutant may leave an unused constant or a self-assignment.
    # ASan too, so a mutant that overruns a buffer fails loudly instead of by luck.
    flags = ("-Wno-error", *(ctools.SANITIZE_FLAGS if ctools.sanitizers_work(cc, tmp_path) else ()))
    exe = ctools.compile_c([mutated, PROGRAM], tmp_path / "mutant", cc=cc, include_dirs=INCLUDES,
                           extra_flags=flags)
    proc = ctools.run(exe, timeout=120.0)
    out = proc.stdout.decode()
    assert proc.returncode != 0, out
    lines = out.splitlines()
    if lines and re.match(ctools.SUMMARY_LINE, lines[-1]):
        res = _results(proc)
        assert {name for name in caught if res.get(name) is False} == caught, out
    else:  # the sanitizer stopped the program in the test that was running
        assert "AddressSanitizer" in proc.stderr.decode() or "runtime error" in proc.stderr.decode(), \
            out + proc.stderr.decode()
        assert not any(f"PASS {name}" in out for name in caught), out


def test_the_protocol_uses_only_freestanding_headers_and_string_h():
    for path in (PROTO, POSIX / "pb_socketcand_proto.h"):
        system = set(re.findall(r'^\s*#\s*include\s*<([^>]+)>', path.read_text(), re.M))
        assert system <= PURE_INCLUDES, f"{path.name} includes {system - PURE_INCLUDES}"


def test_the_protocol_object_has_no_state_and_calls_nothing_but_string_h(tmp_path):
    """No writable data (.data/.bss/common) and no external calls but <string.h>'s: no I/O."""
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("nm (binutils) is not installed")
    cc = (ctools.available_compilers() or pytest.skip("no C compiler"))[0]
    obj = ctools.compile_c([PROTO], tmp_path / "proto.o", cc=cc, include_dirs=INCLUDES, extra_flags=("-c",))
    proc = subprocess.run([nm, str(obj)], capture_output=True, text=True, timeout=30, check=True)
    undefined = set()
    for line in proc.stdout.splitlines():
        kind, name = line.split()[-2:]
        assert kind not in "bBdDcCgGsS", f"writable symbol {name} ({kind})"
        if kind == "U":
            undefined.add(name)
    assert undefined <= {"memcpy", "memset", "memcmp", "memmove", "strlen"}, undefined


def test_the_protocol_builds_for_the_cortex_m():
    arm = shutil.which("arm-none-eabi-gcc")
    if arm is None:
        pytest.skip("arm-none-eabi-gcc is not installed")
    proc = subprocess.run([arm, *ctools.STRICT_FLAGS, "-mcpu=cortex-m3", "-mthumb", "-ffreestanding",
                           f"-I{POSIX}", "-fsyntax-only", str(PROTO)],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
