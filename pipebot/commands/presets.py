"""``pipebot presets [NAME]``: list the built-in presets, or print one as TOML."""
from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("presets", help="list built-in presets or print one as TOML")
    p.add_argument("name", nargs="?", help="preset to print (start a config with `pipebot presets paper > my.toml`)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pipebot.designer.config import preset_names, preset_text

    if args.name is None:
        for name in preset_names():
            print(name)
        return 0
    print(preset_text(args.name), end="")
    return 0
