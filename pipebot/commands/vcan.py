"""``pipebot vcan -- COMMAND ...``: run COMMAND where a SocketCAN ``vcan0`` is up.

Where the kernel has SocketCAN, vcan0 is made there (as root; otherwise the
line to run as root is printed) and COMMAND runs directly. Where it has none,
COMMAND runs inside a user-mode Linux box with vcan0 up (hil/vcan/box.py),
its output streamed and its exit status returned. docs/ci.md.
"""
from __future__ import annotations

import argparse
import math
import subprocess
import sys

from pipebot.common.errors import UserError

MODES = ("auto", "native", "box")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("vcan", help="run a command with a SocketCAN vcan0 up (natively or in a user-mode Linux box)",
                       description="Run COMMAND with SocketCAN interfaces up: in this kernel where it has "
                                   "SocketCAN, else inside a user-mode Linux box (apt-get install "
                                   "user-mode-linux kmod iproute2).")
    p.add_argument("--channel", action="append", metavar="NAME",
                   help="vcan interface to create (repeatable; default vcan0)")
    p.add_argument("--mode", choices=MODES, default="auto",
                   help="native: this kernel's SocketCAN; box: user-mode Linux; auto (default): native where "
                        "socket(AF_CAN) works, else the box")
    p.add_argument("--mem", default="1024M", help="the box's memory (default 1024M; touched pages only)")
    p.add_argument("--timeout", type=float, default=3600.0, metavar="S",
                   help="stop COMMAND after S seconds, exit 124 (default 3600)")
    p.add_argument("--no-xsave-shim", action="store_true",
                   help="do not preload the ptrace XSAVE shim into the box's kernel (docs/ci.md)")
    p.add_argument("--status", action="store_true", help="say what this machine offers, run nothing")
    p.add_argument("-v", "--verbose", action="store_true", help="say on stderr how it ran (boot time, exit)")
    p.add_argument("argv", nargs=argparse.REMAINDER, metavar="-- COMMAND ...", help="the command and its arguments")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pipebot.hil.vcan import box, native

    channels = tuple(args.channel or ["vcan0"])
    for ch in channels:
        if not ch or len(ch) > 15 or not all(c.isalnum() or c in "_-." for c in ch):
            raise UserError(f"--channel {ch!r}: not an interface name (up to 15 letters, digits, _ - .)")
    if not math.isfinite(args.timeout) or args.timeout <= 0:  # nan compares False with everything
        raise UserError(f"--timeout {args.timeout:g}: must be positive and finite (seconds, for example 600)")
    command = args.argv[1:] if args.argv[:1] == ["--"] else args.argv
    here = native.probe(channels)
    if args.status:
        return _status(here, channels)
    if not command:
        raise UserError("no command: pipebot vcan -- COMMAND [ARGS...]")
    mode = args.mode
    if mode == "auto":
        mode = "native" if here.af_can_error is None else "box"
    if mode == "native":
        if here.af_can_error is not None:
            raise UserError(f"--mode native: {here.af_can_error}; use --mode box (user-mode Linux)")
        if here.missing:
            why = native.create(here.missing)
            if why:
                raise UserError(f"{', '.join(here.missing)} missing and cannot be made: {why}")
        return _run_here(command, args.timeout)
    result = box.run_in_box(command, channels, mem=args.mem, timeout_s=args.timeout, shim=not args.no_xsave_shim)
    if result.error:
        print(f"pipebot vcan: {result.error}", file=sys.stderr)
    if args.verbose:
        boot = f"{result.boot_s:.2f} s" if result.boot_s is not None else "never"
        print(f"pipebot vcan: box booted to the command in {boot}; exit {result.returncode} after "
              f"{result.wall_s:.2f} s", file=sys.stderr)
    return result.returncode


def _run_here(command: list[str], timeout_s: float) -> int:
    from pipebot.common.child_process import die_with_parent

    try:
        proc = subprocess.Popen(command, preexec_fn=die_with_parent())  # it never outlives pipebot
    except OSError as exc:
        raise UserError(f"cannot run {command[0]}: {exc.strerror or exc}") from None
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        print(f"pipebot vcan: {command[0]} did not finish in {timeout_s:g} s; stopped", file=sys.stderr)
        return 124
    except KeyboardInterrupt:
        proc.kill()
        proc.wait()
        print(f"pipebot vcan: interrupted; {command[0]} stopped", file=sys.stderr)
        return 130


def _status(here, channels: tuple[str, ...]) -> int:
    from pipebot.hil.vcan import box

    if here.af_can_error is None:
        state = "ready" if not here.missing else f"works; missing {', '.join(here.missing)}"
        print(f"native SocketCAN: {state}")
    else:
        print(f"native SocketCAN: no ({here.af_can_error})")
    try:
        tools = box.find_tools()
        print(f"box: user-mode Linux {tools.version} with CAN modules ({tools.kernel})")
    except UserError as exc:
        print(f"box: unavailable ({exc})")
        return 1 if here.af_can_error is not None else 0
    return 0
