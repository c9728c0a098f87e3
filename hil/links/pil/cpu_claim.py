"""QEMU on a CPU of its own: a lock file per CPU, and the child started with that CPU's affinity.

QEMU runs on one CPU (:func:`claim_cpu`) when it can have one to itself.
Its cost is not the guest's ~240 instructions a step but the hand-over of
each UART byte (one a time, 60 a step) between its I/O thread and its CPU
thread: ~107 context switches a step, most of them wake-ups across cores.
On one core they are cheaper: for 2,000 lockstep steps of paper-1 QEMU's
CPU time fell from 3.4 to 2.7 s and the loop from 3.2 to 3.0 s (2 cores,
shared). Two QEMUs on one core would take twice as long, so each CPU is
held with a lock file while QEMU runs, and a QEMU that finds every CPU held
is not pinned. The guest does not see it: ``-icount`` counts instructions,
not host time.
"""
from __future__ import annotations

import fcntl
import os
import subprocess
import tempfile
from pathlib import Path
from typing import IO, Any

CPU_LOCK_NAME = "pipebot-qemu-cpu{}.lock"
"""Lock file (in the temp folder) held by the QEMU pinned to that CPU (:func:`claim_cpu`)."""


def claim_cpu(lock_dir: str | Path | None = None) -> tuple[int | None, IO | None]:
    """A CPU that no other pinned QEMU holds, and the open lock file that holds it.

    Each CPU this process may run on has a lock file; the first one whose
    ``flock`` is free is taken (non-blocking) and kept until the file is
    closed, or the process ends (the kernel drops the lock then).

    Parameters
    ----------
    lock_dir : path, optional
        Where the lock files are; the temp folder by default.

    Returns
    -------
    (int, file) or (None, None)
        (None, None) with fewer than 2 CPUs or every CPU held: do not pin.
    """
    if not hasattr(os, "sched_setaffinity"):  # Linux only
        return None, None
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return None, None
    folder = Path(lock_dir) if lock_dir else Path(tempfile.gettempdir())
    for cpu in cpus:
        try:
            f = open(folder / CPU_LOCK_NAME.format(cpu), "a")
        except OSError:
            return None, None
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return cpu, f
        except OSError:
            f.close()
    return None, None


def popen_on_cpu(cmd: list[str], cpu: int | None, **kw: Any) -> subprocess.Popen:
    """``Popen(cmd)`` with the child (and every thread it makes) on ``cpu`` (None: anywhere).

    The calling thread's affinity is set for the fork and put back: a child
    inherits its parent thread's mask (Linux: ``sched_setaffinity(0)`` is
    the calling thread only), and no ``preexec_fn`` is needed.
    """
    if cpu is None:
        return subprocess.Popen(cmd, **kw)
    old = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {cpu})
    try:
        return subprocess.Popen(cmd, **kw)
    finally:
        os.sched_setaffinity(0, old)
