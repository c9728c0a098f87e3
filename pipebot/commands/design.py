"""``pipebot design``: compute the controller and write ``design.json``."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from pipebot.common.errors import UserError
from pipebot.common.paths import DEFAULT_BUILD_DIR

if TYPE_CHECKING:
    from pipebot.designer.config import Config


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("design", help="compute LQR and PID gains, fixed-point formats; write design.json")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--config", metavar="FILE", help="TOML design config")
    src.add_argument("--preset", metavar="NAME", help="built-in preset (default: paper)")
    p.add_argument("--rate", type=float, metavar="HZ", help="control rate, overrides control.rate_hz")
    p.add_argument("--discrete", action="store_true", help="design K with dlqr on the ZOH plant at the rate")
    p.add_argument("-o", "--output", metavar="DIR", default=str(DEFAULT_BUILD_DIR),
                   help=f"where design.json goes (default: {DEFAULT_BUILD_DIR}/)")
    p.add_argument("--json", action="store_true", help="print design.json to standard output instead of the summary")
    p.set_defaults(run=run)


def load_config(args: argparse.Namespace) -> Config:
    """The config named by ``--config``/``--preset``, with ``--rate`` applied."""
    from pipebot.designer import config

    cfg = config.load(args.config, args.preset)
    if args.rate is not None:
        try:
            cfg = cfg.with_rate(args.rate)
        except config.ConfigError as exc:
            raise config.ConfigError(f"--rate: {str(exc).split(': ', 1)[-1]}") from None
    return cfg


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args)  # a bad config is told before the numerics are imported
    # the designer's numerics (python-control, scipy) load here, not when the parser is built
    from pipebot.designer.design import make_design
    from pipebot.designer.design_file import canonical_json
    from pipebot.common.fileio import write_atomic
    from pipebot.designer.design_summary import summary

    design = make_design(cfg, discrete=args.discrete)
    text = canonical_json(design.doc)
    out = Path(args.output) / "design.json"
    try:
        write_atomic(out, text)
    except OSError as exc:
        raise UserError(f"-o {args.output}: cannot write design.json ({exc.strerror or exc.__class__.__name__})") from None
    if args.json:
        sys.stdout.write(text)
    else:
        print(summary(design))
        print(f"\nwrote {out}")
    return 0
