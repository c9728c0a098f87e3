"""A long libFuzzer run of every firmware harness: executions, executions per second, coverage.

Method: the `paper` preset's design, generated and built with
``make fuzz`` (clang 14, -fsanitize=fuzzer,address,undefined,
-fno-sanitize-recover=all, -O1) into ``build/bench-fuzz/``; each harness
then runs alone (one process, in process, no -jobs: the machine has two
shared cores), from its committed seeds (firmware/fuzz/corpus/HARNESS)
plus a fresh corpus folder, for exactly ``--runs`` inputs (libFuzzer
``-runs``; default 10^7). Recorded from libFuzzer's final output:
``stat::number_of_executed_units`` (executions),
``stat::average_exec_per_sec``, and ``cov:`` (edges covered) and ``ft:``
(features) of the ``DONE`` line, with the corpus size at the end and the
wall time. Any crash, leak, UB report or property failure is listed (the
run stops there, and its input is kept in the harness's folder).

Writes ``benchmarks/fuzz.md`` (``-o``) and prints the same table.

Run: ``python benchmarks/bench_fuzz.py [--runs 10000000] [--only deframer,app] [-o benchmarks/fuzz.md]``
"""
from __future__ import annotations

import argparse
import datetime
import platform
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "firmware" / "fuzz"))
import fuzz_run  # noqa: E402

from pipebot.hil.results.markdown_table import md_cell  # noqa: E402


def clang_version() -> str:
    out = subprocess.run(["clang", "--version"], capture_output=True, text=True, timeout=30, check=False).stdout
    return out.splitlines()[0] if out else "clang ?"


def load() -> str:
    try:
        return Path("/proc/loadavg").read_text().split()[0]
    except OSError:
        return "?"


def table(rows, started: str, design_hash: str, runs: int, loads: list[str]) -> str:
    """benchmarks/fuzz.md: the conditions, then one row per harness run so far."""
    lines = [
        "# Fuzzing the firmware's parsers: a long run",
        "",
        "Written by `python benchmarks/bench_fuzz.py` (method in its docstring and in",
        "benchmarks/README.md, \"Fuzzing\"). The harnesses and their input formats are in",
        "firmware/fuzz/ (each file's opening comment); tests/test_fuzz_c.py runs each for",
        "20 s in CI.",
        "",
        f"{started}, {platform.machine()}, {platform.system()} {platform.release()}, {clang_version()}, "
        f"design {design_hash[:16]} (paper preset), {runs:,} inputs per harness, one "
        f"harness at a time on a shared 2-core machine (1-minute load average before the first and after "
        f"each: {', '.join(loads)}): exec/s is noisy. exec/s is libFuzzer's own average; "
        f"\"per wall s\" is executions over the wall time of the whole run (start-up and seed loading included).",
        "",
        "| harness | executions | exec/s | per wall s | cov (edges) | ft (features) | corpus at end | wall s | result |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for h, r, verdict in rows:
        per_wall = (r.executions or 0) / r.wall_s if r.wall_s else 0.0
        lines.append(f"| {h} | {r.executions or 0:,} | {r.exec_per_s or 0:,} | {per_wall:,.0f} | {r.cov} | {r.ft} | "
                     f"{r.corpus_units} | {r.wall_s:.0f} | {md_cell(verdict)} |")  # a finding is free text
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Build, run each harness for --runs inputs, write the table; exit 1 when any run found something."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10_000_000, help="inputs per harness (default: %(default)s)")
    ap.add_argument("--only", default=",".join(fuzz_run.HARNESSES), help="harnesses, comma-separated")
    ap.add_argument("-o", "--output", type=Path, default=ROOT / "benchmarks" / "fuzz.md")
    ap.add_argument("--work", type=Path, default=ROOT / "build" / "bench-fuzz",
                    help="scratch folder, emptied first (default: %(default)s; a long run needs a folder nothing else cleans)")
    args = ap.parse_args(argv)
    only = tuple(h for h in args.only.split(",") if h)
    unknown = set(only) - set(fuzz_run.HARNESSES)
    if unknown:
        print(f"--only: no harness {', '.join(sorted(unknown))}; choose from {', '.join(fuzz_run.HARNESSES)}",
              file=sys.stderr)
        return 2

    from pipebot.designer import config
    from pipebot.designer.codegen import generate
    from pipebot.designer.design import make_design

    shutil.rmtree(args.work, ignore_errors=True)
    gen = args.work / "generated"
    design = make_design(config.load(preset="paper"))
    generate(design.doc, gen)
    programs = fuzz_run.build(gen, args.work / "bin", harnesses=only)
    started = datetime.datetime.now().strftime("%Y-%m-%d")
    loads = [load()]
    rows, failed = [], []
    for h in only:
        # The bound on the wait: generous, as a harness may run near 1k exec/s on a loaded shared core.
        r = fuzz_run.run(programs[h], args.work / f"run-{h}", fuzz_run.CORPUS / h, runs=args.runs,
                         timeout=max(600.0, args.runs / 1000.0))
        loads.append(load())
        verdict = "clean" if r.clean else "FINDING: " + "; ".join(r.findings[:3] or [f"exit {r.returncode}"])
        if not r.clean:
            failed.append(h)
        rows.append((h, r, verdict))
        print(f"{h}: {r.executions} executions, {r.exec_per_s} exec/s, cov {r.cov}, ft {r.ft}, "
              f"corpus {r.corpus_units}, {r.wall_s:.0f} s, {verdict}", flush=True)
        # After every harness: a long run stopped half-way keeps what it measured.
        args.output.write_text(table(rows, started, design.doc["design_hash"], args.runs, loads))
    print(f"written: {args.output}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
