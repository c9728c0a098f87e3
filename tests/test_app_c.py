"""The supervisor and application layer in C (tests/c/test_app.c), and the host port's hygiene.

The C program is built against the paper design generated into a temporary
folder, under gcc and clang, plain and with ASan/UBSan, and must report every
test passed; a few deliberate mutations of the sources must make it fail (so
its checks bite). The application (firmware/app) and the supervisor must stay
portable and stateless, and cppcheck must find nothing in firmware/core,
firmware/app and firmware/ports/posix.
"""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

import ctools
from pipebot.designer import config
from pipebot.designer.codegen import generate
from pipebot.designer.design import make_design

CORE = ctools.REPO / "firmware" / "core"
APP = ctools.REPO / "firmware" / "app"
POSIX = ctools.REPO / "firmware" / "ports" / "posix"
PROGRAM = ctools.TESTS_C / "test_app.c"
APP_SOURCES = [APP / "pb_app.c", APP / "pb_app_period.c", CORE / "pb_supervisor.c", CORE / "pb_control.c"]
PORTABLE_INCLUDES = {"stdint.h", "stddef.h", "stdbool.h", "string.h"}
SUMMARY = re.compile(r"^(\d+) passed, (\d+) failed$")


@pytest.fixture(scope="module")
def gen(tmp_path_factory) -> Path:
    """The paper design's generated files (pb_design.h, pb_messages.*), in a temporary folder."""
    out = tmp_path_factory.mktemp("gen") / "generated"
    generate(make_design(config.load(preset="paper")).doc, out)
    return out


@pytest.fixture(params=ctools.COMPILERS)
def cc(request) -> str:
    if shutil.which(request.param) is None:
        pytest.skip(f"{request.param} is not installed; install it to run this test")
    return request.param


def _build(gen: Path, out: Path, cc: str, sources=None, extra=()) -> Path:
    # pb_app_period.c calls PB_CTRL_STEP, the step specialised to the design (generated beside pb_messages.c)
    generated = [gen / "pb_messages.c", gen / "pb_ctrl_step_design.c"]
    return ctools.compile_c([PROGRAM, *(sources or APP_SOURCES), *generated], out, cc=cc,
                            include_dirs=(APP, CORE, gen, ctools.TESTS_C), extra_flags=extra)


def _expected_count() -> int:
    return len(re.findall(r"^\s*PB_RUN\(\w+\);", PROGRAM.read_text(), re.M))


def _results(proc: subprocess.CompletedProcess[bytes]) -> tuple[dict[str, bool], tuple[int, int]]:
    lines = proc.stdout.decode().splitlines()
    assert lines, f"the test program printed nothing (exit {proc.returncode}) {proc.stderr.decode()}"
    m = SUMMARY.match(lines[-1])
    assert m, f"last line is not 'N passed, M failed': {lines[-1]!r}"
    res = {ln.split()[1]: ln.startswith("PASS ") for ln in lines if ln.startswith(("PASS ", "FAIL "))}
    return res, (int(m.group(1)), int(m.group(2)))


def _assert_all_passed(proc: subprocess.CompletedProcess[bytes]) -> int:
    res, (passed, failed) = _results(proc)
    out = proc.stdout.decode() + proc.stderr.decode()
    assert proc.returncode == 0, out
    expected = _expected_count()
    assert (passed, failed) == (expected, 0), out
    assert len(res) == expected and all(res.values()), out
    return expected


def test_named_behaviours_are_all_tested():
    names = set(re.findall(r"^\s*PB_RUN\((\w+)\);", PROGRAM.read_text(), re.M))
    required = {
        "init_to_run_needs_imu_and_setpoint", "torque_zero_until_run",
        "watchdog_goes_safe_after_n_periods_without_imu_and_back", "safe_zeroes_torque_and_says_why",
        "out_of_range_imu_faults_until_reset", "unknown_id_is_rejected_and_counted",
        "bad_length_is_rejected_and_counted", "step_gap_counts_seq_gaps", "torque_is_last_in_the_outbox",
        "status_answers_setpoint_with_design_hash", "duplicated_wheels_is_dropped_and_counted",
        "repeated_or_older_sync_runs_no_period", "missed_syncs_count_as_periods_without_data",
        "wheels_lost_in_lockstep_goes_safe", "supervisor_watches_the_wheels",
        "own_id_is_rejected_and_counted_apart", "far_stamp_is_rejected_and_a_real_jump_adopted",
    }
    assert required <= names, required - names


def test_app_unit_tests_pass(cc, gen, tmp_path):
    exe = _build(gen, tmp_path / f"test_app_{cc}", cc)
    assert _assert_all_passed(ctools.run(exe)) >= 25


