"""``pipebot reproduce``: the paper's experiments end to end, claim by claim."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pipebot.common.errors import UserError
from pipebot.hil.contract.transports import ALL_TRANSPORTS


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reproduce", help="design, generate, build and run paper-1..3 over each transport; "
                                         "print the paper's claims beside what was measured",
                       epilog="exit status: 0 the table was written; 2 an error (one line); 130 interrupted by "
                              "SIGINT (143 SIGTERM, 129 SIGHUP): the runs stop and write their folders")
    p.add_argument("--transports", default=",".join(ALL_TRANSPORTS),
                   help=f"comma-separated (default {','.join(ALL_TRANSPORTS)}; pil is left out, saying so, without "
                        "QEMU; socketcan (can over SocketCAN vcan0, in a user-mode Linux box where the kernel has "
                        "none: docs/ci.md) without SocketCAN and without the box)")
    p.add_argument("-o", "--output", metavar="DIR", default="runs/reproduce", help="default: runs/reproduce/")
    p.add_argument("--cc", default="gcc", help="C compiler for the firmware (default gcc)")
    p.add_argument("--json", action="store_true", help="print the table as JSON")
    p.add_argument("--wide", action="store_true",
                   help="one column per transport, one line per claim (default: fit 120 columns; columns that "
                        "measured the same share a cell)")
    p.add_argument("--plots", choices=("all", "summary", "none"), default="summary",
                   help="summary: DIR/fig4.png only (default); all: also each run's fig4.png; none: no figure")
    p.add_argument("-j", "--jobs", type=_jobs, metavar="N",
                   help="runs at once, each in its own process (default: one per core; 1: one after another)")
    p.set_defaults(run=run)


def _jobs(text: str) -> int:
    try:
        n = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n}: at least 1")
    return n


def run(args: argparse.Namespace) -> int:
    from pipebot.hil.runners.reproduce import run_all

    transports = [t.strip() for t in args.transports.split(",") if t.strip()]
    for t in transports:
        if t not in ALL_TRANSPORTS:
            raise UserError(f"--transports: {t!r} is not one of {', '.join(ALL_TRANSPORTS)}")
    from pipebot.hil.contract.interrupt import Interrupted, stop_on_signals

    quiet = args.json
    try:
        with stop_on_signals():  # SIGINT, SIGTERM, SIGHUP: every run stops in order and writes its folder
            table = run_all(Path(args.output), transports, args.cc, plots=args.plots, jobs=args.jobs,
                            progress=(lambda s: print(s, flush=True, file=sys.stderr)) if quiet else
                            (lambda s: print(s, flush=True)))
    except Interrupted as exc:
        print(f"pipebot reproduce: {exc}; the firmware processes are stopped, each run that had started is in "
              f"{Path(args.output) / 'runs'}/ with what it did (metrics.json, junit.xml); no table was written",
              file=sys.stderr)
        return exc.exit_status
    if args.json:
        print(json.dumps(table, indent=2, sort_keys=True))
        return 0
    from pipebot.hil.results.claims_table import table_lines

    print()
    for line in table_lines(table, wide=args.wide):
        print(line)
    figures = {"all": ", fig4.png, runs/*/fig4.png", "summary": ", fig4.png", "none": ""}[args.plots]
    print(f"\nreport: {Path(args.output) / 'report.html'} (beside it: reproduction.md, junit.xml{figures})")
    return 0

