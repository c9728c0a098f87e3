"""``pipebot hil``: run a scenario against the firmware over sil, serial or CAN."""
from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING

from designer.errors import UserError

if TYPE_CHECKING:
    from hil.results.plots import FigureWorker


def add_transport_arguments(p: argparse.ArgumentParser) -> None:
    """The transport flags, shared with ``pipebot reproduce``."""
    p.add_argument("--port", help="serial: a port name or pyserial URL (default: start the host program on a pty)")
    p.add_argument("--baud", type=int, default=921600, help="serial baud for the link budget (default 921600)")
    p.add_argument("--can-interface", help="python-can interface (default: a socketcand hub started for the run)")
    p.add_argument("--can-channel", default="vcan0", help="CAN channel (default vcan0)")
    p.add_argument("--can-bitrate", type=int, default=1_000_000, help="CAN bit rate for the bus and its budget")
    p.add_argument("--can-option", action="append", default=[], metavar="KEY=VALUE",
                   help="extra python-can bus option (repeatable)")
    p.add_argument("--external-firmware", action="store_true",
                   help="the firmware runs elsewhere (a board): do not start the host program")
    p.add_argument("--allow-hash-mismatch", action="store_true", help="accept a firmware built from another design")
    p.add_argument("--design", metavar="FILE", default="build/design.json", help="default: build/design.json")
    p.add_argument("--build-dir", metavar="DIR", default="build", help="where the firmware is built (default build/)")
    p.add_argument("--cc", default="gcc", help="C compiler for the firmware (default gcc)")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("hil", help="run a scenario against the firmware (sil, serial, can or pil) and check it")
    p.add_argument("--scenario", default="paper-3", help="built-in name (paper-1..3) or a TOML file (default paper-3)")
    p.add_argument("--transport", choices=("sil", "serial", "can", "pil"), default="sil",
                   help="pil: the Cortex-M image in QEMU over its emulated UART")
    p.add_argument("--core", choices=("cortex-m3", "cortex-m4"), default="cortex-m3", help="pil: the microcontroller")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep: the harness owns the clock (bit-for-bit repeatable); realtime: the firmware "
                        "runs on its own clock and the plant on the wall clock (latency, jitter, deadlines)")
    p.add_argument("-o", "--output", metavar="RUN_DIR", help="run folder (default: a new folder under runs/)")
    p.add_argument("--plots", choices=("all", "none"), default="all",
                   help="all: draw the run's fig4.png (default); none: no figure")
    add_transport_arguments(p)
    p.set_defaults(run=run)


def transport_options(args: argparse.Namespace, transport: str):
    from hil.runners.session import TransportOptions

    extra = {}
    for item in args.can_option:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UserError(f"--can-option {item!r}: expected KEY=VALUE")
        extra[key] = value
    return TransportOptions(transport=transport, port=args.port, baud=args.baud, can_interface=args.can_interface,
                            can_channel=args.can_channel, can_bitrate=args.can_bitrate, can_options=extra,
                            start_firmware=not args.external_firmware, mode=getattr(args, "mode", "lockstep"),
                            core=getattr(args, "core", "cortex-m3"))


def run(args: argparse.Namespace) -> int:
    from hil.results.plots import FigureWorker

    if args.plots == "none" or args.mode == "realtime":
        # realtime: nothing may compete with the run for the cores; the figure follows it, in this process
        return _run(args, None, args.plots != "none")
    # lockstep: the figure's process starts first and imports matplotlib while this one imports the harness
    # and runs; only the drawing is left when the run ends
    with FigureWorker() as figures:
        return _run(args, figures, True)


def _run(args: argparse.Namespace, figures: FigureWorker | None, plot: bool) -> int:
    from designer.design_file import load_design

    doc = load_design(args.design)  # a missing design is told before the harness is imported

    from designer.firmware_build import build_firmware
    from hil.robot import scenario as scenarios
    from hil.runners.session import run as run_session

    sc = scenarios.load(args.scenario)
    art = build_firmware(doc, args.build_dir, args.cc)
    if args.transport == "pil":
        from dataclasses import replace

        art = replace(art, elf=build_firmware(doc, args.build_dir, target=args.core).elf)
    folder = Path(args.output) if args.output else Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{sc.name}-{args.transport}"
    result = run_session(doc, sc, art, transport_options(args, args.transport), folder, args.allow_hash_mismatch,
                         plot=plot, figures=figures)
    for line in result.budget:
        print(f"link budget  {line}")
    o = result.outcome
    rate = f", {o.steps_done / o.wall_s:.0f} steps/s" if o.wall_s else ""
    print(f"{sc.name} over {args.transport}: {o.steps_done} steps in {o.wall_s:.2f} s{rate}; "
          f"firmware states {' -> '.join(o.states_seen) or '?'}")
    lat = result.timing.get("command_latency") if result.timing else None
    if lat and lat["median_ms"] is not None:
        j = result.timing["jitter_ms"]
        print(f"  command latency median {lat['median_ms']:.3f} ms, p99 {lat['p99_ms']:.3f} ms, max {lat['max_ms']:.3f} ms; "
              f"jitter {j['std']:.3f} ms std; late periods {result.timing['harness_late_periods']}, "
              f"firmware overruns {result.timing['firmware_overruns']}")
    ins = result.timing.get("instructions_per_step") if result.timing else None
    if ins and ins["steps"]:
        print(f"  {ins['core']}: {ins['min']} / {ins['median']:g} / {ins['max']} instructions per control step "
              f"(min / median / max over {ins['steps']} steps, QEMU -icount)")
    for c in result.checks:
        print(f"  {'PASS' if c.passed else 'FAIL'}  {c.name}: {c.metric} = {_fmt(c.measured)} (needs {c.compare} {c.threshold})")
    print(f"results in {folder}/")
    if o.error:
        raise UserError(f"{o.error} (the run so far is in {folder}/)")
    return 0 if result.passed else 1


def _fmt(v) -> str:
    return "none" if v is None else f"{v:.4g}"
