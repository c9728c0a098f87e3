"""Every bad config is one line naming the key, exit status 2, no traceback."""
from __future__ import annotations

import contextlib
import io
import subprocess
import sys
import tomllib

import pytest

from pipebot.designer import config
from pipebot import cli

PAPER = config.preset_text("paper")


def edited(section: str, key: str, value: str | None) -> str:
    """The paper preset with one line of [section] replaced (or removed when value is None)."""
    out, current = [], None
    for line in PAPER.splitlines():
        stripped = line.strip()
        if stripped.startswith("["):
            current = stripped.split("]")[0].strip("[")
        if current == section and stripped.split("=")[0].strip() == key:
            if value is not None:
                out.append(f"{key} = {value}")
            continue
        out.append(line)
    text = "\n".join(out) + "\n"
    assert text != PAPER + "\n" or value is not None
    return text


BAD = [
    # (description, toml text, words the one-line message must contain)
    ("negative mass", edited("robot", "mass_kg", "-1.0"), ["robot.mass_kg", "> 0"]),
    ("zero inertia", edited("robot", "Iyy_kgm2", "0"), ["robot.Iyy_kgm2", "> 0"]),
    ("mistyped number", edited("robot", "wheel_radius_m", '"5 cm"'), ["robot.wheel_radius_m", "number"]),
    ("unknown key", PAPER.replace("mass_kg = 2.23", "mass_kg = 2.23\nmas_kg = 2.0"), ["robot.mas_kg", "unknown", "mass_kg"]),
    ("unknown section", PAPER + "\n[robto]\nx = 1\n", ["robto", "unknown section"]),
    ("missing key", edited("pid", "kp", None), ["pid.kp", "missing"]),
    ("Q not PSD", edited("lqr", "Q", "[200.0, -10.0, 200.0, 10.0]"), ["lqr.Q", "semi-definite"]),
    ("R not PD", edited("lqr", "R", "[1.0, 0.0, 1.0]"), ["lqr.R", "positive definite"]),
    ("R wrong size", edited("lqr", "R", "[1.0, 1.0]"), ["lqr.R", "3 entries"]),
    ("Q not symmetric", edited("lqr", "Q", "[[1,2,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]"), ["lqr.Q", "symmetric"]),
    ("zero rate", edited("control", "rate_hz", "0.0"), ["control.rate_hz", "> 0"]),
    ("bad rounding", edited("fixed_point", "rounding", '"banker"'), ["fixed_point.rounding", "nearest"]),
    ("signal bits out of range", edited("fixed_point", "signal_bits", "40"), ["fixed_point.signal_bits", "8 to 16"]),
    ("bool for int", edited("fixed_point", "coeff_bits", "true"), ["fixed_point.coeff_bits", "integer"]),
    ("arms cannot reach the wall", edited("pipe", "diameter_m", "2.0"), ["pipe.diameter_m", "fits pipes"]),
    ("wheels too large for the pipe", edited("pipe", "diameter_m", "0.1"), ["pipe.diameter_m"]),
    ("velocity range beyond wheel range", edited("ranges", "velocity_mps", "5.0"), ["ranges.velocity_mps", "wheel"]),
    ("integrator above torque limit", edited("pid", "integrator_limit_Nm", "100.0"), ["pid.integrator_limit_Nm"]),
    ("not TOML", "[robot\nmass = ", ["not valid TOML"]),
    ("NaN", edited("robot", "mass_kg", "nan"), ["robot.mass_kg", "finite"]),
    ("derivative mode", edited("pid", "derivative_on", '"setpoint"'), ["pid.derivative_on"]),
]


def run_cli(*args: str) -> subprocess.CompletedProcess:
    """Run the CLI in this process (an uncaught exception fails the test)."""
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        code = cli.main(list(args))
    return subprocess.CompletedProcess(args, code, out.getvalue(), err.getvalue())


def test_console_script_error_has_no_traceback(tmp_path):
    """The real entry point, in its own process, prints one line for a user error."""
    bad = tmp_path / "bad.toml"
    bad.write_text(edited("robot", "mass_kg", "-1.0"))
    result = subprocess.run([sys.executable, "-m", "pipebot.cli", "design", "--config", str(bad)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        f"pipebot design: {bad}: robot.mass_kg: must be > 0, got -1.0"]


@pytest.mark.parametrize("what,text,words", BAD, ids=[b[0] for b in BAD])
def test_bad_config_is_one_line_and_exit_2(tmp_path, what, text, words):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "out"
    result = run_cli("design", "--config", str(path), "-o", str(out))
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for word in words:
        assert word in lines[0], lines[0]
    assert not (out / "design.json").exists()


def test_missing_config_file_says_how_to_start_one(tmp_path):
    result = run_cli("design", "--config", str(tmp_path / "nope.toml"))
    assert result.returncode == 2
    assert "pipebot presets paper" in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_unknown_preset_lists_the_presets():
    result = run_cli("design", "--preset", "nosuch")
    assert result.returncode == 2 and "paper" in result.stderr


def test_bad_config_keeps_earlier_output(tmp_path):
    """A failing run does not remove or truncate the design.json a good run wrote."""
    assert run_cli("design", "-o", str(tmp_path)).returncode == 0
    before = (tmp_path / "design.json").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(edited("robot", "mass_kg", "-2.0"))
    assert run_cli("design", "--config", str(bad), "-o", str(tmp_path)).returncode == 2
    assert (tmp_path / "design.json").read_text() == before


def test_preset_round_trips_through_validation():
    cfg = config.parse(PAPER, "paper")
    assert cfg["robot"]["mass_kg"] == 2.23
    assert tomllib.loads(PAPER)["lqr"]["Q"] == [200.0, 10.0, 200.0, 10.0]
    assert cfg.Q.shape == (4, 4) and cfg.Q[1, 1] == 10.0 and cfg.Q[0, 1] == 0.0
