"""Scenario files: the built-in ones (hil/robot/scenarios/*.toml), loading one, and overrides (``--set``).

What a scenario holds and the check of a parsed file (:mod:`pipebot.hil.contract.scenario_schema`, whose docstring
gives the file format), its keys and their bounds (:mod:`pipebot.hil.contract.scenario_keys`) are the contract's;
this module finds the text, reads it (at most :data:`MAX_FILE_BYTES` of UTF-8, one line for any failure),
sets overrides in the parsed TOML (``{"initial.phi_deg": 12.5}``: ``pipebot hil --set``, a sweep's runs)
and hands it to :func:`validate`, so an override is checked like the file.
"""
from __future__ import annotations

import copy
import importlib.resources
import json
import tomllib
from pathlib import Path
from typing import Any, Mapping

from pipebot.common.errors import shown
from pipebot.common.tomlfile import parse_validated, read_text
from pipebot.common.validate import suggest
# the schema, re-exported: a scenario's users import it from here with the loader
from pipebot.hil.contract.scenario_keys import KEY_DOCS, MAX_OVERRIDES, MAX_STEPS
from pipebot.hil.contract.scenario_schema import InitialState, Scenario, ScenarioError, validate

__all__ = ["FOLDER", "InitialState", "KEY_DOCS", "MAX_FILE_BYTES", "MAX_OVERRIDES", "MAX_STEPS", "PACKAGE",
           "Scenario", "ScenarioError", "builtin_names", "builtin_text", "format_assignment", "load", "parse",
           "parse_assignment", "set_key", "source_text", "validate", "with_overrides"]

PACKAGE = "pipebot.hil.robot"
FOLDER = "scenarios"  # hil/robot/scenarios/*.toml, package data
MAX_FILE_BYTES = 16 * 2**20  # a 100,000-step set-point profile is about 2 MB


# --- loading ---------------------------------------------------------------

def builtin_names() -> list[str]:
    """Names of the built-in scenarios."""
    folder = importlib.resources.files(PACKAGE).joinpath(FOLDER)
    if not folder.is_dir():  # an install without the package data
        return []
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def builtin_text(name: str) -> str:
    """The TOML text of built-in scenario ``name`` (a start for one's own: ``pipebot scenarios NAME > my.toml``)."""
    if name not in builtin_names():
        raise ScenarioError(f"scenario {shown(name)} does not exist{suggest(name, builtin_names())}; "
                            f"choose one of: {', '.join(builtin_names())}")
    return importlib.resources.files(PACKAGE).joinpath(FOLDER, f"{name}.toml").read_text()


