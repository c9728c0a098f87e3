"""Compile and run C from pytest with the project's strict flags.

Shared by every C test (import it as ``ctools``: pytest puts ``tests/`` on
``sys.path``). Binaries go under a pytest ``tmp_path`` or ``build/``: the
helper refuses any other place inside the repository, so a test can never
drop an executable into the source tree. Every subprocess wait is bounded.
"""
from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
"""Root of the repository."""
FIRMWARE_CODEC = REPO / "firmware" / "codec"
TESTS_C = REPO / "tests" / "c"
BUILD = REPO / "build"

STRICT_FLAGS: tuple[str, ...] = (
    "-std=c11", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow",
    "-Werror", "-O2",
)
"""The flags all firmware C must build warning-free with, under gcc and clang."""

SANITIZE_FLAGS: tuple[str, ...] = (
    "-fsanitize=address,undefined", "-fno-sanitize-recover=all",
    "-fno-omit-frame-pointer", "-g",
)
"""Extra flags for a run that turns out-of-bounds access and UB into a crash."""

COMPILERS: tuple[str, ...] = ("gcc", "clang")

COMPILE_TIMEOUT_S = 120.0
RUN_TIMEOUT_S = 60.0


class CompileError(RuntimeError):
    """The compiler failed; the message carries its command line and stderr."""


def available_compilers() -> list[str]:
    """Which of gcc and clang are on ``PATH``, in that order."""
    return [cc for cc in COMPILERS if shutil.which(cc) is not None]


def _check_output_path(output: Path) -> Path:
    out = output.resolve()
    if out.is_relative_to(REPO) and not out.is_relative_to(BUILD.resolve()):
        raise ValueError(
            f"refusing to write a binary into the source tree: {out}; "
            "use a pytest tmp_path or a folder under build/")
    return out


def compile_c(
    sources: Sequence[Path],
    output: Path,
    cc: str = "gcc",
    include_dirs: Iterable[Path] = (FIRMWARE_CODEC, TESTS_C),
    extra_flags: Iterable[str] = (),
    timeout: float = COMPILE_TIMEOUT_S,
) -> Path:
    """Compile and link `sources` into the executable `output` with STRICT_FLAGS.

    Parameters
    ----------
    sources : sequence of Path
        C files to compile and link together.
    output : Path
        The executable to write; must be outside the repository or under
        ``build/`` (its parent folders are created).
    cc : str
        Compiler command, e.g. ``"gcc"`` or ``"clang"``.
    include_dirs : iterable of Path
        ``-I`` folders; default firmware/codec and tests/c.
    extra_flags : iterable of str
        Added after STRICT_FLAGS (so they can override ``-O2``), e.g.
        SANITIZE_FLAGS or ``-c``.
    timeout : float
        Seconds to wait for the compiler.

    Returns
    -------
    Path
        `output`, resolved.

    Raises
    ------
    CompileError
        If the compiler exits non-zero (any warning does, with ``-Werror``),
        times out, or is missing.
    ValueError
        If `output` is inside the source tree.
    """
    out = _check_output_path(Path(output))
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [cc, *STRICT_FLAGS, *extra_flags,
           *(f"-I{Path(d)}" for d in include_dirs),
           *(str(Path(s)) for s in sources), "-o", str(out)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                              check=False)
    except FileNotFoundError as exc:
        raise CompileError(f"compiler not found: {cc}") from exc
    except subprocess.TimeoutExpired as exc:
        raise CompileError(f"{cc} timed out after {timeout} s: {' '.join(cmd)}") from exc
    if proc.returncode != 0:
        raise CompileError(
            f"{cc} failed (exit {proc.returncode}):\n{' '.join(cmd)}\n{proc.stderr}")
    return out


def run(
    binary: Path,
    args: Sequence[str] = (),
    stdin: bytes = b"",
    timeout: float = RUN_TIMEOUT_S,
) -> subprocess.CompletedProcess[bytes]:
    """Run `binary` with `args`, `stdin` as input; wait at most `timeout` s.

    Returns the completed process (stdout and stderr as bytes) whatever its
    exit status; raises :class:`subprocess.TimeoutExpired` (after killing
    it) if it does not finish in time.
    """
    return subprocess.run([str(binary), *args], input=stdin, capture_output=True,
                          timeout=timeout, check=False)


