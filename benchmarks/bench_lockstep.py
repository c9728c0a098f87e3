"""Lockstep control steps per second of wall time, per transport.

Method: design the ``paper`` preset, build the firmware with gcc -O2, then
run scenario paper-3 (2,000 steps at 1 kHz) in lockstep over each transport
``--repeat`` times (default 5) and take the median of steps / wall time of
the run loop (handshake and process start-up excluded: ``metrics.json``'s
``steps_per_s``). Real-time factor = steps per second / 1,000. Then one
profiled sil run says where the time goes (cProfile, by module).

sil is measured three ways: ``sil`` is what ``pipebot hil --transport sil``
runs (the batched C loop, hil/runners/sil_fast.py, writing the run folder);
``sil-python`` the Python lockstep loop (the reference, and what a fault
scenario runs); ``sil-c-only`` the C loop with its frame capture alone, no
files written (what the run costs before Python formats its results).
The load average is printed before and after: the machine is shared.

``--against FILE`` compares the Python lockstep loop of another revision with this one's, on the same
machine, interleaved: FILE is that revision's ``hil/runners/lockstep.py`` (for example
``git show HEAD:hil/runners/lockstep.py > /tmp/lockstep_before.py``; its imports must resolve in this tree).
For each of ``--transports`` (sil: the Python loop over the SIL library; serial: the host program on a
pty) the two loops run ``--repeat`` times each, alternating which goes first, and the medians of their
``steps_per_s`` are printed, with the harness process's CPU time per step (``time.process_time``: on a
shared machine the wall time follows the other jobs' load, the CPU time much less); every pair's
trajectories.csv and can.log must be byte-identical.

Run: ``python benchmarks/bench_lockstep.py [--transports sil,sil-python,sil-c-only,serial,can,pil] [--repeat 5]``
or ``python benchmarks/bench_lockstep.py --against /tmp/lockstep_before.py --transports sil,serial --repeat 7``
(pil needs qemu-system-arm and arm-none-eabi-gcc).
"""
from __future__ import annotations

import argparse
import cProfile
import collections
import importlib.util
import os
import platform
import pstats
import statistics
import sys
import tempfile
import time
from pathlib import Path

from pipebot.designer import config
from pipebot.designer.design import make_design
from pipebot.designer.firmware_build import build_firmware
from pipebot.hil.robot import scenario
from pipebot.hil.runners.session import TransportOptions, run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--transports", default="sil,sil-python,sil-c-only,serial,can,pil")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--against", type=Path, default=None,
                    help="another revision's hil/runners/lockstep.py: its loop against this one's, interleaved")
    args = ap.parse_args()
    design = make_design(config.load(preset="paper"))
    sc = scenario.load("paper-3")
    with tempfile.TemporaryDirectory() as tmp:
        art = build_firmware(design.doc, Path(tmp) / "build", "gcc")
        if args.against is not None:
            _compare(design.doc, sc, art, args.against, args.transports.split(","), args.repeat, Path(tmp))
            return
        if "pil" in args.transports:
            from dataclasses import replace
            art = replace(art, elf=build_firmware(design.doc, Path(tmp) / "build", target="cortex-m3").elf)
        print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
              f"Python {platform.python_version()}, load {os.getloadavg()[0]:.2f}")
        print("| transport | median steps/s | µs/step | x real time (1 kHz) | runs |")
        print("|---|---|---|---|---|")
        for t in args.transports.split(","):
            rates = []
            for i in range(args.repeat):
                if t == "sil-c-only":
                    rates.append(_c_loop_rate(design.doc, sc, art))
                    continue
                opts = TransportOptions("sil", sil_python_loop=True) if t == "sil-python" else TransportOptions(t)
                r = run(design.doc, sc, art, opts, Path(tmp) / f"{t}{i}", plot=False)
                if r.outcome.error:
                    raise SystemExit(f"{t}: {r.outcome.error}")
                rates.append(r.outcome.steps_done / r.outcome.wall_s)
            med = statistics.median(rates)
            print(f"| {t} | {med:,.0f} | {1e6 / med:.1f} | {med / 1000:.1f} | "
                  + ", ".join(f"{x:,.0f}" for x in rates) + " |")
        print(f"load after: {os.getloadavg()[0]:.2f}")
        for t in ("sil", "sil-python", "serial"):
            if t not in args.transports.split(","):
                continue
            prof = cProfile.Profile()
            opts = TransportOptions("sil", sil_python_loop=True) if t == "sil-python" else TransportOptions(t)
            prof.enable()
            run(design.doc, sc, art, opts, Path(tmp) / f"prof-{t}", plot=False)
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


