"""What ``pipebot_hil(scenario=..., faults=..., **overrides)`` runs: a validated Scenario.

The scenario is a built-in name, a TOML file, a dict of the same keys as a scenario file, or a
:class:`pipebot.hil.robot.scenario.Scenario`. ``overrides`` are scenario keys: a table (``initial={"phi_deg": -10}``)
is merged key by key into the scenario's own, any other value replaces it; ``faults`` are appended to the
scenario's own ``[[faults]]``. The result is validated exactly as a scenario file is
(:func:`pipebot.hil.robot.scenario.validate`), so a bad key is the same one line as in ``pipebot hil``.
"""
from __future__ import annotations

import copy
import importlib.resources
from pathlib import Path
from typing import Any, Mapping, Sequence

from pipebot.common.tomlfile import parse_validated, read_text
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.robot.scenario import Scenario, ScenarioError

SCENARIO_KEYS = ("name", "description", "duration_s", "flow_velocity_mps", "setpoint", "initial", "sensors",
                 "metrics", "checks", "faults", "actuators")
"""The top-level keys of a scenario file (hil/contract/scenario_schema.py validates them)."""


def _raw(spec: str | Path | Mapping[str, Any]) -> tuple[dict[str, Any], str]:
    """The scenario's keys as a new dict, and what to call it in messages."""
    if isinstance(spec, Mapping):
        return copy.deepcopy(dict(spec)), "scenario dict"
    text = str(spec)
    if isinstance(spec, str) and text in scenarios.builtin_names():
        resource = importlib.resources.files(scenarios.PACKAGE).joinpath(scenarios.FOLDER, f"{text}.toml")
        source, body = f"scenario {text}", resource.read_text()
    else:
        path = Path(text)
        if not (path.exists() or path.suffix == ".toml" or len(path.parts) > 1):
            scenarios.load(text)  # not a file: the loader's one line, with the names to choose from
        source = str(path)
        body = read_text(path, "scenario file", ScenarioError, scenarios.MAX_FILE_BYTES)
    # the file's keys, not yet validated (that is done once, after the overrides): TOML errors in one line
    return parse_validated(body, source, lambda raw, _: raw, ScenarioError), source


def build(spec: str | Path | Mapping[str, Any] | Scenario, faults: Sequence[Mapping[str, Any]] | None,
          overrides: Mapping[str, Any], default_name: str) -> Scenario:
    """A validated scenario from ``spec`` with ``faults`` added and ``overrides`` applied.

    Parameters
    ----------
    spec : str, Path, dict or Scenario
        A built-in name (``"paper-3"``, ``"imu-loss"``, ...), a TOML file, a dict of scenario keys, or a
        Scenario (run as it is: no faults or overrides on top).
    faults : list of dict, optional
        ``[[faults]]`` tables (hil/contract/fault_schema.py), appended to the scenario's own.
    overrides : dict
        Scenario keys (:data:`SCENARIO_KEYS`) to change.
    default_name : str
        The name of a dict scenario that gives none.

    Raises
    ------
    ScenarioError
        One line naming the source and the bad key.
    """
    if isinstance(spec, Scenario):
        if faults or overrides:
            raise ScenarioError(f"scenario {spec.name}: a Scenario object runs as it is; give a name, TOML file or "
                                "dict to add faults or change keys")
        return spec
    if not isinstance(spec, (str, Path, Mapping)):
        raise ScenarioError(f"scenario: give a built-in name, a TOML file, a dict or a Scenario, "
                            f"not {type(spec).__name__}")
    raw, source = _raw(spec)
    if isinstance(spec, Mapping):
        raw.setdefault("name", default_name)
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(raw.get(key), dict):
            raw[key] = {**raw[key], **copy.deepcopy(dict(value))}
        else:
            raw[key] = copy.deepcopy(value)
    if faults:
        if isinstance(faults, Mapping) or not isinstance(faults, Sequence):
            raise ScenarioError("faults: give a list of [[faults]] tables (dicts)")
        raw["faults"] = [*raw.get("faults", []), *copy.deepcopy(list(faults))]
    try:
        return scenarios.validate(raw, source)
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
