"""`pipebot compare A B`: real runs of `pipebot hil` side by side, with the defaults (exact) and with tolerances.

A run against its rerun is equal (exit 0); against a run of another initial angle it differs (exit 1) at the
right signal, time and frame; sil against serial gives the same torques; reproduce folders pair their runs by
name and sweep folders their grid points by the swept values; a bad tolerance file, a folder that is not a
pipebot folder and folders of two kinds are one line and exit 2.
"""
from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ctools
from pipebot import cli
from pipebot.hil.results.compare_runs import compare, read_trajectory
from pipebot.hil.results.compare_signals import compare_signal
from pipebot.hil.results.compare_tolerance import Tol, ToleranceError, given

SHORT = ("--scenario", "paper-1", "--set", "duration_s=0.5", "--plots", "none")


@pytest.fixture(scope="module")
def work(paper_design, tmp_path_factory) -> Path:
    """A folder with the design.json of the paper preset, and the firmware built beside it once."""
    from pipebot.designer.design_file import canonical_json

    root = tmp_path_factory.mktemp("compare")
    (root / "design.json").write_text(canonical_json(paper_design.doc))
    return root


def _hil(work: Path, name: str, *extra: str) -> Path:
    out = work / name
    status = cli.main(["hil", *SHORT, "--design", str(work / "design.json"), "--build-dir", str(work / "build"),
                       "-o", str(out), *extra])
    assert status in (0, 1), f"pipebot hil {name}: exit {status}"  # paper-1 cut to 0.5 s fails its settling checks
    return out


@pytest.fixture(scope="module")
def runs(work) -> dict[str, Path]:
    return {"base": _hil(work, "base"), "again": _hil(work, "again"),
            "phi": _hil(work, "phi", "--set", "initial.phi_deg=-9"),
            "serial": _hil(work, "serial", "--transport", "serial"),
            **{f"seed{n}": _hil(work, f"seed{n}", "--set", "sensors.imu.noise_std=[0.001,0,0,0]", "--set",
                                f"sensors.seed={n}") for n in (7, 8)}}


