"""Compile and run C from pytest with the project's strict flags.

Shared by every C test (import it as ``ctools``: pytest puts ``tests/`` on
``sys.path``). Binaries go under a pytest ``tmp_path`` or ``build/``: the
helper refuses any other place inside the repository, so a test can never
drop an executable into the source tree. Every subprocess wait is bounded.
"""
from __future__ import annotations

import shutil
import subprocess
from collections.abc import Iterable, Sequence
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


def sanitizers_work(cc: str, workdir: Path) -> bool:
    """Whether `cc` can build and run an ASan+UBSan program here."""
    src = workdir / "sanitizer_probe.c"
    src.write_text("int main(void) { return 0; }\n")
    try:
        exe = compile_c([src], workdir / f"sanitizer_probe_{cc}", cc=cc,
                        include_dirs=(), extra_flags=SANITIZE_FLAGS)
        return run(exe, timeout=30.0).returncode == 0
    except (CompileError, subprocess.TimeoutExpired):
        return False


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
