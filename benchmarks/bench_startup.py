"""Start-up and whole-command wall times of ``pipebot``, before and after, median of N.

Method: each command runs in a fresh interpreter (``python -m pipebot ...``;
for the base checkout ``python -m designer.cli ...``, its CLI then) and is
timed from the process start to its exit (``can-hub``: to the line saying it
listens, then it is stopped). Before and after alternate within every
repetition, so that both see the same load on a shared machine; the table
gives the median wall time and every run, and the median CPU time (user +
system of the command and every process it waited for: firmware, QEMU,
workers), which another job on the machine disturbs less. Set-up
(design.json, the firmware build, one untimed reproduce) is not timed.

The base checkout is a copy of the code from before the start-up work
(``--base DIR``). Its ``pipebot_firmware`` and ``pipebot_templates`` are put on
its path from DIR (symlinks in a temporary folder), so that it builds its own
firmware, not this checkout's.

Run: ``python benchmarks/bench_startup.py [--base /tmp/base] [--repeat 7] [--repeat-reproduce 3]
[--only version,presets,can-hub,hil,reproduce]``
"""
from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pipebot.hil.links.firmware_proc import terminate

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT_S = 300.0
HIL = ["hil", "--scenario", "paper-3", "--transport", "sil", "-o", "{tmp}/run",
       "--design", "{tmp}/build/design.json", "--build-dir", "{tmp}/build"]
CASES = {
    "version": ("pipebot --version", ["--version"], False),
    "presets": ("pipebot presets", ["presets"], False),
    "can-hub": ("pipebot can-hub (until it listens)", ["can-hub", "--port", "0"], False),
    "hil": ("pipebot hil --scenario paper-3 --transport sil", HIL, False),
    "reproduce": ("pipebot reproduce (sil, serial, can, pil)", ["reproduce", "-o", "{tmp}/reproduce"], True),
    "reproduce-all": ("pipebot reproduce --plots all", ["reproduce", "-o", "{tmp}/reproduce", "--plots", "all"],
                      True),
    # the old way on today's code: one run after another, every run's figure
    "reproduce-j1": ("pipebot reproduce --plots all -j 1",
                     ["reproduce", "-o", "{tmp}/reproduce", "--plots", "all", "-j", "1"], True),
}
AFTER_ONLY = {"reproduce-all", "reproduce-j1"}  # options the base does not have


class Variant:
    """One checkout: how to run its CLI, and its own scratch folder."""

    def __init__(self, name: str, python_path: list[Path], module: str, scratch: Path) -> None:
        self.name, self.module, self.tmp = name, module, scratch
        self.env = {**os.environ, "PYTHONPATH": os.pathsep.join(map(str, python_path))}
        scratch.mkdir(parents=True, exist_ok=True)

    def argv(self, args: list[str]) -> list[str]:
        return [sys.executable, "-m", self.module, *(a.format(tmp=self.tmp) for a in args)]

    def call(self, args: list[str]) -> float:
        """Wall time of one command, from the start of its process to its exit."""
        t0 = time.perf_counter()
        r = subprocess.run(self.argv(args), env=self.env, cwd=self.tmp, stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, text=True, timeout=TIMEOUT_S)
        dt = time.perf_counter() - t0
        if r.returncode not in (0, 1):  # 1: a check failed (paper-3's 0.02 s claim), still a whole run
            raise SystemExit(f"{self.name}: {' '.join(args)} exited {r.returncode}: {r.stderr.strip()[-300:]}")
        return dt

    def hub_start(self, args: list[str]) -> float:
        """Wall time until ``can-hub`` says it listens; then SIGTERM (its CPU time counts to its exit)."""
        t0 = time.perf_counter()
        proc = subprocess.Popen(self.argv(args), env=self.env, cwd=self.tmp, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True)
        try:
            line = proc.stdout.readline()  # the hub prints it once listening (or exits: an empty line)
            dt = time.perf_counter() - t0
            if "listening" not in line:
                raise SystemExit(f"{self.name}: can-hub did not start: {line!r}")
        finally:
            terminate(proc, TIMEOUT_S)  # SIGTERM, then SIGKILL: bounded
        return dt

    def measure(self, case: str) -> tuple[float, float]:
        """(wall s, CPU s) of one run of ``case``."""
        _, args, _ = CASES[case]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        wall = self.hub_start(args) if case == "can-hub" else self.call(args)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def variants(base: Path | None, tmp: Path) -> list[Variant]:
    out = []
    if base is not None:
        shim = tmp / "base-data"  # the base's own firmware and templates, not this checkout's
        shim.mkdir()
        for pkg, folder in (("pipebot_firmware", "firmware"), ("pipebot_templates", "templates")):
            (shim / pkg).symlink_to(base / folder)
        out.append(Variant("before", [base, shim], "pipebot.designer.cli", tmp / "before"))
    out.append(Variant("after", [ROOT], "pipebot", tmp / "after"))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, help="a checkout from before (its CLI is designer.cli)")
    ap.add_argument("--repeat", type=int, default=7, help="runs of each quick command (default 7)")
    ap.add_argument("--repeat-reproduce", type=int, default=3, help="runs of each reproduce (default 3)")
    ap.add_argument("--only", default=",".join(CASES), help=f"comma-separated of {', '.join(CASES)}")
    args = ap.parse_args()
    cases = [c.strip() for c in args.only.split(",") if c.strip()]
    for c in cases:
        if c not in CASES:
            raise SystemExit(f"--only: {c!r} is not one of {', '.join(CASES)}")
    with tempfile.TemporaryDirectory() as tmp:
        vs = variants(args.base.resolve() if args.base else None, Path(tmp))
        for v in vs:  # set-up, not timed: a design and its firmware, so that hil finds them up to date
            v.call(["design", "-o", "{tmp}/build"])
            v.call(["build", "--design", "{tmp}/build/design.json", "-o", "{tmp}/build"])
        print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
              f"load average {os.getloadavg()[0]:.2f} at the start")
        names = [v.name for v in vs]
        print("| command | " + " | ".join(f"{n}: wall s, median (runs) | {n}: CPU s" for n in names) + " |")
        print("|---|" + "---|---|" * len(vs))
        for case in cases:
            label, _, slow = CASES[case]
            times: dict[str, list[tuple[float, float]]] = {v.name: [] for v in vs}
            todo = [v for v in vs if not (case in AFTER_ONLY and v.name == "before")]
            if slow:
                for v in todo:  # one untimed run each: the firmware objects, the page cache
                    v.measure(case)
            for _ in range(args.repeat_reproduce if slow else args.repeat):
                for v in todo:
                    times[v.name].append(v.measure(case))
            cells = [f"**{statistics.median(w for w, _ in t):.2f}** ({', '.join(f'{w:.2f}' for w, _ in t)}) | "
                     f"{statistics.median(c for _, c in t):.2f}" if t else "- | -" for t in times.values()]
            print(f"| {label} | " + " | ".join(cells) + " |", flush=True)
        print(f"load average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
