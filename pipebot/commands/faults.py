"""``pipebot faults``: every built-in fault scenario over each transport, one table."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pipebot.common.errors import UserError
from pipebot.hil.contract.transports import TRANSPORTS


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("faults", help="run every built-in fault scenario over each transport and print what the "
                                      "firmware did: periods to the safe state, recovery, rejections, verdicts")
    p.add_argument("--transports",  # None: the default set, which may shrink; a named one that cannot run is an error
                   help=f"comma-separated (default {','.join(TRANSPORTS)}, of which pil is left out, saying so, "
                        "without QEMU; a transport named here that cannot run is an error)")
    p.add_argument("-o", "--output", metavar="DIR", default="runs/faults", help="default: runs/faults/")
    p.add_argument("--cc", default="gcc", help="C compiler for the firmware (default gcc)")
    p.add_argument("--json", action="store_true", help="print the table as JSON")
    p.add_argument("--scenarios", metavar="NAMES", help="comma-separated fault scenarios (default: all built-in)")
    p.add_argument("-j", "--jobs", type=_jobs, metavar="N",
                   help="runs at once, each in its own process (default: one per core; 1: one after another)")
    p.set_defaults(run=run)


def _jobs(text: str) -> int:
    from pipebot.commands.reproduce import _jobs as jobs

    return jobs(text)


def run(args: argparse.Namespace) -> int:
    from pipebot.hil.runners.fault_runs import after_lines, fault_scenarios, run_all, table_lines

    named = args.transports is not None
    transports = [t.strip() for t in args.transports.split(",") if t.strip()] if named else list(TRANSPORTS)
    for t in transports:
        if t not in TRANSPORTS:
            raise UserError(f"--transports: {t!r} is not one of {', '.join(TRANSPORTS)}")
    if not transports:
        raise UserError("--transports: name at least one of " + ", ".join(TRANSPORTS))
    names = None
    if args.scenarios:
        known = fault_scenarios()
        names = [n.strip() for n in args.scenarios.split(",") if n.strip()]
        for n in names:
            if n not in known:
                raise UserError(f"--scenarios: {n!r} is not a built-in fault scenario ({', '.join(known)})")
    say = (lambda s: print(s, flush=True, file=sys.stderr)) if args.json else (lambda s: print(s, flush=True))
    table = run_all(Path(args.output), transports, args.cc, progress=say, jobs=args.jobs, names=names,
                    named=named)
    if args.json:
        print(json.dumps(table, indent=2, sort_keys=True))
    else:
        print()
        for line in [*table_lines(table), "", *after_lines(table)]:  # within 100 columns
            print(line)
        print(f"\nreport: {Path(args.output) / 'report.html'} (beside it: faults.md, junit.xml)")
    return 0 if table["all_hold"] else 1
