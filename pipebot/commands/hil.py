"""``pipebot hil``: run a scenario against the firmware over sil, serial or CAN."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from pipebot.common.errors import UserError
from pipebot.common.paths import DEFAULT_BUILD_DIR, DEFAULT_DESIGN
from pipebot.hil.contract.transports import TRANSPORTS

if TYPE_CHECKING:
    from pipebot.hil.results.plots import FigureWorker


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
    p.add_argument("--answer-timeout", type=float, default=1.0, metavar="S",
                   help="lockstep: the longest wait for a step's answer before it counts as missed (default 1). "
                        "It is the whole wait until an answer was lost; then the wait adapts to the measured "
                        "answer times (srtt + 4 rttvar, from 5 ms up to S), so a lost answer is cheap")
    p.add_argument("--allow-hash-mismatch", action="store_true", help="accept a firmware built from another design")
    p.add_argument("--design", metavar="FILE", default=str(DEFAULT_DESIGN), help=f"default: {DEFAULT_DESIGN}")
    p.add_argument("--build-dir", metavar="DIR", default=str(DEFAULT_BUILD_DIR),
                   help=f"where the firmware is built (default {DEFAULT_BUILD_DIR}/)")
    p.add_argument("--cc", default="gcc", help="C compiler for the firmware (default gcc)")


EXIT_STATUSES = """exit status:
  0    every check passed, or failed as declared `known` (a known deviation: KNOWN)
  1    a check failed (FAIL), or one declared `known` passed (XPASS: remove `known`)
  2    an error: bad input, or the run could not go on (the firmware died, the link broke); one line on
       stderr, and the run folder holds what was done (junit.xml has an <error>)
  3    a realtime run that is not valid: the host, not the firmware, missed its deadlines (its sends more
       than half a period late in over 1 % of the periods, or a gap between sends as long as the
       firmware's watchdog); this comes before 2 and 1, whose causes such a run cannot tell
  130  interrupted by SIGINT (Ctrl-C); 143 by SIGTERM, 129 by SIGHUP (128 + the signal): the firmware is
       stopped and the run so far is written"""

CHECK_FAILED, ERROR, NOT_VALID = 1, 2, 3


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("hil", help="run a scenario against the firmware (sil, serial, can or pil) and check it",
                       epilog=EXIT_STATUSES, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="paper-3", help="built-in name (paper-1..3, or a fault scenario: see `pipebot faults`) or a TOML file "
                        "(default paper-3)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="set a scenario key before it is validated (repeatable): initial.phi_deg=12.5, "
                        "sensors.seed=7, plant.diameter_m=0.35, sensors.imu.noise_std=[0.001,0,0,0]")
    p.add_argument("--transport", choices=TRANSPORTS, default="sil",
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
    from pipebot.hil.runners.session import TransportOptions

    extra = {}
    for item in args.can_option:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UserError(f"--can-option {item!r}: expected KEY=VALUE")
        extra[key] = value
    timeout = getattr(args, "answer_timeout", 1.0)
    if not 0.001 <= timeout <= 60.0:  # also refuses nan
        raise UserError(f"--answer-timeout {timeout:g}: give a number of seconds from 0.001 to 60")
    return TransportOptions(transport=transport, port=args.port, baud=args.baud, can_interface=args.can_interface,
                            can_channel=args.can_channel, can_bitrate=args.can_bitrate, can_options=extra,
                            start_firmware=not args.external_firmware, mode=getattr(args, "mode", "lockstep"),
                            core=getattr(args, "core", "cortex-m3"), answer_timeout_s=timeout)


def run(args: argparse.Namespace) -> int:
    from pipebot.hil.results.plots import FigureWorker
    from pipebot.hil.contract.interrupt import Interrupted, stop_on_signals

    try:
        with stop_on_signals():  # SIGINT, SIGTERM, SIGHUP: the run stops, its folder is written
            if args.plots == "none" or args.mode == "realtime":
                # realtime: nothing may compete with the run for the cores; the figure follows it, in this process
                return _run(args, None, args.plots != "none")
            # lockstep: the figure's process starts first and imports matplotlib while this one imports the
            # harness and runs; only the drawing is left when the run ends
            with FigureWorker() as figures:
                return _run(args, figures, True)
    except Interrupted as exc:
        r = exc.result
        if r is None:
            print(f"pipebot hil: {exc} before the run started", file=sys.stderr)
        else:
            o = r.outcome
            print(f"pipebot hil: {exc} at step {o.steps_done} of {r.steps_planned} ({o.wall_s:.2f} s); the firmware "
                  f"is stopped and the run so far is in {r.folder}/", file=sys.stderr)
        return exc.exit_status


def _run(args: argparse.Namespace, figures: FigureWorker | None, plot: bool) -> int:
    from pipebot.designer.design_file import load_design

    doc = load_design(args.design)  # a missing design is told before the harness is imported

    from pipebot.hil.robot import scenario as scenarios

    # a bad scenario (and too few or too many steps, a pipe the arm cannot reach) is told before the harness is
    # imported or anything written
    overrides = dict(scenarios.parse_assignment(item) for item in getattr(args, "overrides", []))
    sc = scenarios.load(args.scenario, overrides)
    sc.periods(1.0 / float(doc["sampled"]["rate_hz"]))
    if sc.plant:
        from pipebot.hil.robot.plant import params_from_design

        sc.params(params_from_design(doc))

    from pipebot.designer.firmware_build import build_firmware
    from pipebot.hil.results.run_folder import default_run_folder
    from pipebot.hil.contract.interrupt import Interrupted
    from pipebot.hil.runners.session import run as run_session

    art = build_firmware(doc, args.build_dir, args.cc)
    if args.transport == "pil":
        from dataclasses import replace

        art = replace(art, elf=build_firmware(doc, args.build_dir, target=args.core).elf)
    folder = Path(args.output) if args.output else default_run_folder(sc.name, args.transport)  # the name is made safe
    try:
        result = run_session(doc, sc, art, transport_options(args, args.transport), folder, args.allow_hash_mismatch,
                             plot=plot, figures=figures)
    except Interrupted as exc:
        if exc.result is not None:
            _summary(exc.result, sc.name, args.transport)
        raise
    _summary(result, sc.name, args.transport)
    _report(folder, doc, figures)
    print(f"results in {folder}/ (report.html)")
    o = result.outcome
    if result.not_valid:  # first: a run the host starved ends in errors that are not the firmware's
        also = f"; and then: {o.error}" if o.error else ""
        print(f"pipebot hil: realtime run not valid: {result.not_valid}{also} (results in {folder}/)", file=sys.stderr)
        return NOT_VALID
    if o.error:
        print(f"pipebot hil: {o.error} (the run so far is in {folder}/)", file=sys.stderr)
        return ERROR
    return 0 if result.passed else CHECK_FAILED


def _report(folder: Path, doc: dict, figures: FigureWorker | None) -> None:
    """report.html, last: by the figure process where there is one (Jinja2 is imported there, during the run)."""
    try:
        if figures is not None:
            figures.submit_report(folder, doc)
            figures.result()
        else:
            from pipebot.hil.results.html_report import write_report

            write_report(folder, doc)
    except (RuntimeError, OSError, UserError) as exc:  # the results are written: say so, and go on
        print(f"pipebot hil: report.html not written ({exc})", file=sys.stderr)


def _summary(result, name: str, transport: str) -> None:
    """What was done, also when the run stopped early: steps, time, states, timing, checks."""
    from pipebot.hil.contract.checks import verdict_counts

    for line in result.budget:
        print(f"link budget  {line}")
    o = result.outcome
    rate = f", {o.steps_done / o.wall_s:.0f} steps/s" if o.wall_s else ""
    of = f" of {result.steps_planned}" if o.steps_done != result.steps_planned else ""
    print(f"{name} over {transport}: {o.steps_done}{of} steps in {o.wall_s:.2f} s{rate}; "
          f"firmware states {' -> '.join(o.states_seen) or 'none reported'}")
    tm = result.timing or {}
    lat = tm.get("command_latency")
    if lat and lat["median_ms"] is not None:
        j = tm["jitter_ms"]
        print(f"  firmware: command latency median {lat['median_ms']:.3f} ms, p99 {lat['p99_ms']:.3f} ms, "
              f"max {lat['max_ms']:.3f} ms; jitter {j['std']:.3f} ms std; overruns {tm['firmware_overruns']}")
    late = tm.get("harness_lateness")
    if late and late["median_ms"] is not None:
        print(f"  harness:  its sends late by median {late['median_ms']:.3f} ms, p99 {late['p99_ms']:.3f} ms, "
              f"max {late['max_ms']:.3f} ms; {tm['harness_late_periods']} of {o.steps_done} periods late by more "
              f"than half a period; longest gap between sends {_fmt(tm['harness_max_send_gap_ms'])} ms")
    if o.refused_answers:  # answers the design refused (hil/contract/answers.py): not acted on
        print(f"  refused {sum(o.refused_answers.values())} answers of the firmware: "
              + ", ".join(f"{why} {n}" for why, n in sorted(o.refused_answers.items())))
    ins = result.timing.get("instructions_per_step") if result.timing else None
    if ins and ins["steps"]:
        print(f"  {ins['core']}: {ins['min']} / {ins['median']:g} / {ins['max']} instructions per control step "
              f"(min / median / max over {ins['steps']} steps, QEMU -icount)")
        from pipebot.hil.results.claims_table import INSTRUCTION_NOTE_SHORT

        print(f"    ({INSTRUCTION_NOTE_SHORT})")
    judged = not o.error and not result.not_valid
    for c in result.checks:
        mark = c.verdict if judged else "n/a"
        note = f"; {c.note}" if judged and c.note else ""
        print(f"  {mark:<5}  {c.name}: {c.metric} = {_fmt(c.measured)} (needs {c.compare} {c.threshold}){note}")
    if result.checks and not judged:
        print("  (checks not judged: " + ("the realtime run is not valid" if result.not_valid else
                                          "the run did not complete") + ")")
    elif result.checks:
        print("  checks: " + verdict_counts([c.verdict for c in result.checks]))



def _fmt(v) -> str:
    return "none" if v is None else f"{v:.4g}"