def _compare(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """The command as a user runs it: its own process, its exit status and both streams."""
    return subprocess.run([sys.executable, "-m", "pipebot", "compare", *map(str, args)], capture_output=True,
                          text=True, timeout=300, cwd=cwd or ctools.REPO)


def test_a_run_matches_its_rerun_exactly(runs, tmp_path):
    proc = _compare(runs["base"], runs["again"], "-o", tmp_path / "out")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.startswith("# pipebot compare: within tolerance\n") and proc.stderr == ""
    doc = json.loads((tmp_path / "out" / "compare.json").read_text())
    assert doc["verdict"] == "within tolerance" and doc["differences"] == 0
    pair = doc["pairs"][0]
    assert {s["signal"] for s in pair["signals"]} >= {"phi_rad", "tau1_Nm", "firmware_state", "t_s"}
    assert all(s["ok"] and s["samples"] == 500 for s in pair["signals"])
    assert len(pair["metrics"]) > 30 and len(pair["checks"]) == 3 and pair["frames"]["differing"] == 0
    table, written = proc.stdout.rsplit("\n", 2)[0] + "\n", proc.stdout.splitlines()[-1]
    assert (tmp_path / "out" / "compare.md").read_text() == table
    assert written == f"written: {tmp_path / 'out' / 'compare.json'}, {tmp_path / 'out' / 'compare.md'}"
    assert not list((tmp_path / "out").glob("*.png"))  # nothing differs: nothing to draw


def test_another_initial_angle_differs_at_the_right_signal_time_and_frame(runs, tmp_path):
    victim = tmp_path.parent / f"{tmp_path.name}-victim.txt"
    victim.write_text("not pipebot's")
    (tmp_path / "compare.png").symlink_to(victim)  # planted in the output folder: replaced, not written through
    proc = _compare(runs["phi"], runs["base"], "-o", tmp_path)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    doc = json.loads((tmp_path / "compare.json").read_text())
    pair = doc["pairs"][0]
    sig = {s["signal"]: s for s in pair["signals"]}
    phi = sig["phi_rad"]
    # the runs start 1 deg apart, and the controller pulls both towards 0: the largest difference is at t = 0
    assert phi["max_abs"] == pytest.approx(math.radians(1.0), rel=1e-6) and phi["max_abs_t_s"] == 0.0
    assert phi["first_beyond_t_s"] == 0.0 and not phi["ok"]
    assert not sig["tau2_Nm"]["ok"] and sig["tau2_Nm"]["first_beyond_t_s"] == 0.0  # the first command differs
    assert sig["v_ref_mps"]["ok"] and sig["t_s"]["ok"]  # the set-point and the clock do not
    metrics = {m["name"]: m for m in pair["metrics"]}
    assert not metrics["phi_peak_deg"]["ok"] and metrics["phi_peak_deg"]["diff"] == pytest.approx(-1.0, abs=1e-6)
    assert metrics["v_setpoint_mps"]["ok"]
    frames = pair["frames"]
    # the log starts SETPOINT, STATUS (the firmware's first), then IMU: its PHI is the first frame that differs
    assert frames["frames_a"] == frames["frames_b"] and frames["differing"] > 0 and frames["first_index"] == 2
    assert frames["first_a"].startswith("t=0.000000 s 110#") and frames["first_a"] != frames["first_b"]
    assert "| phi_rad | 0.0174533 | 0 |" in proc.stdout and "DIFFERS" in proc.stdout
    assert (tmp_path / "compare.png").stat().st_size > 10_000  # both traces and their difference
    assert not (tmp_path / "compare.png").is_symlink() and victim.read_text() == "not pipebot's"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["compare.json", "compare.md", "compare.png"]


def test_another_sensor_seed_differs_from_the_first_measurement_on(runs):
    c = compare(runs["seed8"], runs["seed7"])
    pair = c.pairs[0]
    sig = {s["signal"]: s for s in pair.signals}
    # the plant starts where the scenario says on both: the state differs from the first step the noisy
    # measurement acted on, the torques from the first command, the IMU frame from the first one
    assert sig["phi_rad"]["first_beyond_t_s"] == 0.001 and not sig["phi_rad"]["ok"]
    assert min(sig[f"tau{i}_Nm"]["first_beyond_t_s"] for i in (1, 2, 3)) == 0.0
    assert sig["v_ref_mps"]["ok"] and sig["t_s"]["ok"]
    assert pair.frames["first_index"] == 2 and pair.frames["first_a"].startswith("t=0.000000 s 110#")
    assert not c.ok and _compare(runs["seed8"], runs["seed7"]).returncode == 1
    assert compare(runs["seed7"], runs["seed7"]).ok


def test_tolerances_say_what_is_close_enough(runs, tmp_path):
    tol = tmp_path / "tol.toml"
    tol.write_text('[signals]\nabs = 0.02\nrel = 0.5\n[signals.t_s]\nabs = 0\n[metrics]\nabs = 1.0\nrel = 1.0\n'
                   '[frames]\ncompare = false\n')
    proc = _compare(runs["phi"], runs["base"], "--tol", tol)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"tolerances: {tol}" in proc.stdout and "frames (can.log)" not in proc.stdout
    assert "| phi_rad | 0.0174533 | 0 |" in proc.stdout  # the difference is still said, within tolerance
    tol.write_text("[signals.phi_rad]\nabs = 0.01\n")  # below 1 deg: beyond again, and only that signal
    c = compare(runs["phi"], runs["base"], given(tol))
    beyond = [s["signal"] for s in c.pairs[0].signals if not s["ok"]]
    assert not c.ok and "phi_rad" in beyond and "phidot_radps" in beyond
    assert next(s for s in c.pairs[0].signals if s["signal"] == "phi_rad")["first_beyond_t_s"] == 0.0


def test_a_sample_passes_within_max_of_abs_and_rel_and_within_the_time_tolerance(runs):
    tr = read_trajectory(runs["base"])
    t, phi = tr["t_s"], tr["phi_rad"]
    scaled = phi * (1 + 1e-4)
    assert not compare_signal("phi_rad", t, scaled, t, phi, Tol())["ok"]
    assert compare_signal("phi_rad", t, scaled, t, phi, Tol(rel=1e-4 * (1 + 1e-9)))["ok"]
    assert not compare_signal("phi_rad", t, scaled, t, phi, Tol(rel=0.5e-4))["ok"]
    assert compare_signal("phi_rad", t, scaled, t, phi, Tol(abs=float(np.max(np.abs(phi))) * 1e-4 * 1.001))["ok"]
    late = np.concatenate([phi[:1], phi[:-1]])  # one period late
    assert not compare_signal("phi_rad", t, late, t, phi, Tol())["ok"]
    assert compare_signal("phi_rad", t, late, t, phi, Tol(time=0.001))["ok"]
    assert not compare_signal("phi_rad", t, late, t, phi, Tol(time=0.0005))["ok"]  # less than a period: none


def test_sil_and_serial_give_the_same_torques(runs):
    c = compare(runs["serial"], runs["base"])
    pair = c.pairs[0]
    sig = {s["signal"]: s for s in pair.signals}
    for i in (1, 2, 3):
        assert sig[f"tau{i}_Nm"]["ok"] and sig[f"tau{i}_Nm"]["max_abs"] == 0.0
    info = {r["name"]: r for r in pair.info}
    assert (info["transport"]["a"], info["transport"]["b"]) == ("serial", "sil") and info["transport"]["ok"]
    # the lockstep run is the same run on both transports: the whole trajectory, its metrics and its frames
    assert c.ok, [r for r in [*pair.signals, *pair.metrics, *pair.checks, pair.frames] if not r["ok"]]


@pytest.mark.parametrize("text, line", [
    ("[signals.phi_deg]\nabs = 1e-6\n", "signals.phi_deg: unknown key (did you mean 'phi_rad'?)"),
    ("[signal.phi_rad]\nabs = 1e-6\n", "signal: unknown key (did you mean 'signals'?)"),
    ("[metrics]\nrel = -1\n", "metrics.rel: must be >= 0, got -1.0"),
    ("[signals.tau1_Nm]\ntime = 100\n", "signals.tau1_Nm.time: must be from 0 to 60 s, got 100.0"),
    ("[frames]\ncompare = 1\n", "frames.compare: must be true or false, got 1"),
    ("[metrics.v_setle_s]\nabs = 1\n", "metrics.v_setle_s: unknown key (did you mean 'v_settle_s'?)"),
    ("[signals\n", "not valid TOML"),
])
def test_a_bad_tolerance_file_is_one_line_and_exit_2(runs, tmp_path, text, line):
    tol = tmp_path / "tol.toml"
    tol.write_text(text)
    proc = _compare(runs["base"], runs["again"], "--tol", tol)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.startswith(f"pipebot compare: {tol}: ") and proc.stderr.count("\n") == 1, proc.stderr
    assert line in proc.stderr


def test_a_folder_that_is_not_a_run_is_one_line_and_exit_2(runs, tmp_path):
    (tmp_path / "empty").mkdir()
    for a, b, says in [(tmp_path / "empty", runs["base"], "not a pipebot folder"),
                       (runs["base"], tmp_path / "missing", "no such folder"),
                       (runs["base"], runs["base"] / "metrics.json", "not a folder")]:
        proc = _compare(a, b)
        assert proc.returncode == 2 and proc.stdout == "", proc.stdout + proc.stderr
        assert proc.stderr.startswith("pipebot compare: ") and proc.stderr.count("\n") == 1 and says in proc.stderr
    proc = _compare(runs["base"], runs["again"], "-o", runs["base"] / "metrics.json" / "out")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert proc.stderr.startswith(f"pipebot compare: {runs['base'] / 'metrics.json' / 'out'}: cannot write")
    broken = tmp_path / "broken"
    shutil.copytree(runs["base"], broken)
    (broken / "metrics.json").write_text("{not json")
    proc = _compare(broken, runs["base"])
    assert proc.returncode == 2 and "metrics.json: not readable as pipebot writes it" in proc.stderr
    assert proc.stderr.count("\n") == 1


@pytest.fixture(scope="module")
def reproduce_folder(work) -> Path:
    out = work / "reproduce"
    assert cli.main(["reproduce", "--transports", "sil", "-o", str(out), "--plots", "none", "-j", "1"]) == 0
    return out


def test_reproduce_folders_pair_their_runs_by_name(reproduce_folder, runs, tmp_path):
    assert _compare(reproduce_folder, reproduce_folder).returncode == 0
    other = tmp_path / "other"
    shutil.copytree(reproduce_folder, other)
    shutil.rmtree(other / "runs" / "paper-2-sil")  # only in A
    shutil.rmtree(other / "runs" / "paper-1-sil")
    shutil.copytree(runs["phi"], other / "runs" / "paper-1-sil")  # another run under the same name
    proc = _compare(reproduce_folder, other, "-o", tmp_path / "out")
    assert proc.returncode == 1
    doc = json.loads((tmp_path / "out" / "compare.json").read_text())
    assert doc["kind"] == "reproduce" and doc["only_in_a"] == ["paper-2-sil"] and doc["only_in_b"] == []
    by = {p["name"]: p for p in doc["pairs"]}
    assert by["paper-3-sil"]["differences"] == 0 and by["paper-1-sil"]["differences"] > 0
    steps = {r["name"]: r for r in by["paper-1-sil"]["info"]}["steps"]
    assert (steps["a"], steps["b"], steps["ok"]) == (2000, 500, False)  # the full run against the 0.5 s one
    assert "| paper-2-sil | only in A |" in proc.stdout and "## paper-1-sil: what differs" in proc.stdout
    assert (tmp_path / "out" / "compare-paper-1-sil.png").is_file()
    assert _compare(reproduce_folder, runs["base"]).stderr.endswith("compare two folders of one kind\n")


SPEC = """
name = "tiny"
scenario = "paper-3"
[fixed]
"scenario.duration_s" = {duration}
[[grid]]
key = "scenario.initial.phi_deg"
values = {values}
"""


def _sweep(root: Path, name: str, values: str, duration: float = 0.12) -> Path:
    spec = root / f"{name}.toml"
    spec.write_text(SPEC.format(values=values, duration=duration))
    out = root / name
    assert cli.main(["sweep", str(spec), "-o", str(out), "--engine", "float", "--workers", "1", "--plots", "none"]) \
        in (0, 1)
    return out


def test_sweep_folders_pair_their_grid_points_by_the_swept_values(tmp_path):
    a = _sweep(tmp_path, "a", "[-30.0, 0.0]")
    assert compare(a, _sweep(tmp_path, "a2", "[-30.0, 0.0]")).ok  # the float model repeats itself
    c = compare(a, _sweep(tmp_path, "b", "[5.0, -30.0]"))
    by = {p.name: p for p in c.pairs}
    assert by["scenario.initial.phi_deg=-30.0"].differences == 0
    assert by["scenario.initial.phi_deg=0.0"].only_in == "a" and by["scenario.initial.phi_deg=5.0"].only_in == "b"
    assert not c.ok and c.differences == 2
    longer = compare(a, _sweep(tmp_path, "long", "[-30.0, 0.0]", duration=0.2))
    point = {p.name: p for p in longer.pairs}["scenario.initial.phi_deg=-30.0"]
    assert {r["name"]: r for r in point.info}["steps"]["ok"] is False
    assert any(not m["ok"] for m in point.metrics if m["name"] == "metric.phi_ss_deg")


def test_tolerances_given_as_a_mapping_are_checked_by_the_same_rules():
    assert given({"signals": {"phi_rad": {"abs": 1e-6}}}).signal("phi_rad") == Tol(abs=1e-6)
    assert given({"signals": {"rel": 1e-3, "phi_rad": {"abs": 1e-6}}}).signal("phi_rad") == Tol(1e-6, 1e-3)
    assert given(None).signal("tau1_Nm") == Tol() and given(None).frames
    with pytest.raises(ToleranceError, match=r"^tol: signals\.phi_rad\.abs: must be finite, got nan$"):
        given({"signals": {"phi_rad": {"abs": float("nan")}}})
