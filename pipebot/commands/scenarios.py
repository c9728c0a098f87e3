"""``pipebot scenarios [NAME]``: list the built-in scenarios with their descriptions, or print one as TOML."""
from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scenarios", help="list built-in scenarios or print one as TOML")
    p.add_argument("name", nargs="?",
                   help="scenario to print (start one with `pipebot scenarios paper-3 > my.toml`)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pipebot.hil.robot.scenario import builtin_names, builtin_text, load

    if args.name is not None:
        print(builtin_text(args.name), end="")
        return 0
    names = builtin_names()
    width = max(map(len, names), default=0)
    for name in names:
        # the description's first line: one line per scenario however long a description is
        description = (load(name).description.splitlines() or [""])[0]
        print(f"{name:<{width}}  {description}".rstrip())
    return 0
