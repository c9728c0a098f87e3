"""The runs of ``pipebot reproduce`` and ``pipebot faults``, one per core in worker processes.

The runs are independent (each has its own firmware process and ports), so they go ``jobs`` at once
(:class:`RunPool`); the tables, the progress lines and the figures do not depend on which finished first.
"""
from __future__ import annotations

import contextlib
import multiprocessing
import os
import sys
import threading
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from pipebot.common.child_process import worker_dies_with_parent
from pipebot.common.errors import UserError
from pipebot.designer.firmware_build import Artifacts
from pipebot.hil.results.plots import start_method
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.contract import interrupt
from pipebot.hil.runners import socketcan_runs
from pipebot.hil.runners.run_folders import run_folder_name
from pipebot.hil.runners.session import RunResult, TransportOptions, run

RUN_TIMEOUT_S = 600.0
"""The longest wait for the next of the runs to finish (each run bounds its own waits far below this)."""
RUN_COST = {"pil": 4, "can": 3, "serial": 2, "sil": 1}
"""Relative cost of a run by transport (2,000 steps: pil ~3 s, can ~1.2 s, ...), to submit the longest first
so that the cores finish together; a transport not named (socketcan: one batch on its own thread) costs 0."""


def run_cost(transport: str) -> int:
    """:data:`RUN_COST` of ``transport``; 0 for one it does not name."""
    return RUN_COST.get(transport, 0)