def load(name_or_path: str | Path, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """A built-in scenario by name, or a scenario file by path.

    Parameters
    ----------
    name_or_path : str or Path
    overrides : mapping of str to value, optional
        Key paths (``"initial.phi_deg"``, ``"sensors.imu.noise_std"``, ``"sensors.imu.bias[2]"``) and the
        values set there in the parsed TOML before it is validated (:func:`set_key`).

    Raises
    ------
    ScenarioError
        One line naming the file or the key.
    """
    if overrides:
        text, source = source_text(name_or_path)
        return parse_validated(text, source, lambda raw, src: validate(with_overrides(raw, overrides), src),
                               ScenarioError)
    text = str(name_or_path)
    if text in builtin_names():
        resource = importlib.resources.files(PACKAGE).joinpath(FOLDER, f"{text}.toml")
        return parse(resource.read_text(), f"scenario {text}")
    path = Path(text)
    try:
        there = path.exists() or path.is_symlink()
    except (OSError, ValueError):  # a name too long for the file system: read_text says so in one line
        there = True
    if there:
        return parse(read_text(path, "scenario file", ScenarioError, MAX_FILE_BYTES), str(path))
    if path.suffix == ".toml" or len(path.parts) > 1:
        raise ScenarioError(f"{path}: no such scenario file")
    raise ScenarioError(f"scenario {shown(text)} does not exist{suggest(text, builtin_names())}; "
                        f"choose one of: {', '.join(builtin_names())}, or give a .toml file")


def source_text(name_or_path: str | Path) -> tuple[str, str]:
    """The TOML text of a built-in scenario or a scenario file, and the name messages give it."""
    text = str(name_or_path)
    if text in builtin_names():
        return builtin_text(text), f"scenario {text}"
    path = Path(text)
    try:
        there = path.exists() or path.is_symlink()
    except (OSError, ValueError):  # a name too long for the file system: read_text says so in one line
        there = True
    if not there and path.suffix != ".toml" and len(path.parts) == 1:
        raise ScenarioError(f"scenario {shown(text)} does not exist{suggest(text, builtin_names())}; "
                            f"choose one of: {', '.join(builtin_names())}, or give a .toml file")
    return read_text(path, "scenario file", ScenarioError, MAX_FILE_BYTES), str(path)


def set_key(raw: dict[str, Any], key: str, value: Any) -> None:
    """Set dotted ``key`` (a last part may index a list: ``sensors.imu.bias[2]``) in parsed TOML ``raw``.

    Tables on the way are made, or copied (so a table ``raw`` shares with another dict is not changed, nor
    an indexed list); an unknown key is left to :func:`validate`, which names it.

    Raises
    ------
    ScenarioError
        A malformed path, a path through a value that is not a table, an index out of its list.
    """
    parts = key.split(".")
    if not key or any(not p for p in parts) or len(parts) > 4:
        raise ScenarioError(f"{shown(key)}: not a key path (such as initial.phi_deg or sensors.imu.bias[2])")
    table: Any = raw
    for k, part in enumerate(parts[:-1]):
        inner = table.get(part, {})
        if not isinstance(inner, dict):
            raise ScenarioError(f"{'.'.join(parts[:k + 1])}: is not a table, cannot set {key}")
        table[part] = inner = dict(inner)  # copied on the way: the caller's tables are not changed
        table = inner
    last = parts[-1]
    name, bracket, index = last.partition("[")
    if not bracket:
        table[last] = value
        return
    if not index.endswith("]") or not index[:-1].isdigit():
        raise ScenarioError(f"{shown(key)}: an index is [0], [1], ...")
    i = int(index[:-1])
    if name not in table:  # a list a scenario may leave out: the sensors' 4 channels
        table[name] = [0.0] * 4 if key.startswith("sensors.imu.") else []
    items = table[name]
    if not isinstance(items, list) or i >= len(items):
        raise ScenarioError(f"{shown(key)}: {'.'.join(parts[:-1] + [name])} has no element {i}")
    table[name] = items = list(items)
    items[i] = value


def parse_assignment(item: str) -> tuple[str, Any]:
    """``KEY=VALUE`` of ``pipebot hil --set``: VALUE is a TOML value (``12.5``, ``[0.001, 0, 0, 0]``, ``"text"``);
    a bare word that is not one is taken as a string."""
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ScenarioError(f"--set {shown(item)}: expected KEY=VALUE, such as initial.phi_deg=12.5")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except (tomllib.TOMLDecodeError, ValueError, RecursionError):
        value = text.strip()
    return key, value


def format_assignment(key: str, value: Any) -> str:
    """``KEY=VALUE`` that :func:`parse_assignment` reads back to the same value, bit for bit
    (``repr`` of a float round-trips, and is valid TOML for every finite float)."""
    def toml(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return repr(v)
        if isinstance(v, int):
            return str(v)
        if isinstance(v, (list, tuple)):
            return "[" + ",".join(toml(x) for x in v) + "]"
        return json.dumps(str(v))  # a TOML basic string
    return f"{key}={toml(value)}"


def with_overrides(raw: dict[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of parsed TOML ``raw`` with each ``key path -> value`` of ``overrides`` set (:func:`set_key`)."""
    if len(overrides) > MAX_OVERRIDES:
        raise ScenarioError(f"{len(overrides)} overrides, at most {MAX_OVERRIDES}")
    out = dict(raw)  # set_key copies each table on a key's path: ``raw`` is left as it was
    for key, value in overrides.items():
        set_key(out, key, copy.deepcopy(value))
    return out


def parse(text: str, source: str) -> Scenario:
    """Parse and validate scenario TOML text; ``source`` names it in messages."""
    return parse_validated(text, source, validate, ScenarioError)