PROBE_SOURCE = """\
#include <stdio.h>
#include <stdlib.h>

/* One heap block written and freed, one signed multiply: ASan, LSan and
 * UBSan all have something to watch, and the program is clean. */
int main(int argc, char **argv)
{
    (void)argv;
    int *p = malloc(sizeof *p);
    if (p == NULL) {
        return 3;
    }
    *p = argc * 7;
    const int v = *p;
    free(p);
    printf("sanitizer probe ok %d\\n", v);
    return 0;
}
"""
"""The program the sanitizer probe compiles, links and runs."""

PROBE_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class SanitizerProbe:
    """What the sanitizer probe found: ``stage`` is None when every step worked.

    ``stage`` names the step that failed: ``"compile"`` (``cc -c`` of the
    probe), ``"link"`` (the sanitizer runtimes: libasan/libubsan for gcc,
    libclang-rt for clang), ``"run"`` (the program did not exit 0 or did not
    print its line: shadow memory could not be mapped, LeakSanitizer could
    not stop the world, ...). ``detail`` holds the command, its exit status
    and its output.
    """

    cc: str
    stage: str | None
    detail: str = ""

    @property
    def ok(self) -> bool:
        return self.stage is None

    def message(self) -> str:
        """One line (then the detail) saying what failed."""
        if self.ok:
            return f"{self.cc} builds and runs ASan/UBSan programs"
        return f"{self.cc} cannot {self.stage} an ASan/UBSan program here:\n{self.detail}"


def _text(out: str | bytes | None) -> str:
    return out.decode(errors="replace") if isinstance(out, bytes) else (out or "")


def _probe_step(cmd: list[str], stage: str, cc: str,
                timeout: float) -> SanitizerProbe | subprocess.CompletedProcess[str]:
    """Run one step of the probe: its result, or the SanitizerProbe that says how it failed."""
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    except FileNotFoundError:
        return SanitizerProbe(cc, stage, f"$ {' '.join(cmd)}\n{cmd[0]}: not found")
    except subprocess.TimeoutExpired as exc:
        return SanitizerProbe(cc, stage, f"$ {' '.join(cmd)}\ntimed out after {timeout:g} s\n"
                                         f"{_text(exc.stdout)}{_text(exc.stderr)}")
    if proc.returncode != 0:
        return SanitizerProbe(cc, stage, f"$ {' '.join(cmd)}\nexit {proc.returncode}\n{proc.stdout}{proc.stderr}")
    return proc


def probe_sanitizers(cc: str, workdir: Path, timeout: float = PROBE_TIMEOUT_S) -> SanitizerProbe:
    """Compile, link and run a small ASan+UBSan program with `cc`; say which step failed.

    The three steps are separate commands so a failure names its step and
    carries that command's own output. The files get names of their own
    (``sanitizer_probe_CC.*`` in a fresh subfolder of `workdir`), so two
    probes never write the same file.

    Parameters
    ----------
    cc : str
        The compiler.
    workdir : Path
        A temporary folder (a pytest ``tmp_path``).
    timeout : float
        Seconds each step may take.

    Returns
    -------
    SanitizerProbe
        ``ok`` when the program printed its line and exited 0 under
        ASan, LSan and UBSan (``-fno-sanitize-recover=all``).
    """
    import tempfile

    if shutil.which(cc) is None:
        return SanitizerProbe(cc, "compile", f"{cc}: not on PATH")
    folder = Path(tempfile.mkdtemp(prefix=f"sanitizer_probe_{Path(cc).name}_", dir=workdir))
    _check_output_path(folder / "x")
    src, obj, exe = folder / "probe.c", folder / "probe.o", folder / "probe"
    src.write_text(PROBE_SOURCE)
    flags = [*STRICT_FLAGS, *SANITIZE_FLAGS, "-O1"]
    step = _probe_step([cc, *flags, "-c", str(src), "-o", str(obj)], "compile", cc, timeout)
    if isinstance(step, SanitizerProbe):
        return step
    step = _probe_step([cc, *SANITIZE_FLAGS, str(obj), "-o", str(exe)], "link", cc, timeout)
    if isinstance(step, SanitizerProbe):
        return step
    # The environment's own ASAN_OPTIONS etc. are kept: the tests run under them too.
    step = _probe_step([str(exe)], "run", cc, timeout)
    if isinstance(step, SanitizerProbe):
        return SanitizerProbe(cc, "run", f"{step.detail}\n{_run_environment()}")
    if "sanitizer probe ok 7" not in step.stdout or step.stderr.strip():
        return SanitizerProbe(cc, "run", f"$ {exe}\nexit 0 but stdout {step.stdout!r}, stderr {step.stderr!r}\n"
                                         f"{_run_environment()}")
    return SanitizerProbe(cc, None)


