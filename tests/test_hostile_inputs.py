"""Hostile scenario files and configs: one line, exit 2, never a traceback; a name never chooses a path.

Every file of tests/hostile/scenarios and tests/hostile/configs goes through the real CLI in a subprocess
(``pipebot hil --scenario FILE --transport sil``, ``pipebot design --config FILE``). Its first line,
``# expect: a | b``, names what the one-line error must contain. Files that cannot be committed (empty, a
directory, 50 MB, a FIFO, a name too long) are made in the test's tmp folder. Each refusal must leave the
design.json and the run folder written earlier byte-identical.
"""
from __future__ import annotations

import dataclasses
import hashlib
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pipebot.common.errors import UserError
from pipebot.hil.results.run_folder import MAX_SLUG_CHARS, default_run_folder, safe_slug

HOSTILE = Path(__file__).parent / "hostile"
SCENARIOS = sorted((HOSTILE / "scenarios").glob("*.toml"))
CONFIGS = sorted((HOSTILE / "configs").glob("*.toml"))
CLI_TIMEOUT_S = 120
GOOD_SCENARIO = '''name = "NAME"
duration_s = 0.05
[setpoint]
profile = [[0.0, 0.1]]
'''


def expected(path: Path) -> list[str]:
    """The words of the file's ``# expect:`` first line."""
    first = path.read_bytes().split(b"\n", 1)[0].decode("ascii")
    assert first.startswith("# expect: "), path
    return [w.strip() for w in first[len("# expect: "):].split("|")]


def pipebot(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pipebot.cli", *args], capture_output=True, text=True,
                          timeout=CLI_TIMEOUT_S, cwd=cwd)


def digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def assert_one_line(result: subprocess.CompletedProcess, words: list[str]) -> str:
    assert "Traceback" not in result.stderr, result.stderr[-3000:]
    assert result.returncode == 2, (result.returncode, result.stderr[-3000:])
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr[-3000:]
    assert len(lines[0]) < 600, lines[0][:700]
    for word in words:
        assert word in lines[0], (word, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def earlier(tmp_path_factory):
    """A design and a run folder written before the hostile files arrive (real CLI, real firmware)."""
    root = tmp_path_factory.mktemp("earlier")
    design = pipebot("design", "-o", str(root / "design"))
    assert design.returncode == 0, design.stderr
    run = pipebot("hil", "--scenario", "paper-1", "--transport", "sil", "--plots", "none",
                  "--design", str(root / "design" / "design.json"), "--build-dir", str(root / "build"),
                  "-o", str(root / "run"))
    assert run.returncode in (0, 1) and (root / "run" / "metrics.json").is_file(), run.stderr
    return root, digest(root / "design"), digest(root / "run")


def hil(earlier, scenario: str | Path, cwd: Path | None = None, output: bool = True) -> subprocess.CompletedProcess:
    root = earlier[0]
    args = ["hil", "--scenario", str(scenario), "--transport", "sil", "--plots", "none",
            "--design", str(root / "design" / "design.json"), "--build-dir", str(root / "build")]
    return pipebot(*args, *(["-o", str(root / "run")] if output else []), cwd=cwd)


def design(earlier, config: str | Path) -> subprocess.CompletedProcess:
    return pipebot("design", "--config", str(config), "-o", str(earlier[0] / "design"))


def assert_intact(earlier) -> None:
    root, design_files, run_files = earlier
    assert digest(root / "design") == design_files, "the earlier design.json changed"
    assert digest(root / "run") == run_files, "the earlier run folder changed"


def test_the_corpus_is_large_and_every_file_says_what_it_expects():
    assert len(SCENARIOS) >= 60 and len(CONFIGS) >= 30
    for path in SCENARIOS + CONFIGS:
        assert expected(path)


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_hostile_scenario_is_one_line_and_exit_2(earlier, path):
    assert_one_line(hil(earlier, path), expected(path))
    assert_intact(earlier)


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_hostile_config_is_one_line_and_exit_2(earlier, path):
    assert_one_line(design(earlier, path), expected(path))
    assert_intact(earlier)


def _special(kind: str, tmp: Path) -> tuple[Path, list[str]]:
    path = tmp / f"{kind}.toml"
    if kind == "empty":
        path.write_bytes(b"")
        return path, ["missing"]
    if kind == "directory":
        path.mkdir()
        return path, ["is a directory"]
    if kind == "50MB":
        with open(path, "wb") as f:  # made here, never committed
            f.write(b'name = "big"\n')
            f.write(b"# " + b"x" * (50 * 2**20) + b"\n")
        return path, ["too large", "MiB"]
    if kind == "fifo":
        os.mkfifo(path)  # opening it would block: it must be refused before it is opened
        return path, ["not a regular file"]
    if kind == "name_too_long":
        return tmp / ("n" * 5000 + ".toml"), ["cannot read", "too long"]
    if kind == "missing":
        return path, ["no such"]
    raise AssertionError(kind)


SPECIAL = ["empty", "directory", "50MB", "fifo", "name_too_long", "missing"]


@pytest.mark.parametrize("kind", SPECIAL)
def test_special_scenario_file_is_one_line_and_exit_2(earlier, tmp_path, kind):
    path, words = _special(kind, tmp_path)
    line = assert_one_line(hil(earlier, path), words)
    assert len(line) < 300
    assert_intact(earlier)


@pytest.mark.parametrize("kind", SPECIAL)
def test_special_config_file_is_one_line_and_exit_2(earlier, tmp_path, kind):
    path, words = _special(kind, tmp_path)
    assert_one_line(design(earlier, path), ["[robot]: missing section"] if kind == "empty" else words)
    assert_intact(earlier)


def test_a_scenario_name_never_chooses_the_run_folder(earlier, tmp_path):
    """``x/../../../../tmp/somewhere`` once wrote its run folder four levels above runs/."""
    cwd = tmp_path / "a" / "b" / "c" / "d"
    cwd.mkdir(parents=True)
    path = tmp_path / "climb.toml"
    path.write_text(GOOD_SCENARIO.replace("NAME", "x/../../../../tmp/somewhere"))
    result = hil(earlier, path, cwd=cwd, output=False)
    assert result.returncode in (0, 1), result.stderr
    made = [p for p in tmp_path.rglob("*") if p.is_dir()]
    runs = cwd / "runs"
    outside = [p for p in made if p not in (tmp_path / "a", tmp_path / "a" / "b", tmp_path / "a" / "b" / "c", cwd)
               and runs not in (p, *p.parents)]
    assert not outside, outside
    (folder,) = runs.iterdir()
    assert ".." not in folder.name and "/" not in folder.name and (folder / "metrics.json").is_file()
    assert folder.name.endswith("-x-tmp-somewhere-" + safe_slug("x/../../../../tmp/somewhere")[-8:] + "-sil")


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=400))
def test_safe_slug_is_one_bounded_safe_component(name):
    slug = safe_slug(name)
    assert re.fullmatch(r"[A-Za-z0-9_-][A-Za-z0-9._-]*", slug), slug
    assert ".." not in slug and len(slug) <= MAX_SLUG_CHARS
    root = Path("/runs")
    assert (root / slug).resolve().parent == root and Path(slug).name == slug
    folder = default_run_folder(name, "sil", root)
    assert folder.parent == root and len(folder.name.encode()) < 255


def test_safe_slug_keeps_safe_names_and_separates_cleaned_ones():
    assert safe_slug("paper-3") == "paper-3" and safe_slug("imu-loss") == "imu-loss"
    assert safe_slug("a/b") != safe_slug("a b")  # cleaned alike, told apart by the hash
    assert safe_slug("..") != ".." and not safe_slug("").startswith(".")


def test_reproduce_names_its_run_folders_with_safe_slug():
    """hil/runners/run_folders.py builds run folders through the same function as pipebot hil."""
    from pipebot.hil.results.run_folder import safe_slug
    from pipebot.hil.runners.run_folders import run_folder_name

    for name, transport in (("../../etc", "sil"), ("a/b", "can"), ("paper-1", "..")):
        got = run_folder_name(name, transport)
        assert got == f"{safe_slug(name)}-{safe_slug(transport)}" and "/" not in got and got != ".."


