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
                       epilog="exit status: 0 the table was written and every claim holds or fails as declared "
                              "`known`; 1 a claim does not hold (or one declared `known` holds: remove `known`), as "
                              "`pipebot hil`; 2 an error (one line); 130 interrupted by "
                              "SIGINT (143 SIGTERM, 129 SIGHUP): the runs stop at once and write their folders, and "
                              "the table of what ran is written")
    p.add_argument("--transports",  # None: the default set, which may shrink; a named one that cannot run is an error
                   help=f"comma-separated (default {','.join(ALL_TRANSPORTS)}, of which pil is left out, saying so, "
                        "without QEMU; socketcan (can over SocketCAN vcan0, in a user-mode Linux box where the kernel "
                        "has none: docs/ci.md) without SocketCAN and without the box; a transport named here that "
                        "cannot run is an error)")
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

    named = args.transports is not None
    transports = [t.strip() for t in args.transports.split(",") if t.strip()] if named else list(ALL_TRANSPORTS)
    for t in transports:
        if t not in ALL_TRANSPORTS:
            raise UserError(f"--transports: {t!r} is not one of {', '.join(ALL_TRANSPORTS)}")
    from pipebot.hil.contract.interrupt import Interrupted, stop_on_signals

    quiet = args.json
    try:
        with stop_on_signals():  # SIGINT, SIGTERM, SIGHUP: every run stops in order and writes its folder
            table = run_all(Path(args.output), transports, args.cc, plots=args.plots, jobs=args.jobs, named=named,
                            progress=(lambda s: print(s, flush=True, file=sys.stderr)) if quiet else
                            (lambda s: print(s, flush=True)))
    except Interrupted as exc:
        out = Path(args.output)
        if exc.result is None:
            print(f"pipebot reproduce: {exc} before the runs started; no table was written", file=sys.stderr)
        else:
            print(f"pipebot reproduce: {exc}; the runs are stopped (each that had started is in {out / 'runs'}/ "
                  f"with what it did); the table of what ran is in {out / 'reproduction.md'} (claims not run say "
                  f"\"not run: interrupted\")", file=sys.stderr)
        return exc.exit_status
    failed = 1 if table.get("failing") else 0  # FAIL or XPASS: the one rule of hil/contract/checks.py
    if args.json:
        print(json.dumps(table, indent=2, sort_keys=True))
        return failed
    from pipebot.hil.results.claims_table import table_lines

    print()
    for line in table_lines(table, wide=args.wide):
        print(line)
    figures = {"all": ", fig4.png, runs/*/fig4.png", "summary": ", fig4.png", "none": ""}[args.plots]
    print(f"\nreport: {Path(args.output) / 'report.html'} (beside it: reproduction.md, junit.xml{figures})")
    return failed

