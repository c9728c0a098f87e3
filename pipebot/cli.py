"""The ``pipebot`` command line: one subcommand per module in pipebot/commands.

A user error (bad config, bad design, missing file) is one line on standard
error and exit status 2, never a traceback.
"""
from __future__ import annotations

import argparse
import sys

from pipebot import __version__
from pipebot.commands import (build, can_hub, config_doc, design, faults, generate, hil, presets, report, reproduce,
                              scenarios, sweep, vcan)
from pipebot.common.errors import UserError

COMMANDS = (reproduce, faults, report, design, generate, build, hil, sweep, can_hub, vcan, presets, scenarios,
            config_doc)

# The exit status of a user error.
USAGE_ERROR = 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pipebot", description="From the in-pipe robot's LQR + PID controller to tested fixed-point firmware.")
    parser.add_argument("--version", action="version", version=f"pipebot {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS:
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except UserError as exc:
        print(f"pipebot {args.command}: {exc}", file=sys.stderr)
        return USAGE_ERROR
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
