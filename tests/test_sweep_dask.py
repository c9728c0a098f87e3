"""Local and Dask sweeps give the same table bit for bit; a worker killed mid-sweep loses no run."""
from __future__ import annotations

import os
import signal
import threading
import time

import pyarrow.parquet as pq
import pytest

from pipebot.hil.sweep import spec_files as specs
from pipebot.hil.sweep.runner import run_sweep

distributed = pytest.importorskip("distributed")

SPEC = """
name = "dask"
scenario = "paper-3"
engine = "{engine}"
[fixed]
"scenario.duration_s" = {duration}
[[grid]]
key = "scenario.initial.phi_deg"
linspace = [-20.0, 20.0, {n}]
[monte_carlo]
draws = 2
seed = 4
[[monte_carlo.param]]
key = "scenario.sensors.imu.noise_std[1]"
dist = "uniform"
low = 0.0
high = 0.01
"""


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as c:
        yield c


@pytest.fixture(scope="module")
def spec() -> specs.Spec:
    return specs.parse(SPEC.format(engine="batch" if _has_batch() else "sil", n=30, duration=0.2), "probe")


@pytest.fixture(scope="module")
def local(spec, tmp_path_factory):
    """The sweep on this machine's pool; later sweeps write into the same folder (its designs are built)."""
    out = tmp_path_factory.mktemp("sweep")
    result = run_sweep(spec, out, workers=2, plots=False)
    return out, pq.read_table(out / "results.parquet"), result


def test_local_and_dask_tables_are_identical(cluster, spec, local):
    out, table, result = local
    assert table.num_rows == 60
    dask = run_sweep(spec, out, dask=cluster.scheduler_address, plots=False)
    assert pq.read_table(out / "results.parquet").equals(table)  # bit for bit, every column
    assert dask.summary["worst"] == result.summary["worst"]
    assert dask.summary["workers"].startswith("dask tcp://")


def test_a_worker_killed_mid_sweep_loses_no_run(cluster, spec, local):
    out, table, _ = local
    with distributed.Client(cluster.scheduler_address, timeout="10s") as watcher:
        killed: list[int] = []

        def kill_one_busy_worker() -> None:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                busy = [w for w, keys in watcher.processing().items()
                        if any(str(k).startswith("pipebot-sweep-chunk-") for k in keys)]
                if busy:  # the worker is running a chunk of the sweep, and holds others
                    pid = watcher.run(os.getpid, workers=[busy[0]])[busy[0]]
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                    return
                time.sleep(0.02)

        t = threading.Thread(target=kill_one_busy_worker, daemon=True)
        t.start()
        result = run_sweep(spec, out, dask=cluster.scheduler_address, plots=False)
        t.join(timeout=70)
    assert killed, "no worker was killed: the sweep ended before chunks were in flight"
    assert result.summary["runs"] == 60
    assert pq.read_table(out / "results.parquet").equals(table)  # every run, each once, the same bits


def _has_batch() -> bool:
    try:
        import pipebot.hil.batch.engine  # noqa: F401
    except ImportError:
        return False
    return True
