"""``pipebot generate``: render the C headers, the C message codec and the DBC from design.json."""
from __future__ import annotations

import argparse

from pipebot.common.paths import DEFAULT_DESIGN, DEFAULT_GENERATED


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("generate", help="render C headers, the C codec and the DBC from design.json")
    p.add_argument("--design", metavar="FILE", default=str(DEFAULT_DESIGN), help=f"default: {DEFAULT_DESIGN}")
    p.add_argument("-o", "--output", metavar="DIR", default=str(DEFAULT_GENERATED), help=f"default: {DEFAULT_GENERATED}/")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pipebot.designer.codegen import generate  # jinja2: only when rendering
    from pipebot.designer.design_file import load_design

    doc = load_design(args.design)
    written = generate(doc, args.output)
    print(f"design {doc['design_hash'][:16]} -> {args.output}/")
    for path, size in written.items():
        print(f"    {path.name:16s} {size:7d} bytes")
    return 0
