"""The chunks on an existing Dask distributed cluster (``pipebot sweep --dask tcp://HOST:8786``).

The same :class:`~pipebot.hil.sweep.engines.Chunk` objects as on this machine go to the cluster's workers through
``distributed.Client.submit``: :func:`~pipebot.hil.sweep.engines.run_chunk` is a pure function of its chunk, so the
rows are the same bit for bit. A worker that dies takes its chunks with it; the scheduler runs them again on
another worker (Dask's ``allowed-failures``, 3 by default), and a chunk that raised is retried
:data:`RETRIES` times. The rows that come back are counted against the runs sent (the caller checks each
run id comes back once). The workers need pipebot installed (the same version) and, for the firmware
engines, gcc: each builds a design it does not find on its disk.

A cluster without workers would hold the chunks for ever: :func:`wait_for_workers` waits at most
:data:`WORKER_WAIT_S` (``pipebot sweep --dask-wait``) for the first one, saying so after a second, and
:func:`run_dask` ends the sweep when every worker has been gone that long (one line each, exit 2).
"""
from __future__ import annotations

import time
from typing import Any, Callable, Iterator

from pipebot.common.errors import UserError
from pipebot.hil.sweep.engines import Chunk, run_chunk

CONNECT_TIMEOUT_S = 10.0
CHUNK_TIMEOUT_S = 3600.0
"""The longest wait for the next chunk to come back: an hour."""
RETRIES = 2
WORKER_WAIT_S = 30.0
"""The longest wait for a first worker, or for one to come back when all have left."""
POLL_S = 0.25


def address_of(client: Any, given: Any) -> str:
    """The scheduler's address for messages (``given`` may be a cluster object)."""
    if isinstance(given, str):
        return given
    try:
        return str(client.scheduler.address)
    except AttributeError:
        return type(given).__name__


def workers_of(client: Any) -> dict[str, dict[str, Any]]:
    """The scheduler's live workers: address -> its info (``nthreads``, ``memory_limit``)."""
    return dict(client.scheduler_info(n_workers=-1).get("workers", {}))


def wait_for_workers(client: Any, address: str, wait_s: float = WORKER_WAIT_S,
                     say: Callable[[str], None] = lambda line: None) -> dict[str, dict[str, Any]]:
    """The live workers, once there is one; waits at most ``wait_s`` seconds.

    ``say`` gets one line when none has joined after a second (a sweep must not wait in silence).

    Raises
    ------
    UserError
        No worker joined within ``wait_s``: the line says how to start one.
    """
    start = time.monotonic()
    told = False
    while True:
        workers = workers_of(client)
        if workers:
            return workers
        waited = time.monotonic() - start
        if waited >= wait_s:
            raise UserError(f"no Dask worker joined {address} in {wait_s:g} s: start one with "
                            f"`dask worker {address} --nthreads 1` (or give --dask-wait SECONDS)")
        if not told and waited >= 1.0:
            say(f"waiting for Dask workers at {address}: none yet (at most {wait_s:g} s)")
            told = True
        time.sleep(POLL_S)


def connect(address: Any):
    """A ``distributed.Client`` of the scheduler at ``address`` (``tcp://HOST:8786``) or of a cluster object.

    Raises
    ------
    UserError
        distributed is not installed, or the scheduler cannot be reached within :data:`CONNECT_TIMEOUT_S`.
    """
    try:
        from distributed import Client
    except ImportError:
        raise UserError("--dask needs the distributed package: pip install 'dask[distributed]'") from None
    try:
        return Client(address, timeout=f"{CONNECT_TIMEOUT_S}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise UserError(f"--dask {address}: cannot reach the scheduler ({exc.__class__.__name__}: "
                        f"{' '.join(str(exc).split())[:200]})") from None


def run_dask(chunks: list[Chunk], client: Any, address: str = "the scheduler",
             wait_s: float = WORKER_WAIT_S) -> Iterator[list[dict[str, Any]]]:
    """Each chunk's rows, as the cluster finishes them; ``client`` (:func:`connect`) is closed at the end.

    Raises
    ------
    TimeoutError
        No chunk came back within :data:`CHUNK_TIMEOUT_S`.
    UserError
        Every worker left and none came back within ``wait_s``.
    """
    from distributed import wait

    with client:
        # pure=False: every chunk is its own task even if two were equal; retries for a chunk that raised
        futures = [client.submit(run_chunk, c, pure=False, retries=RETRIES, key=f"pipebot-sweep-chunk-{k}-{id(c)}")
                   for k, c in enumerate(chunks)]
        pending = set(futures)
        last_chunk = last_worker = time.monotonic()
        while pending:
            try:  # a short wait, to watch the workers between (distributed's wait raises when it times out)
                done, pending = wait(list(pending), timeout=min(1.0, wait_s), return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = set()
            now = time.monotonic()
            if not done:
                if workers_of(client):
                    last_worker = now
                elif now - last_worker >= wait_s:
                    raise UserError(f"every Dask worker left {address} and none came back in {wait_s:g} s: "
                                    f"{len(pending)} of {len(futures)} chunks not done; start one with "
                                    f"`dask worker {address} --nthreads 1`")
                if now - last_chunk >= CHUNK_TIMEOUT_S:
                    raise TimeoutError(f"no chunk came back from the cluster within {CHUNK_TIMEOUT_S:g} s")
                continue
            last_chunk = last_worker = now
            for f in done:
                yield f.result(timeout=CHUNK_TIMEOUT_S)
                f.release()