def _compare(doc, sc, art, against: Path, transports: list[str], repeat: int, tmp: Path) -> None:
    """The lockstep loop of ``against`` (before) and this tree's (after), interleaved (see the docstring)."""
    from pipebot.hil.links.wire_codec import Wire
    from pipebot.hil.results.recorder import Recorder
    from pipebot.hil.runners import lockstep as after
    from pipebot.hil.runners.session import open_link

    spec = importlib.util.spec_from_file_location("lockstep_before", against)
    before = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    sys.modules["lockstep_before"] = before  # its dataclasses look their module up there
    spec.loader.exec_module(before)  # type: ignore[union-attr]
    wire = Wire(art.generated / "pipebot.dbc")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, load {os.getloadavg()[0]:.2f}")
    print("| transport | before: median steps/s | after: median steps/s | after / before | before: harness CPU "
          "µs/step | after: harness CPU µs/step | before runs (steps/s) | after runs (steps/s) |")
    print("|---|---|---|---|---|---|---|---|")
    for t in transports:
        rates: dict[str, list[float]] = {"before": [], "after": []}
        cpu: dict[str, list[float]] = {"before": [], "after": []}
        for i in range(repeat):
            files = {}
            order = (("before", before), ("after", after)) if i % 2 == 0 else (("after", after), ("before", before))
            for name, mod in order:
                folder = tmp / f"cmp-{t}-{name}{i}"
                folder.mkdir(parents=True)
                rec = Recorder(folder, "vcan0", start_unix_s=1_700_000_000.5)
                try:
                    with open_link(TransportOptions("sil" if t in ("sil", "sil-python") else t), art, wire,
                                   folder) as link:
                        c0 = time.process_time()
                        out = mod.run_lockstep(doc, sc, link, wire, rec)
                        cpu[name].append(1e6 * (time.process_time() - c0) / max(out.steps_done, 1))
                finally:
                    rec.close()
                if out.error or out.steps_done != sc.periods(1.0 / float(doc["sampled"]["rate_hz"])):
                    raise SystemExit(f"{t} {name}: {out.error or 'stopped early'}")
                rates[name].append(out.steps_done / out.wall_s)
                files[name] = [(folder / f).read_bytes() for f in ("trajectories.csv", "can.log")]
            if files["before"] != files["after"]:
                raise SystemExit(f"{t}, pair {i}: the two loops wrote different runs")
        b, a = statistics.median(rates["before"]), statistics.median(rates["after"])
        print(f"| {t} | {b:,.0f} | {a:,.0f} | {a / b:.3f} | {statistics.median(cpu['before']):.1f} | "
              f"{statistics.median(cpu['after']):.1f} | " + ", ".join(f"{x:,.0f}" for x in rates["before"])
              + " | " + ", ".join(f"{x:,.0f}" for x in rates["after"]) + " |")
    print(f"load after: {os.getloadavg()[0]:.2f}")


def _c_loop_rate(doc, sc, art) -> float:
    """Steps per second of the C loop alone (one robot, frame capture on, no run folder)."""
    from pipebot.hil.runners.sil_fast import _engine

    engine = _engine(doc, art)  # built and loaded before the clock starts, as a run's firmware is
    t0 = time.perf_counter()
    r = engine.run([sc], capture=0, metrics=False)[0]
    return r.steps / (time.perf_counter() - t0)


if __name__ == "__main__":
    main()