def test_app_unit_tests_pass_under_asan_and_ubsan(cc, gen, tmp_path):
    ctools.require_sanitizers(cc, tmp_path)
    exe = _build(gen, tmp_path / f"test_app_san_{cc}", cc, extra=(*ctools.SANITIZE_FLAGS, "-O1"))
    _assert_all_passed(ctools.run(exe, timeout=120.0))


# Each mutation is a plausible bug; the tests named must catch it.
MUTATIONS = [
    ("pb_supervisor.c", "S->imu_stale > S->watchdog", "S->imu_stale >= S->watchdog",
     {"watchdog_goes_safe_after_n_periods_without_imu_and_back"}),
    ("pb_app_period.c", "    send_torque(S, k, out);\n}", "}",
     {"torque_is_last_in_the_outbox", "torque_zero_until_run"}),
    ("pb_app_period.c", "        send_sequence(S, out);\n    }\n    send_torque(S, k, out);",
     "        send_sequence(S, out);\n    }\n    send_torque(S, k, out);\n    send_counters(S, out);",
     {"torque_is_last_in_the_outbox"}),
    ("pb_app.c", "    if (q->have) {", "    if (false) {", {"step_gap_counts_seq_gaps"}),
    ("pb_app.c", "        if (d == 0u) {", "        if (false) {",
     {"duplicated_wheels_is_dropped_and_counted", "repeated_or_older_sync_runs_no_period"}),
    ("pb_app.c", "        if (d >= STAMP_BEHIND) {", "        if (false) {",
     {"step_gap_counts_seq_gaps", "repeated_or_older_sync_runs_no_period"}),
    ("pb_app.c", "        if (d > PB_STAMP_WINDOW) {", "        if (false) {",
     {"step_gap_counts_seq_gaps", "far_stamp_is_rejected_and_a_real_jump_adopted"}),
    ("pb_app.c", "    if (q->far_run < PB_STAMP_RESYNC) {", "    if (q->far_run < 1u) {",
     {"far_stamp_is_rejected_and_a_real_jump_adopted"}),
    ("pb_app.c", "        q->far_run = (uint8_t)(q->far_run + 1u);", "",
     {"far_stamp_is_rejected_and_a_real_jump_adopted"}),
    ("pb_app.c", "    q->far_run = 0u;\n    return true;", "    return true;",
     {"far_stamp_is_rejected_and_a_real_jump_adopted"}),
    ("pb_app.c", "gap_unknown ? STAMP_GAP_UNKNOWN : gap, out);", "0u, out);",
     {"missed_syncs_count_as_periods_without_data", "far_stamp_is_rejected_and_a_real_jump_adopted"}),
    ("pb_app.c", "gap_unknown ? STAMP_GAP_UNKNOWN : gap, out);", "gap, out);",
     {"far_stamp_is_rejected_and_a_real_jump_adopted"}),
    ("pb_app.c", "        if (own_transmit_id(in->can_id)) {", "        if (false) {",
     {"own_id_is_rejected_and_counted_apart"}),
    ("pb_app.c", "    if (S->mode != (uint8_t)PB_RUN_LOCKSTEP) {", "    if (false) {",
     {"realtime_ticks_run_periods_and_watch_the_wheels"}),
    ("pb_supervisor.c", "            why = lost(S); /* judged on the gap, before this period's data */",
     "            why = PB_SUP_REASON_NONE;",
     {"supervisor_counts_missed_periods_as_without_data", "missed_syncs_count_as_periods_without_data"}),
    ("pb_supervisor.c", "    if (S->wheels_stale > S->watchdog) {", "    if (false) {",
     {"supervisor_watches_the_wheels", "wheels_lost_in_lockstep_goes_safe"}),
    ("pb_app.c", "    return raw > PB_ANGLE_RAW_LIMIT || raw < -PB_ANGLE_RAW_LIMIT;",
     "    return raw >= PB_ANGLE_RAW_LIMIT || raw < -PB_ANGLE_RAW_LIMIT;",
     {"out_of_range_imu_faults_until_reset"}),
    ("pb_app_period.c", "        pb_ctrl_reset_q(&S->ctrl);\n", "",
     {"watchdog_goes_safe_after_n_periods_without_imu_and_back"}),
    ("pb_app_period.c", "    st.design_hash = PB_DESIGN_HASH32;", "    st.design_hash = 0u;",
     {"status_answers_setpoint_with_design_hash"}),
    ("pb_supervisor.c", "    if (S == NULL || (S->state != (uint8_t)PB_SUP_SAFE && S->state != (uint8_t)PB_SUP_FAULT)) {",
     "    if (S == NULL) {", {"reset_in_run_only_sets_the_setpoint"}),
    ("pb_supervisor.c", "if (in->imu_seen && in->setpoint_seen && ", "if (in->imu_seen && ",
     {"init_to_run_needs_imu_and_setpoint"}),
    ("pb_app_period.c", "        memset(S->tau, 0, sizeof S->tau);\n", "",
     {"safe_zeroes_torque_and_says_why", "out_of_range_imu_faults_until_reset"}),
    ("pb_app.c", "        if (pb_sup_out_of_range(&S->sup)) {", "        if (false) {",
     {"out_of_range_imu_faults_until_reset"}),
    ("pb_app.c", "(void)accepted(S, PB_MSG_ERR_UNKNOWN_ID);", "(void)accepted(S, PB_MSG_ERR_LENGTH);",
     {"unknown_id_is_rejected_and_counted"}),
    ("pb_app.c", "(rc == PB_MSG_ERR_LENGTH) ? &S->count.bad_length", "(rc == PB_MSG_ERR_LENGTH) ? &S->count.unknown_id",
     {"bad_length_is_rejected_and_counted"}),
]


