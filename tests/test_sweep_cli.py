"""`pipebot sweep` end to end: the float, sil and batch engines, the files, the table, a failing run re-run alone."""
from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from pipebot.hil.contract.checks import METRICS
from pipebot.hil.robot import scenario
from pipebot.hil.runners import float_model
from pipebot.hil.sweep import spec_files as specs
from pipebot import cli

SPEC = """
name = "small"
description = "a small sweep for the tests"
scenario = "paper-3"
[checks]
use = "all"
[fixed]
"scenario.duration_s" = 0.12
[[grid]]
key = "scenario.initial.phi_deg"
values = [-30.0, 0.0]
[[grid]]
key = "scenario.sensors.imu.noise_std[0]"
values = [0.0, 0.002]
[[grid]]
key = "scenario.sensors.seed"
values = [3]
"""


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("spec") / "small.toml"
    p.write_text(SPEC)
    return p


def _sweep(spec_file: Path, out: Path, engine: str) -> list[dict]:
    assert cli.main(["sweep", str(spec_file), "-o", str(out), "--engine", engine, "--workers", "2"]) == 0
    return pq.read_table(out / "results.parquet").to_pylist()


@pytest.fixture(scope="module")
def sil_rows(spec_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("sil")
    return out, _sweep(spec_file, out, "sil")


def test_float_sweep_writes_the_table_summary_and_plots(spec_file, tmp_path, paper_design, capsys):
    rows = _sweep(spec_file, tmp_path, "float")
    text = capsys.readouterr().out
    assert text.startswith("small: 4 runs of paper-3 on float (local, 2 workers)")
    assert "first failing run r0000, alone:\n  pipebot hil --scenario paper-3" in text
    assert [r["run_id"] for r in rows] == ["r0000", "r0001", "r0002", "r0003"]
    assert [(r["scenario.initial.phi_deg"], r["scenario.sensors.imu.noise_std[0]"]) for r in rows] == \
        [(-30.0, 0.0), (-30.0, 0.002), (0.0, 0.0), (0.0, 0.002)]
    assert all(r["seed"] == 3 and r["steps"] == 120 and r["headroom_bits"] is None for r in rows)
    csv_lines = (tmp_path / "results.csv").read_text().splitlines()
    assert len(csv_lines) == 5 and csv_lines[0].split(",")[:5] == ["run_id", "index", "design", "seed",
                                                                   "scenario.initial.phi_deg"]
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["runs"] == 4 and s["designs_made"] == 1 and s["engine"] == "float"
    assert s["passed"] == sum(r["passed"] for r in rows)
    assert set(s["pass_rate_per_check"]) == {c.name for c in scenario.load("paper-3").checks}
    worst = s["worst"]["metric.phi_peak_deg"]
    assert worst["value"] == max(r["metric.phi_peak_deg"] for r in rows) and worst["run_id"] == "r0000"
    assert (tmp_path / "vs_scenario.initial.phi_deg.png").stat().st_size > 1000
    # the float engine is the float model: the same run made here directly gives the same metrics
    design = paper_design
    sc = scenario.load("paper-3", {"duration_s": 0.12, "initial.phi_deg": -30.0, "sensors.seed": 3,
                                   "sensors.imu.noise_std[0]": 0.0})
    from pipebot.hil.results.metrics import Trajectory, compute

    a = float_model.run(sc, design)
    m = compute(Trajectory.from_arrays(*(a[k] for k in ("t_s", "v_mps", "phi_rad", "phidot_radps", "psi_rad",
                                                        "psidot_radps", "tau1_Nm", "tau2_Nm", "tau3_Nm",
                                                        "v_ref_mps"))), sc.metric_options)
    assert {k: rows[0][f"metric.{k}"] for k in METRICS} == m


def test_sil_sweep_and_its_failing_run_rerun_alone_gives_the_same_metrics(sil_rows, tmp_path):
    out, rows = sil_rows
    assert len(rows) == 4 and all(r["stayed_in_run"] and r["states"] == "RUN" for r in rows)
    assert any(rows[1][f"metric.{k}"] != rows[0][f"metric.{k}"] for k in METRICS)  # the noise reached the firmware
    failing = next(r for r in rows if not r["passed"])
    cmd = shlex.split(failing["rerun"])
    assert cmd[:2] == ["pipebot", "hil"] and "sensors.seed=3" in cmd
    r = subprocess.run([sys.executable, "-m", "pipebot", *cmd[1:], "-o", str(tmp_path / "alone")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, r.stderr  # a check failed, as in the sweep
    alone = json.loads((tmp_path / "alone" / "metrics.json").read_text())
    assert alone["metrics"] == {k: failing[f"metric.{k}"] for k in METRICS}
    assert {c["name"]: c["passed"] for c in alone["checks"]} == \
        {k[len("check."):]: v for k, v in failing.items() if k.startswith("check.")}


def test_batch_sweep_equals_the_sil_sweep_row_for_row(spec_file, sil_rows, tmp_path):
    pytest.importorskip("pipebot.hil.batch.engine")
    _, sil = sil_rows
    batch = _sweep(spec_file, tmp_path, "batch")
    differ = {k for a, b in zip(sil, batch) for k in a if k not in ("headroom_bits", "headroom_signal", "rerun")
              and a[k] != b[k]}
    assert not differ
    assert all(r["headroom_bits"] is not None and r["headroom_bits"] >= 0 for r in batch)
    assert all(r["headroom_signal"] for r in batch)


def test_json_summary_list_and_quiet_when_piped(spec_file, tmp_path, capsys):
    # under capsys stderr is no terminal, as in a pipe: no progress line
    assert cli.main(["sweep", str(spec_file), "-o", str(tmp_path), "--engine", "float", "--workers", "1", "--json",
                     "--plots", "none"]) == 0
    cap = capsys.readouterr()
    assert cap.err.startswith("sweep: estimate 4 runs x 120 steps on float") and cap.err.count("\n") == 1
    assert json.loads(cap.out) == json.loads((tmp_path / "summary.json").read_text())
    assert not list(tmp_path.glob("*.png"))
    assert cli.main(["sweep", "--list"]) == 0
    assert [ln.split()[0] for ln in capsys.readouterr().out.splitlines()] == specs.builtin_names()
    assert cli.main(["sweep", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "roa" in err and err.startswith("pipebot sweep: sweep spec 'nope' does not exist")


def test_progress_draws_on_a_terminal_only():
    import io

    from pipebot.hil.sweep.progress import Progress

    piped = io.StringIO()
    p = Progress(10, piped)
    p.update(4, 1)
    p.close()
    assert piped.getvalue() == ""
    tty = io.StringIO()
    p = Progress(10, tty, enabled=True, every_s=0.0)
    p.update(4, 1)
    p.update(6, 0)
    p.close()
    lines = tty.getvalue().split("\r")
    assert "4/10 runs" in lines[1] and "1 failed so far" in lines[1] and "10/10 runs" in lines[2]
    assert "ETA" in lines[1] and tty.getvalue().endswith("\n")
