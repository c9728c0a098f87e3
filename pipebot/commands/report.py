"""``pipebot report DIR``: the folder's results as one self-contained HTML page, DIR/report.html."""
from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="write DIR/report.html: one self-contained page (figures inline, no network) "
                                      "for a run folder (pipebot hil), a pipebot reproduce, faults or sweep folder",
                       epilog="exit status: 0 written; 2 DIR is missing or not a pipebot folder (one line)")
    p.add_argument("folder", metavar="DIR", help="a run folder (metrics.json), or a reproduce (reproduction.json), "
                                                 "faults (faults.json) or sweep (summary.json) folder")
    p.add_argument("--design", metavar="FILE",
                   help="the design.json the firmware was built from (default: found beside DIR by its hash)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from pipebot.hil.results.html_report import kind_of, write_report

    folder = Path(args.folder)
    from pipebot.hil.sweep.sweep_report import is_sweep_folder, write_sweep_report

    if is_sweep_folder(folder):  # a sweep's page has its own module (hil/sweep/sweep_report.py)
        print(f"report: {write_sweep_report(folder)}")
        return 0
    kind_of(folder)  # a bad DIR is told before the design is read
    design = None
    if args.design:
        from pipebot.designer.design_file import load_design

        design = load_design(args.design)
    print(f"report: {write_report(folder, design)}")
    return 0
