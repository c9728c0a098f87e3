"""Lockstep control steps per second of wall time, per transport.

Method: design the ``paper`` preset, build the firmware with gcc -O2, then
run scenario paper-3 (2,000 steps at 1 kHz) in lockstep over each transport
``--repeat`` times (default 5) and take the median of steps / wall time of
the run loop (handshake and process start-up excluded: ``metrics.json``'s
``steps_per_s``). Real-time factor = steps per second / 1,000. Then one
profiled sil run says where the time goes (cProfile, by module).

Run: ``python benchmarks/bench_lockstep.py [--transports sil,serial,can,pil] [--repeat 5]``
(pil needs qemu-system-arm and arm-none-eabi-gcc).
"""
from __future__ import annotations

import argparse
import cProfile
import collections
import os
import platform
import pstats
import statistics
import tempfile
from pathlib import Path

from designer import config
from designer.design import make_design
from designer.firmware_build import build_firmware
from hil.robot import scenario
from hil.runners.session import TransportOptions, run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--transports", default="sil,serial,can,pil")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    design = make_design(config.load(preset="paper"))
    sc = scenario.load("paper-3")
    with tempfile.TemporaryDirectory() as tmp:
        art = build_firmware(design.doc, Path(tmp) / "build", "gcc")
        if "pil" in args.transports:
            from dataclasses import replace
            art = replace(art, elf=build_firmware(design.doc, Path(tmp) / "build", target="cortex-m3").elf)
        print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
              f"Python {platform.python_version()}, load {os.getloadavg()[0]:.2f}")
        print("| transport | median steps/s | x real time (1 kHz) | runs |")
        print("|---|---|---|---|")
        for t in args.transports.split(","):
            rates = []
            for i in range(args.repeat):
                r = run(design.doc, sc, art, TransportOptions(t), Path(tmp) / f"{t}{i}", plot=False)
                if r.outcome.error:
                    raise SystemExit(f"{t}: {r.outcome.error}")
                rates.append(r.outcome.steps_done / r.outcome.wall_s)
            med = statistics.median(rates)
            print(f"| {t} | {med:,.0f} | {med / 1000:.1f} | " + ", ".join(f"{x:,.0f}" for x in rates) + " |")
        for t in ("sil", "serial"):
            prof = cProfile.Profile()
            prof.enable()
            run(design.doc, sc, art, TransportOptions(t), Path(tmp) / f"prof-{t}", plot=False)
            prof.disable()
            by_module: dict[str, float] = collections.Counter()
            stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
            total = 0.0
            for (filename, _, _), (_, _, tottime, _, _) in stats.items():
                key = filename.split("/site-packages/")[-1].split("/work/main/")[-1] if "/" in filename else filename
                by_module[key] += tottime
                total += tottime
            print(f"\nwhere the time goes ({t}, cProfile, self time by file, top 8 of {total:.2f} s):")
            for name, secs in sorted(by_module.items(), key=lambda kv: -kv[1])[:8]:
                print(f"  {100 * secs / total:5.1f} %  {name}")


if __name__ == "__main__":
    main()
