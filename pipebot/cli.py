"""The ``pipebot`` command line: one subcommand per module in pipebot/commands.

A user error (bad config, bad design, missing file) is one line on standard
error and exit status 2, never a traceback. A Ctrl-C wherever it falls (while
the commands are imported, while one runs) is one line and exit status 130;
the commands that run firmware stop it in order first (hil/contract/interrupt.py).
Standard output and error are line-buffered when they are not a terminal, so
that a pipe or a CI log shows each line as it is printed.

This module imports nothing at its top but ``sys``: the console script imports
it before :func:`main` can catch a Ctrl-C, so the imports are inside.
"""
from __future__ import annotations

import sys

# The exit status of a user error.
USAGE_ERROR = 2
# The exit status after a Ctrl-C (128 + SIGINT, the shell's convention).
INTERRUPTED = 130


def build_parser():
    """The parser of every subcommand (argparse.ArgumentParser)."""
    import argparse

    from pipebot import __version__

    parser = argparse.ArgumentParser(
        prog="pipebot", description="From the in-pipe robot's LQR + PID controller to tested fixed-point firmware.")
    parser.add_argument("--version", action="version", version=f"pipebot {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in commands():
        module.add_parser(sub)
    return parser


def commands() -> tuple:
    """The subcommands' modules, in the order ``pipebot --help`` lists them."""
    from pipebot.commands import (build, can_hub, compare, config_doc, design, faults, generate, hil, presets,
                                  report, reproduce, scenarios, sweep, vcan)

    return (reproduce, faults, report, compare, design, generate, build, hil, sweep, can_hub, vcan, presets,
            scenarios, config_doc)


def line_buffered() -> None:
    """Standard output and error flushed at each newline when they are not a terminal (a pipe, a file, CI)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            if stream is not None and not stream.isatty():
                stream.reconfigure(line_buffering=True)
        except (AttributeError, ValueError, OSError):  # a stream replaced by one without reconfigure()
            pass


_stop_noted: list[int] = []
"""SIGINTs seen before a command installed its own handler (:func:`_note_sigint`)."""


def _note_sigint(signum: int, frame: object) -> None:
    """SIGINT at start-up: noted, then raised as Python's own handler does.

    A KeyboardInterrupt raised while a C extension initialises (numpy's, importing ``datetime``) comes out
    as an ImportError, not as a KeyboardInterrupt: the note tells :func:`main` that the ImportError was
    the Ctrl-C.
    """
    _stop_noted.append(signum)
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script (and of ``python -m pipebot``)."""
    command = None
    try:
        import signal

        try:
            if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
                signal.signal(signal.SIGINT, _note_sigint)
        except ValueError:  # not the main thread (an embedding caller): Python's handler stays
            pass
        line_buffered()
        from pipebot.common.errors import UserError

        args = build_parser().parse_args(argv)
        command = args.command
        try:
            status = int(args.run(args) or 0)
            _clear_sigint_note()  # a command that stopped on a Ctrl-C in order returns 130: that is the status
            return status
        except UserError as exc:
            print(f"pipebot {args.command}: {exc}", file=sys.stderr)
            return USAGE_ERROR
        except BrokenPipeError:
            return 0
    except KeyboardInterrupt as exc:  # also a stop signal a command did not turn into its own message
        return interrupted(command, exc)
    except Exception:  # noqa: BLE001 - only when a Ctrl-C came first: then it is the Ctrl-C's doing
        if _stop_noted:
            return interrupted(command)
        raise


def _clear_sigint_note() -> None:
    """Let the exit status be the one returned, also after a Ctrl-C that was caught.

    CPython notes a KeyboardInterrupt that left code run by ``exec()`` of a string (dataclasses, namedtuple,
    a library's generated code) and at exit kills the process with SIGINT, though the exception was caught
    (pythonrun.c, ``run_eval_code_obj``); the next ``exec()`` of a string clears the note.
    """
    exec("None")  # noqa: S102 - a constant string


def interrupted(command: str | None, exc: BaseException | None = None) -> int:
    """One line for a Ctrl-C (or another stop signal) that reached the top; its exit status (130 for SIGINT)."""
    import signal

    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not print a traceback from here
    except ValueError:  # not the main thread
        pass
    status = getattr(exc, "exit_status", INTERRUPTED)
    _clear_sigint_note()
    try:
        print(f"pipebot{' ' + command if command else ''}: {exc if getattr(exc, 'signum', None) else 'interrupted'}",
              file=sys.stderr, flush=True)
    except (OSError, ValueError):  # stderr closed: the status still says it
        pass
    return status


if __name__ == "__main__":
    sys.exit(main())