def default_jobs() -> int:
    """Runs at once: one per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _worker_start(parent: int) -> None:
    """A worker's initializer: it dies with ``parent`` (even one killed by SIGKILL), and stops in order on a
    stop signal (hil/contract/interrupt.py)."""
    worker_dies_with_parent(parent)
    interrupt.install_in_worker()


def _run_one(doc: dict[str, Any], name: str, transport: str, art: Artifacts, folder: Path,
             plot: bool, progress: bool = True) -> RunResult:
    """One paper run (in a worker process): the scenario is loaded there, by name.

    A worker that has seen a stop signal starts nothing more: the run raises
    :class:`~pipebot.hil.contract.interrupt.Interrupted` at once, with no result
    and no folder (the table says "not run: interrupted").
    """
    signum = interrupt.stop_noted()
    if signum is not None:
        raise interrupt.Interrupted(signum)
    return run(doc, scenarios.load(name), art, TransportOptions(transport=transport), folder, plot=plot,
               progress=progress)


class RunPool:
    """The paper runs, ``jobs`` at once in worker processes (or one after another here for 1).

    Each run starts its own firmware (host program, hub, QEMU) on its own
    ports and writes its own folder, so runs share nothing but the built
    firmware. Leaving the block cancels what has not started and waits for
    what has (every run bounds its own waits).
    """

    def __init__(self, jobs: int, doc: dict[str, Any], art: Artifacts, runs_dir: Path, plot: bool,
                 cc: str = "gcc") -> None:
        self.jobs, self.doc, self.art, self.runs_dir, self.plot, self.cc = jobs, doc, art, runs_dir, plot, cc
        self._pool: ProcessPoolExecutor | None = None
        self._futures: dict[tuple[str, str], Future] = {}
        self._queue: list[tuple[str, str]] = []  # jobs == 1: what is left to run here, in order
        self._socketcan: list[str] = []          # socketcan runs: one batch (one vcan box), started by start()
        self._socketcan_thread: threading.Thread | None = None
        self.design_json = art.generated.parent / "design.json"

    def __enter__(self) -> RunPool:
        if self.jobs > 1:
            for stream in (sys.stdout, sys.stderr):  # forked workers would flush their copies again
                stream.flush()
            # each worker stops its run in order on a stop signal and writes its folder (hil/contract/interrupt.py),
            # and dies with this process, even one killed by SIGKILL (common/child_process.py)
            self._pool = ProcessPoolExecutor(self.jobs, mp_context=multiprocessing.get_context(start_method()),
                                             initializer=_worker_start, initargs=(os.getpid(),))
        return self

    def _args(self, key: tuple[str, str]) -> tuple:
        name, transport = key
        return self.doc, name, transport, self.art, self.runs_dir / run_folder_name(name, transport), self.plot

    def submit(self, name: str, transport: str) -> None:
        """Queue ``name`` over ``transport`` (runs start in the order queued)."""
        key = (name, transport)
        if transport == socketcan_runs.TRANSPORT:  # batched: see start()
            self._futures[key] = Future()
            self._socketcan.append(name)
        elif self._pool is not None:  # no step counts from runs in parallel: they would overwrite each other
            self._futures[key] = self._pool.submit(_run_one, *self._args(key), False)
        else:
            self._futures[key] = Future()
            self._queue.append(key)

    def start(self) -> None:
        """Start the socketcan runs queued, all in one go on a thread (in one vcan box where the kernel has no
        SocketCAN: hil/runners/socketcan_runs.py), beside the worker processes."""
        if not self._socketcan or self._socketcan_thread is not None:
            return
        names = list(self._socketcan)

        def batch() -> None:
            futures = [self._futures[(n, socketcan_runs.TRANSPORT)] for n in names]
            try:
                got = socketcan_runs.run_all(self.design_json, self.art.generated.parent,
                                             [(n, self.runs_dir / run_folder_name(n, socketcan_runs.TRANSPORT))
                                              for n in names], self.plot, cc=self.cc)
            except Exception as exc:  # noqa: BLE001 - raised again by result(), for each run of the batch
                for f in futures:
                    f.set_exception(exc)
                return
            for n, f in zip(names, futures):
                f.set_result(got[n])

        self._socketcan_thread = threading.Thread(target=batch, name="socketcan-runs", daemon=True)
        self._socketcan_thread.start()

    def done(self, key: tuple[str, str]) -> bool:
        """Whether run ``key`` has finished (or failed)."""
        return self._futures[key].done()

    def result(self, key: tuple[str, str]) -> RunResult:
        """The finished run ``key``; re-raises what stopped it, a worker's death as one line."""
        try:
            return self._futures[key].result(timeout=0)
        except BrokenProcessPool as exc:
            raise UserError(f"{key[0]} over {key[1]}: the run's process died ({exc})") from None

    def wait_any(self) -> None:
        """Until one more run has finished, at most :data:`RUN_TIMEOUT_S`."""
        self.start()
        if self._pool is None and self._queue:
            key = self._queue.pop(0)
            try:
                self._futures[key].set_result(_run_one(*self._args(key)))
            except interrupt.Interrupted as exc:  # stopped here: its result (the run so far) is in the exception
                self._futures[key].set_exception(exc)
                raise
            except Exception as exc:  # noqa: BLE001 - raised again by result(), as from a worker
                self._futures[key].set_exception(exc)
            return
        pending = [f for f in self._futures.values() if not f.done()]
        if pending and not wait(pending, timeout=RUN_TIMEOUT_S, return_when=FIRST_COMPLETED)[0]:
            raise UserError(f"no run finished within {RUN_TIMEOUT_S:g} s")

    def after_stop(self, key: tuple[str, str]) -> tuple[RunResult | None, bool]:
        """Run ``key`` once the pool was stopped by a signal: ``(result, complete)``.

        ``(result, True)`` for a run that finished; ``(the run so far, False)`` for one the signal stopped;
        ``(None, False)`` for one that never started. Another error is raised, as by :meth:`result`.
        """
        f = self._futures.get(key)
        if f is None or f.cancelled() or not f.done():  # None: the signal came before it was submitted
            return None, False
        exc = f.exception(timeout=0)
        if isinstance(exc, interrupt.Interrupted):
            return exc.result, False
        return self.result(key), True

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if isinstance(exc, interrupt.Interrupted):
            self._stop(exc.signum)
        if self._socketcan_thread is not None:  # the box bounds its own run (socketcan_runs.BOX_TIMEOUT_S)
            self._socketcan_thread.join(timeout=socketcan_runs.BOX_TIMEOUT_S)
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)

    def _stop(self, signum: int) -> None:
        """A stop signal: start nothing more, stop what runs (each run writes its folder), at once.

        The runs not started are cancelled; the workers get the signal (a SIGTERM or a ``kill -INT`` reached
        only this process), and a worker that has seen it starts nothing of what it had queued; the socketcan
        batch's box is killed (it runs in its own session, on a thread of this process).
        """
        for (_, transport), f in self._futures.items():
            if transport != socketcan_runs.TRANSPORT:  # the batch's thread sets its own (box killed below)
                f.cancel()  # only what no worker has taken: the rest stops at once in the worker (_run_one)
        self._queue.clear()
        if self._pool is not None:
            for proc in list((self._pool._processes or {}).values()):  # noqa: SLF001 - no public list
                with contextlib.suppress(OSError):
                    os.kill(proc.pid, signum)
        if self._socketcan_thread is not None:
            from pipebot.hil.vcan import box

            box.stop_all()
