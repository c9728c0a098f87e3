"""docs/config.md is generated from the schemas, is current, and says what the validators accept."""
from __future__ import annotations

import copy
import dataclasses
import re
import tomllib
from pathlib import Path

import pytest

from pipebot.designer import config
from pipebot.common.errors import ConfigError
from pipebot.hil.contract import fault_schema as spec
from pipebot.hil.contract.checks import MetricOptions
from pipebot.hil.robot import scenario
from pipebot.hil.robot.sensors import EncoderSettings, ImuSettings
from pipebot import cli
from pipebot.commands import config_doc

DOC = Path(__file__).resolve().parent.parent / "docs" / "config.md"
BETWEEN = re.compile(r"^(-?[0-9.]+) to (-?[0-9.]+)$")  # a plain "lo to hi" range


def test_docs_config_md_is_current():
    assert DOC.read_text() == config_doc.render(), \
        f"docs/config.md is not current: regenerate it with `{config_doc.REGENERATE}`"


def test_the_cli_prints_the_same_text(capsys):
    assert cli.main(["config-doc"]) == 0
    assert capsys.readouterr().out == config_doc.render()


def test_every_row_has_its_six_cells_and_every_key_of_each_schema():
    rows = [ln for ln in config_doc.render().splitlines() if ln.startswith("| `")]
    for row in rows:
        cells = re.split(r"(?<!\\)\|", row)[1:-1]  # an escaped \| stays in its cell
        assert len(cells) == 6 and all(c.strip() for c in cells), row
    keys = {re.match(r"\| `([^`]+)`", r).group(1) for r in rows}
    assert {f"{s}.{k}" for s, keys_ in config.SCHEMA.items() for k in keys_} <= keys
    assert {k.key for k in scenario.KEY_DOCS} | {k.key for k in spec.KEY_DOCS} <= keys
    assert len(rows) == len(keys)  # each once


def test_the_scenario_tables_name_exactly_the_keys_the_code_takes():
    """The validator takes its key lists from KEY_DOCS; here they are held to the dataclasses they fill."""
    docs = {k.key for k in scenario.KEY_DOCS}
    for prefix, cls in (("initial", scenario.InitialState), ("metrics", MetricOptions),
                        ("sensors.imu", ImuSettings), ("sensors.encoders", EncoderSettings)):
        assert {k for k in docs if k.rsplit(".", 1)[0] == prefix} == \
            {f"{prefix}.{f.name}" for f in dataclasses.fields(cls)}, prefix
    taken = set(spec._COMMON).union(*spec.KEYS.values())
    assert {k.key for k in spec.KEY_DOCS} == {f"faults[].{k}" for k in taken} | {"actuators.hold_periods"}


def _beyond(lo: float, hi: float, integer: bool) -> list[float]:
    step = 1 if integer else max(abs(hi), abs(lo), 1.0) * 0.01
    return [lo - step, hi + step]


def _numeric_rows(docs):
    for k in docs:
        m = BETWEEN.match(k.range)
        if m and k.kind in ("float", "int"):
            integer = k.kind == "int"
            lo, hi = (int(x) if integer else float(x) for x in m.groups())
            yield k.key, lo, hi, integer


def _set(table: dict, dotted: str, value) -> None:
    *path, last = dotted.split(".")
    for p in path:
        table = table.setdefault(p, {})
    table[last] = value


def test_each_config_range_is_what_the_validator_accepts():
    paper = tomllib.loads(config.preset_text("paper"))
    rows = list(_numeric_rows(config.key_docs()))
    assert len(rows) >= 6
    for key, lo, hi, integer in rows:
        raw = copy.deepcopy(paper)
        _set(raw, key, hi)
        config.validate(raw, "probe")
        for bad in _beyond(lo, hi, integer):
            _set(raw, key, bad)
            with pytest.raises(ConfigError, match=re.escape(key)):
                config.validate(raw, "probe")


def test_each_scenario_range_is_what_the_validator_accepts():
    base = {"name": "probe", "duration_s": 1.0, "setpoint": {"profile": [[0.0, 0.1]]}}
    rows = list(_numeric_rows(scenario.KEY_DOCS + spec.KEY_DOCS[-1:]))  # + actuators.hold_periods
    assert len(rows) >= 10
    for key, lo, hi, integer in rows:
        raw = copy.deepcopy(base)
        _set(raw, key, hi)
        scenario.validate(raw)
        for bad in _beyond(lo, hi, integer):
            _set(raw, key, bad)
            with pytest.raises(scenario.ScenarioError, match=re.escape(key)):
                scenario.validate(raw)


def test_pipebot_scenarios_lists_each_built_in_with_its_description(capsys):
    assert cli.main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in lines] == scenario.builtin_names()
    paper3 = next(ln for ln in lines if ln.startswith("paper-3 "))
    assert paper3.split(None, 1)[1] == scenario.load("paper-3").description


def test_pipebot_scenarios_name_prints_a_file_that_loads_back(capsys, tmp_path):
    assert cli.main(["scenarios", "imu-loss"]) == 0
    text = capsys.readouterr().out
    (tmp_path / "mine.toml").write_text(text)
    assert scenario.load(tmp_path / "mine.toml") == dataclasses.replace(scenario.load("imu-loss"),
                                                                       source=str(tmp_path / "mine.toml"))


def test_an_unknown_scenario_name_is_one_line_with_a_suggestion(capsys):
    assert cli.main(["scenarios", "paper-9"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "did you mean 'paper-3'?" in err and err.startswith("pipebot scenarios: ")
