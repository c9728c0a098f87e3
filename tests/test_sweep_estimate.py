"""Before a sweep starts: its estimate in one line, and a refusal past the limits unless --force.

Before: `scenario.duration_s = 600` on a 1,000-point grid allocated about 9 GiB per worker (125-robot batch
chunks of 600,000 steps), and a 10^5-value config grid made 10^5 designs without a word for minutes.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipebot import cli
from pipebot.hil.sweep import estimate as est, plan, spec_files as specs
from pipebot.hil.sweep.runner import build_designs, chunks_of

LONG = """
name = "long"
scenario = "paper-3"
[fixed]
"scenario.duration_s" = 600.0
[[grid]]
key = "scenario.initial.phi_deg"
linspace = [-20.0, 20.0, 1000]
"""
DESIGNS = """
name = "designs"
scenario = "paper-3"
[[grid]]
key = "config.pipe.diameter_m"
linspace = [0.2, 0.44, 100000]
"""


def test_a_600_s_scenario_on_1000_points_stays_within_a_chunk_budget(tmp_path):
    spec = specs.parse(LONG, "probe")
    e = est.estimate(spec, "batch", 2, tmp_path)
    assert e.steps == 600_000 and e.runs == 1000
    assert e.chunk_runs == 8  # 512 MiB / (600,000 steps x 100 B): not the 125 robots it was
    assert e.memory_per_worker_bytes < 2**30
    chunks = chunks_of(plan.make_plan(spec), "batch", 2, e.steps)
    assert max(len(c.runs) for c in chunks) == 8 and sum(len(c.runs) for c in chunks) == 1000
    # a paper-3 sweep keeps its chunks: 1,681 runs in chunks of 211 on 2 workers, as before
    assert est.chunk_size("batch", 1681, 2, 2000) == 211


def test_the_memory_estimate_holds_for_a_measured_chunk(tmp_path):
    """One chunk of 12 robots x 50,000 steps in a process of its own: its peak resident memory."""
    spec_text = LONG.replace("600.0", "50.0").replace("1000]", "48]")
    spec = specs.parse(spec_text, "probe")
    e = est.estimate(spec, "batch", 1, tmp_path)
    p = plan.make_plan(spec, tmp_path)
    build_designs(p, "batch")
    probe = f"""
from pipebot.hil.sweep import plan, spec_files as specs
from pipebot.hil.sweep.runner import chunks_of
from pipebot.hil.sweep.engines import run_chunk
from pathlib import Path
spec = specs.parse({spec_text!r}, "probe")
p = plan.make_plan(spec, Path({str(tmp_path)!r}))
chunks = chunks_of(p, "batch", 1, {e.steps})
assert len(chunks[0].runs) == {e.chunk_runs} == 12, len(chunks[0].runs)
def status(key):
    line = next(ln for ln in open("/proc/self/status") if ln.startswith(key + ":"))
    return int(line.split()[1]) * 1024
with open("/proc/self/clear_refs", "w") as f:  # the peak (VmHWM) starts again from here: the chunk's alone
    f.write("5")
before = status("VmRSS")
rows = run_chunk(chunks[0])
after = status("VmHWM")
print(before, after, len(rows))
"""
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    before, after, n = map(int, r.stdout.split())
    assert n == 12
    in_flight = e.memory_per_worker_bytes - est.PROCESS_BYTES
    assert after <= e.memory_per_worker_bytes, (before, after, e)
    assert 0.4 * in_flight <= after - before <= 1.5 * in_flight, (after - before, in_flight)


def test_a_config_grid_of_10_5_values_is_refused_at_once_in_one_line(tmp_path):
    spec = tmp_path / "designs.toml"
    spec.write_text(DESIGNS)
    out = tmp_path / "out"
    t = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "pipebot", "sweep", str(spec), "-o", str(out), "--workers", "1"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 2 and lines[0].startswith("sweep: estimate 100000 runs x 2000 steps on batch")
    assert "100000 designs" in lines[0]
    assert lines[1].startswith("pipebot sweep: up to 100000 designs to make and build, more than 100: fewer "
                               "config.* values") and lines[1].endswith("; --force runs it anyway")
    assert not out.exists()  # nothing made
    assert time.monotonic() - t < 60  # seconds, not the minutes of 10^5 designs


def test_force_runs_it_anyway(tmp_path):
    spec = tmp_path / "designs.toml"
    spec.write_text(DESIGNS)
    p = subprocess.Popen([sys.executable, "-m", "pipebot", "sweep", str(spec), "-o", str(tmp_path / "out"),
                          "--workers", "1", "--force"], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                         text=True, start_new_session=True)
    try:
        lines = [p.stderr.readline() for _ in range(2)]  # bounded by the timeout in finally
        assert lines[0].startswith("sweep: estimate 100000 runs")
        assert lines[1].startswith("sweep: --force: up to 100000 designs to make and build")
        deadline = time.monotonic() + 60
        while not (tmp_path / "out" / "designs").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert (tmp_path / "out" / "designs").exists()  # it goes on and makes them
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
        p.stderr.close()


def test_the_limits_in_words():
    spec = specs.parse(LONG, "probe")
    e = est.estimate(spec, "pil", 2, Path("."), ram_bytes=2 * 2**30, free_bytes=10 * 2**20)
    bad = est.problems(e)
    assert len(bad) == 3, bad
    assert bad[0].startswith("about 1.34 GiB per worker, more than 512 MiB (half the RAM over 2 workers)")
    assert bad[1].startswith("about ") and "to write, 10 MiB free" in bad[1]
    assert bad[2].startswith("about 50.") and bad[2].endswith("more than 24.0 h: fewer runs or more workers")
    assert est.problems(est.estimate(specs.load("roa"), "batch", 2, Path("."))) == []


def test_the_estimate_is_printed_and_kept_in_the_summary(tmp_path, capsys):
    spec = tmp_path / "s.toml"
    spec.write_text(LONG.replace("600.0", "0.1").replace("1000]", "3]"))
    assert cli.main(["sweep", str(spec), "-o", str(tmp_path / "out"), "--workers", "1", "--plots", "none"]) == 0
    err = capsys.readouterr().err
    assert err.startswith("sweep: estimate 3 runs x 100 steps on batch (local, 1 worker), 1 design: about ")
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["estimate"]["runs"] == 3 and s["estimate"]["steps"] == 100 and s["estimate"]["time_s"] > 0


@pytest.mark.parametrize("args, says", [
    (["--dask-wait", "5"], "--dask-wait needs --dask ADDRESS"),
    (["--dask", "tcp://127.0.0.1:9", "--dask-wait", "nan"], "--dask-wait nan: give seconds"),
    (["--dask", "tcp://127.0.0.1:9", "--dask-wait", "0"], "--dask-wait 0.0: give seconds"),
])
def test_bad_dask_wait_is_one_line(args, says, capsys):
    assert cli.main(["sweep", "roa", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and says in err
