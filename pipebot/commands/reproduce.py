"""``pipebot reproduce``: the paper's experiments end to end, claim by claim."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from designer.errors import UserError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reproduce", help="design, generate, build and run paper-1..3 over each transport; "
                                         "print the paper's claims beside what was measured",
                       epilog="exit status: 0 the table was written; 2 an error (one line); 130 interrupted by "
                              "SIGINT (143 SIGTERM, 129 SIGHUP): the runs stop and write their folders")
    p.add_argument("--transports", default="sil,serial,can,pil",
                   help="comma-separated (default sil,serial,can,pil; pil is left out, saying so, without QEMU)")
    p.add_argument("-o", "--output", metavar="DIR", default="runs/reproduce", help="default: runs/reproduce/")
    p.add_argument("--cc", default="gcc", help="C compiler for the firmware (default gcc)")
    p.add_argument("--json", action="store_true", help="print the table as JSON")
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
    from hil.runners.reproduce import run_all
    from hil.runners.session import TRANSPORTS

    transports = [t.strip() for t in args.transports.split(",") if t.strip()]
    for t in transports:
        if t not in TRANSPORTS:
            raise UserError(f"--transports: {t!r} is not one of {', '.join(TRANSPORTS)}")
    from hil.runners.interrupt import Interrupted, stop_on_signals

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
    print()
    print_table(table)
    figures = {"all": "  (plots: fig4.png, runs/)", "summary": "  (plot: fig4.png)", "none": ""}[args.plots]
    print(f"\nreport: {Path(args.output) / 'reproduction.md'}{figures}")
    return 0


def print_table(table: dict) -> None:
    cols = table["columns"]
    head = ["claim", "paper", *cols, "verdict"]
    body = [[r["claim"], r["paper"], *(r["measured"].get(c, "") + ("" if r["passed"].get(c) is None else
                                                                  (" ok" if r["passed"][c] else " NO"))
                                       for c in cols), r["verdict"]] for r in table["rows"]]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *body)]
    for line in [head, ["-" * w for w in widths], *body]:
        print("  ".join(str(x).ljust(w) for x, w in zip(line, widths)).rstrip())
    for name, same in table["bit_identical"].items():
        print(f"{name}: torques {'bit-identical' if same else 'DIFFER'} over {', '.join(cols[1:])}")
    for where, err in table["errors"].items():
        print(f"{where}: {err}")
    for note in table.get("notes", []):
        print(note)
