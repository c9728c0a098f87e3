"""The chunks on an existing Dask distributed cluster (``pipebot sweep --dask tcp://HOST:8786``).

The same :class:`~pipebot.hil.sweep.engines.Chunk` objects as on this machine go to the cluster's workers through
``distributed.Client.submit``: :func:`~pipebot.hil.sweep.engines.run_chunk` is a pure function of its chunk, so the
rows are the same bit for bit. A worker that dies takes its chunks with it; the scheduler runs them again on
another worker (Dask's ``allowed-failures``, 3 by default), and a chunk that raised is retried
:data:`RETRIES` times. The rows that come back are counted against the runs sent (the caller checks each
run id comes back once). The workers need pipebot installed (the same version) and, for the firmware
engines, gcc: each builds a design it does not find on its disk.
"""
from __future__ import annotations

from typing import Any, Iterator

from pipebot.common.errors import UserError
from pipebot.hil.sweep.engines import Chunk, run_chunk

CONNECT_TIMEOUT_S = 10.0
CHUNK_TIMEOUT_S = 3600.0
"""The longest wait for the next chunk to come back: an hour."""
RETRIES = 2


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


def run_dask(chunks: list[Chunk], client: Any) -> Iterator[list[dict[str, Any]]]:
    """Each chunk's rows, as the cluster finishes them; ``client`` (:func:`connect`) is closed at the end.

    Raises
    ------
    TimeoutError
        No chunk came back within :data:`CHUNK_TIMEOUT_S`.
    """
    from distributed import wait

    with client:
        # pure=False: every chunk is its own task even if two were equal; retries for a chunk that raised
        futures = [client.submit(run_chunk, c, pure=False, retries=RETRIES, key=f"pipebot-sweep-chunk-{k}-{id(c)}")
                   for k, c in enumerate(chunks)]
        pending = set(futures)
        while pending:
            done, pending = wait(list(pending), timeout=CHUNK_TIMEOUT_S, return_when="FIRST_COMPLETED")
            if not done:
                raise TimeoutError(f"no chunk came back from the cluster within {CHUNK_TIMEOUT_S:g} s")
            for f in done:
                yield f.result(timeout=CHUNK_TIMEOUT_S)
                f.release()
