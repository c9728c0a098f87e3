"""Build and run the libFuzzer harnesses of firmware/fuzz (for tests/test_fuzz_c.py and benchmarks/bench_fuzz.py).

Not part of the pipebot package: import it by path (both callers put this
folder on ``sys.path``). Every wait on the compiler or a harness is bounded.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

FUZZ_DIR = Path(__file__).resolve().parent
FIRMWARE = FUZZ_DIR.parent
CORPUS = FUZZ_DIR / "corpus"
HARNESSES = ("deframer", "app", "socketcand", "serial_app")
"""firmware/Makefile's FUZZ_HARNESSES, in the same order."""
BUILD_TIMEOUT_S = 300.0

SANITIZER_ENV = {
    # Leaks are findings; a UBSan report stops the run (the build has
    # -fno-sanitize-recover=all too); stacks are symbolized for the log.
    "ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0:symbolize=1:allocator_may_return_null=0",
    "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1",
}
FINDING = re.compile(r"ERROR: (AddressSanitizer|LeakSanitizer|libFuzzer)|runtime error:|property does not hold|"
                     r"SUMMARY: (Address|Leak|UndefinedBehavior)Sanitizer")
"""What a finding prints (a sanitizer report, libFuzzer's deadly signal or timeout, a harness property)."""


class FuzzSetupError(RuntimeError):
    """The harnesses cannot be built here (no clang, no libFuzzer runtime); the message says which."""


def libfuzzer_missing(cc: str = "clang") -> str | None:
    """Why `cc` cannot link a libFuzzer program here, or None when it can."""
    if shutil.which(cc) is None:
        return f"{cc} is not installed"
    try:
        out = subprocess.run([cc, "-print-resource-dir"], capture_output=True, text=True, timeout=30,
                             check=False).stdout.strip()
    except subprocess.TimeoutExpired:
        return f"{cc} -print-resource-dir timed out"
    arch = os.uname().machine
    lib = Path(out) / "lib" / "linux" / f"libclang_rt.fuzzer-{arch}.a"
    if not lib.is_file():
        return f"{lib} is missing (Debian 12: apt-get install libclang-rt-14-dev)"
    return None


def build(gen: Path, out: Path, defs: tuple[str, ...] = (), harnesses: tuple[str, ...] = HARNESSES,
          cc: str = "clang", timeout: float = BUILD_TIMEOUT_S) -> dict[str, Path]:
    """``make fuzz`` (firmware/Makefile) into `out` from the generated folder `gen`; harness -> program.

    Raises
    ------
    FuzzSetupError
        clang or its libFuzzer runtime is missing.
    RuntimeError
        make failed or warned (the message carries its output).
    """
    why = libfuzzer_missing(cc)
    if why is not None:
        raise FuzzSetupError(why)
    env = {k: v for k, v in os.environ.items() if k not in ("CFLAGS", "CPPFLAGS")}
    targets = [str(out / f"fuzz_{h}") for h in harnesses]
    cmd = ["make", "-C", str(FIRMWARE), f"GEN={gen}", f"FUZZ_OUT={out}", f"FUZZ_CC={cc}",
           "FUZZ_DEFS=" + " ".join(defs), *targets]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False, env=env)
    if proc.returncode != 0 or "warning" in proc.stderr.lower():
        raise RuntimeError(f"{' '.join(cmd)}\nexit {proc.returncode}\n{proc.stdout}{proc.stderr}")
    return {h: out / f"fuzz_{h}" for h in harnesses}


@dataclass
class FuzzRun:
    """One harness run: its exit status, libFuzzer's final figures and its whole output."""

    returncode: int
    output: str
    executions: int | None
    exec_per_s: int | None
    cov: int | None
    ft: int | None
    corpus_units: int | None
    wall_s: float
    artifacts: list[Path]

    @property
    def findings(self) -> list[str]:
        """The lines of the output that report a finding."""
        return [ln for ln in self.output.splitlines() if FINDING.search(ln)]

    @property
    def clean(self) -> bool:
        """Exit 0, no finding in the output, no crash/leak/timeout file written."""
        return self.returncode == 0 and not self.findings and not self.artifacts


def _last_int(pattern: str, text: str) -> int | None:
    found = re.findall(pattern, text)
    return int(found[-1]) if found else None


def run(program: Path, workdir: Path, seeds: Path | None, *, seconds: float | None = None,
        runs: int | None = None, extra: tuple[str, ...] = (), timeout: float | None = None,
        inputs: tuple[Path, ...] = ()) -> FuzzRun:
    """Run one harness from `seeds`, bounded by `seconds` (-max_total_time) and/or `runs` (-runs).

    With `inputs` (files), it runs exactly those instead (a replay of a
    crash file): no corpus, nothing fuzzed.

    New inputs go to ``workdir/corpus`` (given first, so libFuzzer writes
    there and never into the committed seeds); crash, leak and timeout
    files to ``workdir/`` (``-artifact_prefix``). One process, in process
    (no -jobs/-workers: those fork and log to files): the machine is shared.
    The wait is bounded by `timeout` (default: the time
    budget plus two minutes), after which the harness is killed.
    """
    import time

    corpus = workdir / "corpus"
    corpus.mkdir(parents=True, exist_ok=True)
    workdir.mkdir(parents=True, exist_ok=True)
    args = [str(program), f"-artifact_prefix={workdir}/", "-print_final_stats=1", "-timeout=10",
            "-rss_limit_mb=2048", "-detect_leaks=1", *extra]
    if seconds is not None:
        args.append(f"-max_total_time={int(seconds)}")
    if runs is not None:
        args.append(f"-runs={runs}")
    if inputs:
        args += [str(p) for p in inputs]
    else:
        args.append(str(corpus))
        if seeds is not None:
            args.append(str(seeds))
    if timeout is None:
        timeout = (seconds or 0) + 120.0 + (runs or 0) / 1000.0
    env = {**os.environ, **SANITIZER_ENV}
    t0 = time.monotonic()
    proc = subprocess.run(args, capture_output=True, text=True, errors="replace", timeout=timeout,
                          check=False, cwd=workdir, env=env)
    wall = time.monotonic() - t0
    out = proc.stdout + proc.stderr
    done = re.findall(r"#(\d+)\s+DONE\s+cov: (\d+) ft: (\d+) corp: (\d+)/", out)
    cov = ft = units = None
    if done:
        cov, ft, units = (int(x) for x in done[-1][1:])
    else:  # a run that ended early (a finding): the last status line
        cov, ft = _last_int(r"cov: (\d+)", out), _last_int(r"ft: (\d+)", out)
    found = workdir.iterdir() if workdir.is_dir() else ()  # a folder removed under a long run: no files to show
    artifacts = sorted(p for p in found if p.name.startswith(("crash-", "leak-", "timeout-", "oom-")))
    return FuzzRun(proc.returncode, out, _last_int(r"stat::number_of_executed_units: (\d+)", out),
                   _last_int(r"stat::average_exec_per_sec:\s+(\d+)", out), cov, ft, units, wall, artifacts)