def _run_environment() -> str:
    """What decides whether a sanitized program can start: ASLR entropy, address-space limit, a tracer.

    ASan maps its shadow at fixed addresses: with ``vm.mmap_rnd_bits`` = 32
    (some newer kernels) the sanitizers of gcc 12 / clang 14 can crash at
    start ("AddressSanitizer:DEADLYSIGNAL") or hang; a ``ulimit -v`` smaller
    than the 20 TB shadow reservation makes the mapping fail; LeakSanitizer
    stops at exit under ptrace (strace, gdb).
    """
    import resource

    def read(path: str) -> str:
        try:
            return Path(path).read_text().strip()
        except OSError:
            return "?"

    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    tracer = next((ln.split()[1] for ln in read("/proc/self/status").splitlines() if ln.startswith("TracerPid:")),
                  "?")
    return (f"environment: vm.mmap_rnd_bits={read('/proc/sys/vm/mmap_rnd_bits')}, "
            f"kernel.randomize_va_space={read('/proc/sys/kernel/randomize_va_space')}, "
            f"RLIMIT_AS={'unlimited' if soft == resource.RLIM_INFINITY else soft}, TracerPid={tracer}, "
            f"ASAN_OPTIONS={os.environ.get('ASAN_OPTIONS', '')!r}")


_PROBED: dict[str, SanitizerProbe] = {}


def cached_probe(cc: str, workdir: Path) -> SanitizerProbe:
    """:func:`probe_sanitizers` once per compiler per test session (the answer is the machine's, not the test's)."""
    if cc not in _PROBED:
        _PROBED[cc] = probe_sanitizers(cc, workdir)
    return _PROBED[cc]


def in_ci() -> bool:
    """Whether the tests run in CI (``CI`` set and not empty/0/false, as .ci/run sets it)."""
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def require_sanitizers(cc: str, workdir: Path) -> None:
    """Skip the calling test when `cc` cannot build and run ASan/UBSan programs; fail instead in CI.

    The skip (or failure) message is the probe's: the step that failed and
    its command and output. In CI (:func:`in_ci`) the compilers are
    installed with their sanitizer runtimes, so a failing probe is a broken
    environment or a real problem, never a reason to run less.
    """
    import pytest

    probe = cached_probe(cc, workdir)
    if probe.ok:
        return
    if in_ci():
        pytest.fail(f"CI is set, so the sanitizer probe must pass: {probe.message()}", pytrace=False)
    pytest.skip(probe.message())


def require_or_skip(why: str) -> None:
    """Skip the calling test, saying ``why`` (a tool is missing); in CI (:func:`in_ci`) fail instead.

    .ci/run installs every tool the tests use, so in CI a missing one is a
    broken install step, never a reason to run less.
    """
    import pytest

    if in_ci():
        pytest.fail(f"CI is set, so this must be here: {why}", pytrace=False)
    pytest.skip(why)


def sanitizers_work(cc: str, workdir: Path) -> bool:
    """Whether `cc` can build and run an ASan+UBSan program here (:func:`probe_sanitizers`)."""
    return probe_sanitizers(cc, workdir).ok


SUMMARY_LINE = r"^(\d+) passed, (\d+) failed$"


def expected_test_count(program: Path) -> int:
    """How many tests a pb_test.h program runs: one ``PB_RUN(name);`` line each."""
    import re

    return len(re.findall(r"^\s*PB_RUN\(\w+\);", Path(program).read_text(), re.M))


def assert_all_passed(proc: subprocess.CompletedProcess[bytes], program: Path) -> int:
    """Assert a pb_test.h program exited 0 with every one of its tests passed; return the count."""
    import re

    out = proc.stdout.decode()
    lines = out.splitlines()
    assert proc.returncode == 0, f"exit {proc.returncode}\n{out}{proc.stderr.decode()}"
    assert lines, "the test program printed nothing"
    m = re.match(SUMMARY_LINE, lines[-1])
    assert m, f"last line is not 'N passed, M failed': {lines[-1]!r}"
    expected = expected_test_count(program)
    assert (int(m.group(1)), int(m.group(2))) == (expected, 0), out
    results = [ln for ln in lines[:-1] if ln.startswith(("PASS ", "FAIL "))]
    assert len(results) == expected and all(r.startswith("PASS ") for r in results), out
    return expected


def benchmark_module(relpath: str, name: str):
    """A file under benchmarks/ (not a package) as module ``name``, loaded from its path once.

    Registered in ``sys.modules`` before it runs: dataclasses look their module up there.
    """
    import importlib.util
    import sys

    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, REPO / "benchmarks" / relpath)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]
