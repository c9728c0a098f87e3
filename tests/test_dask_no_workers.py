"""A Dask sweep with no live worker says so within seconds and ends (exit 2), on a real distributed scheduler.

Before: the sweep submitted its chunks to a scheduler without workers and waited in silence for up to an
hour (CHUNK_TIMEOUT_S), then raised a TimeoutError.
"""
from __future__ import annotations

import io
import subprocess
import sys
import threading
import time

import pytest

from pipebot.common.errors import UserError
from pipebot.hil.sweep import dask_runner, spec_files as specs
from pipebot.hil.sweep.runner import run_sweep

distributed = pytest.importorskip("distributed")

SPEC = """
name = "nobody"
scenario = "paper-3"
engine = "float"
[fixed]
"scenario.duration_s" = 0.1
[[grid]]
key = "scenario.initial.phi_deg"
linspace = [-20.0, 20.0, 40]
"""


@pytest.fixture()
def empty_cluster():
    """A scheduler of its own with no worker (LocalCluster, n_workers=0)."""
    with distributed.LocalCluster(n_workers=0, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=50) as c:
        yield c


def test_no_worker_is_told_within_seconds_and_ends_with_exit_2(empty_cluster, tmp_path):
    address = empty_cluster.scheduler_address
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC)
    out = tmp_path / "out"
    t = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "pipebot", "sweep", str(spec), "-o", str(out), "--dask", address,
                        "--dask-wait", "4"], capture_output=True, text=True, timeout=120)
    elapsed = time.monotonic() - t
    assert r.returncode == 2, r.stderr
    lines = r.stderr.splitlines()
    assert lines == [f"waiting for Dask workers at {address}: none yet (at most 4 s)",
                     f"pipebot sweep: no Dask worker joined {address} in 4 s: start one with "
                     f"`dask worker {address} --nthreads 1` (or give --dask-wait SECONDS)"], r.stderr
    assert elapsed < 60  # the wait is 4 s, the rest is start-up: not an hour
    assert not out.exists()  # told before anything was made


def test_a_worker_that_joins_while_waited_for_runs_the_sweep(empty_cluster, tmp_path):
    said = io.StringIO()

    def join_later() -> None:
        time.sleep(2.5)  # after the "none yet" line (1 s)
        empty_cluster.scale(1)

    threading.Thread(target=join_later, daemon=True).start()
    result = run_sweep(specs.parse(SPEC, "probe"), tmp_path, dask=empty_cluster.scheduler_address, plots=False,
                       progress=said, dask_wait_s=60)
    assert result.summary["runs"] == 40
    lines = said.getvalue().splitlines()
    assert lines[0] == f"waiting for Dask workers at {empty_cluster.scheduler_address}: none yet (at most 60 s)"
    assert lines[1].startswith("sweep: estimate 40 runs x 100 steps on float (dask ") and "1 worker now" in lines[1]


def test_workers_that_all_leave_mid_sweep_end_it_within_the_wait(empty_cluster, tmp_path):
    """The one worker leaves after the first chunk; the rest are never run: one line, not an hour."""
    from pipebot.hil.sweep.plan import make_plan
    from pipebot.hil.sweep.runner import chunks_of

    empty_cluster.scale(1)
    spec = specs.parse(SPEC.replace("0.1", "10.0"), "probe")  # 40 runs of about 0.4 s: the worker leaves first
    chunks = chunks_of(make_plan(spec, tmp_path), "float", 16, 10_000)
    assert len(chunks) >= 10
    client = dask_runner.connect(empty_cluster.scheduler_address)
    dask_runner.wait_for_workers(client, empty_cluster.scheduler_address, 60)
    rows = dask_runner.run_dask(chunks, client, empty_cluster.scheduler_address, wait_s=3)
    next(rows)  # one chunk back
    empty_cluster.scale(0)
    t = time.monotonic()
    with pytest.raises(UserError) as err:
        for _ in rows:
            pass
    assert time.monotonic() - t < 60
    text = str(err.value)
    assert text.startswith(f"every Dask worker left {empty_cluster.scheduler_address} and none came back in 3 s: ")
    assert "chunks not done" in text and "\n" not in text
