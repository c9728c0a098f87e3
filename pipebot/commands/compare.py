"""``pipebot compare A B``: two run (or reproduce, faults, sweep) folders side by side, B the baseline."""
from __future__ import annotations

import argparse

EPILOG = """a sample passes when |a - b| <= max(abs, rel * |b|), b the baseline's (Simulink Test's baseline
criteria); default: exact, for every signal and metric, frames and checks compared (a lockstep run repeats bit
for bit, and its torques are the same on every transport). --tol FILE (TOML, docs/compare.md):
  [signals.phi_rad]
  abs = 1e-6
  rel = 1e-3
  [metrics]
  rel = 1e-6
  [frames]
  compare = false

exit status: 0 within tolerance; 1 beyond it; 2 bad input (a folder missing or not a pipebot folder, folders of
two kinds, a bad tolerance file: one line)"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="compare two run folders (or reproduce, faults, sweep folders) against "
                                       "tolerances: every signal, metric, check and frame",
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a", metavar="A", help="a run folder (pipebot hil -o), or a reproduce, faults or sweep folder")
    p.add_argument("b", metavar="B", help="the baseline: a folder of the same kind")
    p.add_argument("--tol", metavar="FILE", help="tolerances (TOML; default: exact)")
    p.add_argument("-o", "--output", metavar="DIR",
                   help="write DIR/compare.json, compare.md and a figure of the differing signals (compare.png)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from pipebot.common.errors import UserError
    from pipebot.hil.results import compare_report
    from pipebot.hil.results.compare_runs import compare
    from pipebot.hil.results.compare_tolerance import Tolerances, load

    tol = load(args.tol) if args.tol else Tolerances()  # a bad file is told before a folder is read
    result = compare(args.a, args.b, tol)
    print(compare_report.text(result), end="")
    if args.output:
        out = Path(args.output)
        try:
            written = compare_report.write(result, out)
        except OSError as exc:
            raise UserError(f"{out}: cannot write the comparison there ({exc.strerror or type(exc).__name__})") \
                from None
        print(f"written: {', '.join(str(p) for p in written)}")
    return 0 if result.ok else 1