@pytest.mark.parametrize("file, old, new, caught", MUTATIONS, ids=[f"{m[0]}:{sorted(m[3])[0]}" for m in MUTATIONS])
def test_a_mutated_source_fails_the_tests_that_guard_it(gen, tmp_path, file, old, new, caught):
    cc = (ctools.available_compilers() or pytest.skip("no C compiler"))[0]
    (path,) = [s for s in APP_SOURCES if s.name == file]
    text = path.read_text()
    assert text.count(old) == 1, f"mutation site not found once in {file}: {old!r}"
    mutated = tmp_path / file
    mutated.write_text(text.replace(old, new))
    sources = [mutated if s.name == file else s for s in APP_SOURCES]
    exe = _build(gen, tmp_path / "mutant", cc, sources=sources, extra=("-Wno-error",))  # a mutant may leave dead code
    proc = ctools.run(exe)
    res, (_, failed) = _results(proc)
    assert proc.returncode != 0 and failed >= 1
    assert {name for name in caught if res.get(name) is False} == caught, proc.stdout.decode()


def test_the_core_is_portable_integer_only_and_stateless(gen, tmp_path):
    """Only freestanding headers (and the project's own), no float/double, no writable data,
    and no external calls but the controller, the codec and <string.h>."""
    for path in [*APP.glob("pb_app*.[ch]"), *CORE.glob("pb_supervisor.*")]:
        text = path.read_text()
        system = set(re.findall(r'^\s*#\s*include\s*<([^>]+)>', text, re.M))
        assert system <= PORTABLE_INCLUDES, f"{path.name} includes {system - PORTABLE_INCLUDES}"
        code = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
        assert not re.search(r"\b(float|double|malloc|free)\b", code), path.name
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("nm (binutils) is not installed")
    cc = (ctools.available_compilers() or pytest.skip("no C compiler"))[0]
    for src in (APP / "pb_app.c", APP / "pb_app_period.c", CORE / "pb_supervisor.c"):
        obj = ctools.compile_c([src], tmp_path / f"{src.stem}.o", cc=cc, include_dirs=(APP, CORE, gen),
                               extra_flags=("-c",))
        syms = subprocess.run([nm, str(obj)], capture_output=True, text=True, timeout=30, check=True).stdout
        kinds = {line.split()[-2] for line in syms.splitlines()}
        assert not kinds & set("bBdDcCgGsS"), syms
        undefined = {line.split()[-1] for line in syms.splitlines() if line.split()[-2] == "U"}
        assert all(u.startswith(("pb_ctrl_", "pb_msg_", "pb_sup_", "pb_app_")) or u in {"memset", "memcpy"}
                   for u in undefined), undefined


def test_each_header_compiles_on_its_own(cc, gen, tmp_path):
    for header in [*sorted(APP.glob("*.h")), CORE / "pb_supervisor.h", *sorted(POSIX.glob("*.h"))]:
        tu = tmp_path / f"only_{header.stem}.c"
        tu.write_text(f'#include "{header.name}"\n#include "{header.name}"\ntypedef int pb_not_empty;\n')
        ctools.compile_c([tu], tmp_path / f"only_{header.stem}.o", cc=cc,
                         include_dirs=(APP, CORE, ctools.FIRMWARE_CODEC, POSIX, gen),
                         extra_flags=("-c", "-D_POSIX_C_SOURCE=200809L", "-D_DEFAULT_SOURCE"))


def test_cppcheck_reports_nothing(gen):
    if shutil.which("cppcheck") is None:
        pytest.skip("cppcheck is not installed; apt-get install cppcheck to run this check")
    cmd = ["cppcheck", "--enable=warning,style,performance,portability", "--error-exitcode=1",
           "--inline-suppr", "--quiet", "-I", "firmware/core", "-I", "firmware/codec", "-I", "firmware/app",
           "-I", str(gen), "firmware/core", "firmware/app", "firmware/ports/posix"]
    proc = subprocess.run(cmd, cwd=ctools.REPO, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stderr.strip() == "", proc.stderr
