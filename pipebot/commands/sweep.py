"""``pipebot sweep``: one scenario over many parameter values, on this machine's cores or a Dask cluster."""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from pipebot.common.errors import UserError
from pipebot.hil.contract.transports import ENGINES


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="run a scenario over grids and Monte Carlo draws of its parameters "
                                     "(here or on a Dask cluster): a table, summary.json, plots, report.html",
                       epilog="Before it starts it prints its estimate (memory per worker, disk, time) and refuses, "
                              "exit 2, a sweep past the limits unless --force. exit status: 0 the sweep ran (whatever "
                              "its runs' outcomes and checks); 2 bad input, a limit, or no Dask worker. The spec "
                              "format, the checks and a Dask cluster step by step: docs/sweep.md")
    p.add_argument("spec", nargs="?", metavar="SPEC.toml|BUILTIN", help="a spec file or a built-in spec "
                   "(--list names them)")
    p.add_argument("-o", "--output", metavar="DIR", help="where the results go (default: a new folder under runs/)")
    p.add_argument("--workers", type=int, metavar="N", help="processes on this machine (default: its cores)")
    p.add_argument("--dask", metavar="ADDRESS", help="a Dask scheduler, tcp://HOST:8786: the runs go there")
    p.add_argument("--dask-wait", type=float, metavar="S", default=None,
                   help="with --dask: the longest wait for a first worker, or for one when all left (default 30 s)")
    p.add_argument("--force", action="store_true",
                   help="run a sweep past the estimate's limits (memory per worker, disk, designs, 24 h)")
    p.add_argument("--engine", choices=ENGINES, help="default: the spec's (batch unless it says otherwise)")
    p.add_argument("--plots", choices=("all", "none"), default="all", help="draw the PNGs (default all)")
    p.add_argument("--json", action="store_true", help="print summary.json instead of the summary")
    p.add_argument("--list", action="store_true", help="list the built-in specs")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pipebot.hil.sweep import spec_files as specs

    if args.list:
        for name in specs.builtin_names():
            print(f"{name:12s} {specs.load(name).description}")
        return 0
    if not args.spec:
        raise UserError(f"give a spec file or one of: {', '.join(specs.builtin_names())}")
    spec = specs.load(args.spec)  # a bad spec is told before anything runs
    if args.workers is not None and not 1 <= args.workers <= 1024:
        raise UserError(f"--workers {args.workers}: give 1 to 1024")
    if args.dask_wait is not None and not (math.isfinite(args.dask_wait) and 0 < args.dask_wait <= 3600):
        raise UserError(f"--dask-wait {args.dask_wait}: give seconds, more than 0 and at most 3600")
    if args.dask_wait is not None and args.dask is None:
        raise UserError("--dask-wait needs --dask ADDRESS")
    from pipebot.hil.results.run_folder import safe_slug
    from pipebot.hil.sweep.runner import run_sweep

    out = Path(args.output) if args.output else Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-sweep-{safe_slug(spec.name)}"
    result = run_sweep(spec, out, args.engine, args.workers, args.dask, plots=args.plots == "all", force=args.force,
                       dask_wait_s=args.dask_wait)
    s = result.summary
    if args.json:
        sys.stdout.write(json.dumps(s, indent=2, sort_keys=True) + "\n")
        return 0
    o = s["outcomes"]
    print(f"{spec.name}: {s['runs']} runs of {spec.scenario} on {s['engine']} ({s['workers']}) in {s['wall_s']:.1f} s; "
          f"{s['designs_made']} design{'s' * (s['designs_made'] != 1)} made")
    print(f"  stabilized {o['stabilized']}, saturated {o['saturated']}, failed {o['failed']}; errors {s['errors']}")
    if s["checks"]:
        rate = f"{s['pass_rate']:.1%}" if s["pass_rate"] is not None else "n/a"
        print(f"  checks: {s['passed']} of {s['runs']} runs passed every check ({rate}), {s['failed_checks']} "
              f"failed one")
        for name, r in s["pass_rate_per_check"].items():
            print(f"  {r:7.1%}  {name}")
    else:
        print("  no checks (the spec's [checks] chose none: the outcome is the verdict)")
    for col in ("peak_torque_Nm", "saturation_s", "headroom_bits", "metric.phi_settle_s", "metric.psi_settle_s"):
        w = s["worst"][col]
        if "value" in w:
            shown = [f"{k}={_fmt(v)}" for k, v in w["values"].items()]
            more = f", ... {len(shown) - 4} more" if len(shown) > 4 else ""
            without = f"; {w['runs_without_value']} runs without a value" if w["runs_without_value"] else ""
            print(f"  worst {col}: {w['value']:.4g} in {w['run_id']} ({', '.join(shown[:4])}{more}){without}")
    print(f"results in {out}/ (results.parquet, results.csv, summary.json, report.html"
          f"{', ' + ', '.join(Path(p).name for p in s['plots'].values()) if s['plots'] else ''})")
    if s["first_failing"]:
        print(f"first failing run {s['first_failing']['run_id']}, alone:\n  {s['first_failing']['rerun']}")
    return 0


def _fmt(v) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)
