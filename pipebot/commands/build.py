"""``pipebot build``: regenerate if the design changed, then build the host program and the SIL library."""
from __future__ import annotations

import argparse

from pipebot.common.paths import DEFAULT_BUILD_DIR, DEFAULT_DESIGN


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("build", help="build the host firmware program and the SIL library with gcc or clang")
    p.add_argument("--design", metavar="FILE", default=str(DEFAULT_DESIGN), help=f"default: {DEFAULT_DESIGN}")
    p.add_argument("--cc", default="gcc", help="C compiler (default gcc; clang works too)")
    p.add_argument("-o", "--output", metavar="DIR", default=str(DEFAULT_BUILD_DIR),
                   help=f"build folder (default: {DEFAULT_BUILD_DIR}/)")
    p.add_argument("--target", choices=("host", "cortex-m3", "cortex-m4"), default="host",
                   help="host: the Linux program and SIL library (default); cortex-m3/m4: the microcontroller image")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pipebot.designer.design_file import load_design
    from pipebot.designer.firmware_build import build_firmware  # jinja2, the templates: only when building

    doc = load_design(args.design)
    art = build_firmware(doc, args.output, args.cc, target=args.target)
    if art.regenerated:
        print(f"design {doc['design_hash'][:16]} changed: regenerated {art.generated}/")
    if art.elf is not None:
        print(f"{args.target} image  {art.elf}")
        return 0
    print(f"host program  {art.host_program}")
    print(f"SIL library   {art.sil_library}")
    return 0