class CountingProfile(tuple):
    """A profile that counts how often it is walked from the start (the thing measured, not a stand-in)."""

    walks = 0

    def __iter__(self):
        type(self).walks += 1
        return super().__iter__()


def test_setpoint_lookup_does_not_rebuild_the_profile_per_call():
    """A 100k-step profile took 6x longer than it should: setpoint() rebuilt its list of times on every call."""
    from pipebot.hil.robot import scenario

    steps = 100_000
    text = GOOD_SCENARIO.replace("NAME", "long").replace("duration_s = 0.05", "duration_s = 100.0").replace(
        "profile = [[0.0, 0.1]]", "profile = [" + ", ".join(f"[{k * 0.001:.3f}, {0.1 + (k % 7) * 0.01:.2f}]"
                                                             for k in range(steps)) + "]")
    sc = scenario.parse(text, "long")
    counted = dataclasses.replace(sc, profile=CountingProfile(sc.profile))
    CountingProfile.walks = 0
    values = [counted.setpoint(k * 0.001) for k in range(0, steps, 10)]
    assert CountingProfile.walks <= 1, f"the profile was walked {CountingProfile.walks} times for {len(values)} calls"
    assert values[:3] == [0.1, 0.1 + 3 * 0.01, 0.1 + 6 * 0.01]
    assert counted.setpoint(99.9995) == sc.profile[-1][1]


def test_the_step_count_is_bounded_both_ways():
    """0 or 1 periods would evaluate no check (a vacuous pass); 10^7 would run for hours and fill the memory."""
    from pipebot.hil.robot.scenario import MAX_STEPS, ScenarioError, parse

    one = parse(GOOD_SCENARIO.replace("NAME", "s").replace("0.05", "0.001"), "s")
    with pytest.raises(ScenarioError, match="is 1 control periods at 1000 Hz: nothing could be checked"):
        one.periods(0.001)
    assert one.periods(0.0005) == 2
    long = parse(GOOD_SCENARIO.replace("NAME", "l").replace("0.05", "600.0"), "l")
    assert long.periods(0.001) == 600_000
    with pytest.raises(ScenarioError, match=f"more than the {MAX_STEPS}"):
        long.periods(1e-4)


def test_a_diverging_plant_is_one_line_naming_the_value_and_the_time(earlier):
    """A flow the scenario file may not hold (1e300 m/s), given through the library: the NaN wheel speed is told."""
    from pipebot.designer.design_file import load_design
    from pipebot.hil.robot.plant import HIL_SUBSTEPS, Plant, params_from_design
    from pipebot.hil.robot.sensors import PlantDiverged, Sensors

    doc = load_design(earlier[0] / "design" / "design.json")
    plant = Plant(dataclasses.replace(params_from_design(doc), flow_velocity_mps=1e300), np.zeros(6), HIL_SUBSTEPS)
    sensors = Sensors(doc)
    sensors.sample(plant)
    with np.errstate(all="ignore"):
        plant.step(np.zeros(3), 1e-3)
    with pytest.raises(PlantDiverged) as err:
        sensors.sample(plant)
    msg = str(err.value)
    assert isinstance(err.value, UserError) and "\n" not in msg
    assert "the flow velocity 1e+300 m/s makes wheel speed omega1 nan at t = 0.0010 s" in msg, msg


def test_a_nan_the_harness_would_send_is_one_line_naming_the_signal(earlier):
    from pipebot.hil.links.wire_codec import EncodeError, Wire

    wire = Wire(earlier[0] / "build" / "generated" / "pipebot.dbc")
    for bad in (float("nan"), float("inf"), None):
        with pytest.raises(EncodeError) as err:
            wire.encode("WHEELS", {"OMEGA1": 0, "OMEGA2": bad, "OMEGA3": 0, "STEP": 1})
        assert isinstance(err.value, UserError) and str(err.value).startswith("WHEELS.OMEGA2: cannot encode")
    assert wire.encode("WHEELS", {"OMEGA1": 1, "OMEGA2": 2, "OMEGA3": 3, "STEP": 4})[1][:2] == b"\x01\x00"
