"""The chunks on this machine: a process pool of ``workers`` processes (in this process when 1)."""
from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
from typing import Any, Iterator

from pipebot.common.child_process import worker_dies_with_parent
from pipebot.hil.sweep.engines import Chunk, run_chunk

CHUNK_TIMEOUT_S = 3600.0
"""The longest wait for the next chunk to finish: an hour (a chunk is seconds to a minute here)."""


def default_workers() -> int:
    """This machine's cores (the ones this process may use)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def run_local(chunks: list[Chunk], workers: int) -> Iterator[list[dict[str, Any]]]:
    """Each chunk's rows, in the order the chunks finish.

    Raises
    ------
    TimeoutError
        No chunk finished within :data:`CHUNK_TIMEOUT_S`.
    """
    if workers <= 1 or len(chunks) <= 1:
        for c in chunks:
            yield run_chunk(c)
        return
    # fork where there is one: the workers start with the harness already imported (seconds each on a loaded
    # machine); this process runs no thread at this point that a fork could copy mid-operation
    ctx = multiprocessing.get_context("fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn")
    # each worker dies with this process, even one killed by SIGKILL (common/child_process.py)
    with concurrent.futures.ProcessPoolExecutor(max_workers=min(workers, len(chunks)), mp_context=ctx,
                                                initializer=worker_dies_with_parent,
                                                initargs=(os.getpid(),)) as pool:
        futures = [pool.submit(run_chunk, c) for c in chunks]
        try:
            pending = set(futures)
            while pending:
                done, pending = concurrent.futures.wait(pending, timeout=CHUNK_TIMEOUT_S,
                                                        return_when=concurrent.futures.FIRST_COMPLETED)
                if not done:
                    raise TimeoutError(f"no chunk of the sweep finished within {CHUNK_TIMEOUT_S:g} s")
                for f in done:
                    yield f.result()
        finally:
            for f in futures:
                f.cancel()
