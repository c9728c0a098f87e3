"""Child processes that die with pipebot, even when pipebot is killed with SIGKILL.

A SIGKILL runs no ``finally`` and no handler: what pipebot started (the host firmware program in its own
session, QEMU, the vcan box, the run pool's workers) would go on for ever. Linux can tie a child's life to
its parent's: ``prctl(PR_SET_PDEATHSIG, sig)`` makes the kernel send ``sig`` to the child when the parent
goes. :func:`die_with_parent` is the ``preexec_fn`` of every long-lived ``subprocess.Popen`` in pipebot, and
:func:`worker_dies_with_parent` the first thing a pool worker does. Elsewhere than Linux both do nothing.

Two cases the prctl alone misses, and what covers them:

- the parent died between the fork and the prctl: the child is then already an orphan, so it compares
  ``getppid()`` with the parent it was forked from and exits at once if they differ;
- the death signal fires when the parent *thread* that forked the child ends, not the process: a child
  started from a worker thread dies when that thread returns. pipebot starts each such child from the
  thread that also waits for it and stops it (the run's thread, the socketcan batch's thread), never from
  a thread that ends first;
- a child that makes processes of its own without the prctl (user-mode Linux's helper processes): the
  death signal kills only the child. :func:`watch_group` starts a small watcher that kills the child's
  whole process group once this process is gone.

The preexec function runs in the forked child before ``exec``: it only calls a C function resolved here,
in the parent, and ``os.getppid``; it allocates nothing that another thread's lock could hold.
"""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
from typing import Callable

PR_SET_PDEATHSIG = 1
"""linux/prctl.h: the signal the kernel sends this process when its parent thread exits."""

_prctl: Callable[..., int] | None = None
if sys.platform.startswith("linux"):
    try:
        _prctl = ctypes.CDLL(None, use_errno=True).prctl
        _prctl.argtypes = (ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong)
        _prctl.restype = ctypes.c_int
    except (OSError, AttributeError):  # a libc without prctl: children then only die when stopped in order
        _prctl = None


def supported() -> bool:
    """Whether children can be tied to this process's life here (Linux with prctl)."""
    return _prctl is not None


def _tie(parent: int, sig: int) -> None:
    if _prctl is not None:
        _prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        if os.getppid() != parent:  # the parent died before the prctl: no signal will come
            os._exit(128 + int(sig))


def die_with_parent(sig: int = signal.SIGKILL) -> Callable[[], None]:
    """A ``preexec_fn`` for ``subprocess.Popen``: the child gets ``sig`` when this process (thread) ends.

    Parameters
    ----------
    sig : int
        The signal the child receives when its parent dies (default SIGKILL: nothing of it can outlive
        pipebot; the host program and QEMU hold nothing that needs saving).

    Returns
    -------
    callable
        The function to pass as ``preexec_fn`` (it records this process as the parent now, before the fork).

    Examples
    --------
    >>> import subprocess
    >>> subprocess.run(["true"], preexec_fn=die_with_parent(), check=True).returncode
    0
    """
    parent = os.getpid()
    sig = int(sig)

    def preexec() -> None:
        _tie(parent, sig)

    return preexec


def worker_dies_with_parent(parent: int, sig: int = signal.SIGKILL) -> None:
    """In a pool's worker process (its initializer): die with ``sig`` when ``parent`` ends.

    Parameters
    ----------
    parent : int
        The pid of the process that made the pool (``os.getpid()`` there, passed in the initializer's
        arguments: if it already died, this worker exits at once).
    sig : int
        The signal, default SIGKILL. The worker's own children (the firmware of its run) die with it in turn.
    """
    _tie(int(parent), int(sig))


WATCH_PERIOD_S = 0.2
"""How often the group watcher looks whether its parent and the group are still there."""

_WATCHER = """
import os, signal, sys, time
parent, group, period = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
while True:
    try:
        os.killpg(group, 0)
    except (ProcessLookupError, PermissionError):
        break  # the group ended: nothing to watch
    if os.getppid() != parent:
        try:
            os.killpg(group, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        break
    time.sleep(period)
"""


def watch_group(group: int) -> subprocess.Popen | None:
    """A watcher that kills process group ``group`` (SIGKILL) as soon as this process is gone.

    For a child in a session of its own that makes processes the death signal does not reach (user-mode
    Linux: hil/vcan/box.py). The watcher is a child of this process, in its own session (a Ctrl-C at the
    terminal does not reach it); it looks every :data:`WATCH_PERIOD_S` whether this process and the group
    are there, and ends when either is gone, so it never outlives the group. Not on Linux: None.

    Parameters
    ----------
    group : int
        The process group (the child's pid, for a child started with ``start_new_session=True``).

    Returns
    -------
    subprocess.Popen or None
        The watcher (it ends by itself; nothing to stop).
    """
    if _prctl is None:
        return None
    return subprocess.Popen([sys.executable, "-S", "-c", _WATCHER, str(os.getpid()), str(int(group)),
                             str(WATCH_PERIOD_S)], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True, close_fds=True)
