"""Stop signals (SIGINT, SIGTERM, SIGHUP) end a run in order, not wherever they fall.

Inside :func:`stop_on_signals` a stop signal raises :class:`Interrupted` in
the main thread, at once (a blocking ``select`` returns to run the handler):
every ``with`` block on the way out stops what it started (the firmware
process, the CAN hub, QEMU), and the run writes what it did. While results
are written (:func:`deferred`) a signal is only noted; it is raised when the
block ends, so no file is left half-written. After the first signal, later
ones are noted and not raised again: the way out is bounded (every wait on a
process or socket is), and a second Ctrl-C must not cut it short.

The exit status is the shell's convention, 128 + the signal number: 130 for
SIGINT, 143 for SIGTERM, 129 for SIGHUP.
"""
from __future__ import annotations

import contextlib
import os
import signal
from typing import Any, Iterator

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Interrupted(KeyboardInterrupt):
    """A stop signal arrived; ``signum`` says which, ``result`` (when set) is the run written so far."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)  # args = (signum,): pickles back from a worker process
        self.signum = int(signum)
        self.result: Any = None

    @property
    def name(self) -> str:
        """``SIGINT``, ``SIGTERM``, ..."""
        return signal.Signals(self.signum).name

    @property
    def exit_status(self) -> int:
        """128 + the signal number."""
        return 128 + self.signum

    def __str__(self) -> str:
        return f"interrupted by {self.name}"


class _State:
    owner: int | None = None   # the pid that installed the handlers
    worker = False             # a pool's worker (install_in_worker): once stopped, it runs nothing more
    deferring = 0              # depth of deferred() blocks
    raised: int | None = None  # the signal already raised (later ones are only noted)
    pending: int | None = None  # a signal noted while deferring


def _handler(signum: int, frame: object) -> None:
    if os.getpid() != _State.owner:
        # a child forked from this process (the figure worker) gets the default action, not our exception
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)
        return
    if _State.deferring or _State.raised is not None:
        if _State.pending is None and _State.raised is None:
            _State.pending = signum
        return
    _State.raised = signum
    raise Interrupted(signum)


@contextlib.contextmanager
def stop_on_signals() -> Iterator[None]:
    """Turn SIGINT, SIGTERM and SIGHUP into :class:`Interrupted` in this process (restored on exit).

    Call it from the main thread (Python runs signal handlers there only).
    A forked worker that should stop in order calls it again in its own process.
    """
    saved = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    before = (_State.owner, _State.deferring, _State.raised, _State.pending)
    _State.owner, _State.deferring, _State.raised, _State.pending = os.getpid(), 0, None, None
    for s in STOP_SIGNALS:
        signal.signal(s, _handler)
    try:
        yield
    finally:
        for s, h in saved.items():
            signal.signal(s, h)
        _State.owner, _State.deferring, _State.raised, _State.pending = before


def install_in_worker() -> None:
    """For the life of a worker process (a ``ProcessPoolExecutor`` initializer): a stop signal raises only
    inside a run (:func:`allowed`).

    An idle worker only notes it (no traceback from its queue wait), and the
    next run it is handed stops at once, so that a stopped pool ends quickly.
    """
    _State.owner, _State.deferring, _State.raised, _State.pending = os.getpid(), 1, None, None
    _State.worker = True
    for s in STOP_SIGNALS:
        signal.signal(s, _handler)


def stop_noted() -> int | None:
    """The stop signal this process has seen (raised or only noted), or None: a worker checks it before it
    starts a run, so that a stopped pool starts nothing more."""
    if not active():
        return None
    return _State.raised if _State.raised is not None else _State.pending


def active() -> bool:
    """Whether this process turns stop signals into :class:`Interrupted`."""
    return _State.owner == os.getpid()


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Hold a stop signal until the block ends (results being written), then raise it.

    Without :func:`stop_on_signals` in force this does nothing.
    """
    _State.deferring += 1
    try:
        yield
    finally:
        _State.deferring -= 1
    if not _State.deferring and _State.pending is not None and active():
        signum, _State.pending = _State.pending, None
        _State.raised = signum
        raise Interrupted(signum)


def hold() -> None:
    """Begin a short section that a stop signal must not cut (a recorder row); :func:`release` ends it.

    The same as :func:`deferred` without a context manager's cost, for code run every step.
    """
    _State.deferring += 1


def release() -> None:
    """End a :func:`hold` section: a stop signal that came meanwhile is raised now."""
    _State.deferring -= 1
    if not _State.deferring and _State.pending is not None and active():
        signum, _State.pending = _State.pending, None
        _State.raised = signum
        raise Interrupted(signum)


@contextlib.contextmanager
def allowed() -> Iterator[None]:
    """Inside a :func:`deferred` block: let a signal raise at once here (the run itself).

    A signal noted before the block is raised on entry; in a pool's worker, so is one already raised (by an
    earlier run): a stopped worker runs nothing more, whatever it is handed after the signal.
    """
    depth, _State.deferring = _State.deferring, 0
    try:
        if _State.pending is not None and active():
            signum, _State.pending = _State.pending, None
            _State.raised = signum
            raise Interrupted(signum)
        if _State.worker and _State.raised is not None and active():
            raise Interrupted(_State.raised)
        yield
    finally:
        _State.deferring = depth
