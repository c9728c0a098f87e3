"""Design configuration: the TOML schema, loading, and validation.

Every check names the offending key and says what to change, so that the CLI
can print it as one line (see :class:`ConfigError`).
"""
from __future__ import annotations

import importlib.resources
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pipebot.common.errors import ConfigError, shown
from pipebot.common.validate import Validator, choice_problem, key_shown as _key, range_problem, suggest as _suggest
from pipebot.common.keydoc import KeyDoc
from pipebot.common.tomlfile import parse_validated, read_text


@dataclass(frozen=True)
class Rule:
    """A value check and the range it accepts, as docs/config.md prints it (``pipebot config-doc``).

    ``test(value)`` is None for an accepted value, else what is wrong ("must be > 0").
    """

    test: Callable[[Any], str | None]
    text: str

    def __call__(self, value: Any) -> str | None:
        return self.test(value)


# the words of every range and choice are pipebot.common.validate's, as for a scenario or a sweep spec
_positive = Rule(lambda v: range_problem(v, 0.0, low_open=True), "> 0")
_non_negative = Rule(lambda v: range_problem(v, 0.0), ">= 0")


def _float_range(lo: float, hi: float, why: str) -> Rule:
    def check(v: float) -> str | None:
        if v <= 0 < lo:
            return "must be > 0"
        return range_problem(v, lo, hi, why=why)
    return Rule(check, f"{lo:g} to {hi:g}")


# Bounds on what sizes time or leaves the model's range; tests/hostile/configs holds files beyond each.
RATE_RANGE_HZ = (1.0, 100_000.0)
"""The firmware's period is whole microseconds (``PB_CONTROL_PERIOD_US``): above 100 kHz it is 10 us or less and
rounds by up to 5 %; below 1 Hz one step outlasts a whole scenario, and the sampled-loop search band of
designer/sampled.py (0.1 Hz to 10 MHz) holds the whole range."""
MAX_FLOW_MPS = 10.0
"""|V_f| at most: water mains are designed for about 1-3 m/s and 10 m/s is beyond any pipe's rating; a flow of
1e300 m/s makes the drag of eq. (1) overflow to inf and the simulated robot NaN."""


def _one_of(*choices: str) -> Rule:
    def check(v: Any) -> str | None:
        return choice_problem(v, choices)
    return Rule(check, " or ".join(f'"{c}"' for c in choices))


def _int_range(lo: int, hi: int) -> Rule:
    def check(v: Any) -> str | None:
        return range_problem(v, lo, hi, integer=True)
    return Rule(check, f"{lo} to {hi}")


_flow = Rule(lambda v: range_problem(v, -MAX_FLOW_MPS, MAX_FLOW_MPS, unit="m/s", why="water mains run at 1-3 m/s"),
             f"-{MAX_FLOW_MPS:g} to {MAX_FLOW_MPS:g}")
# Q and R: symmetric, Q positive semi-definite and R positive definite (_check_weights, eq. 5)
_weights = {"Q": Rule(lambda v: None, "symmetric, positive semi-definite"),
            "R": Rule(lambda v: None, "symmetric, positive definite")}


@dataclass(frozen=True)
class Key:
    """One configuration key: its type, its check, what it means and its unit ("" for a number without one)."""

    kind: str  # "float", "int", "str", "matrix"
    check: Rule
    doc: str
    unit: str = ""


# The schema: section -> key -> Key. The unit is also in the key's name; docs/config.md is generated from
# this table (`pipebot config-doc`), so a key, its range and its unit are written here only.
SCHEMA: dict[str, dict[str, Key]] = {
    "robot": {
        "mass_kg": Key("float", _positive, "robot mass m (Table 1)", "kg"),
        "Iyy_kgm2": Key("float", _positive, "moment of inertia about y (Table 1)", "kg*m^2"),
        "Izz_kgm2": Key("float", _positive, "moment of inertia about z (Table 1)", "kg*m^2"),
        "arm_length_m": Key("float", _positive, "arm length L_a (Table 1)", "m"),
        "wheel_radius_m": Key("float", _positive, "wheel radius R (Table 1)", "m"),
    },
    "pipe": {
        "diameter_m": Key("float", _positive, "pipe diameter D", "m"),
        "flow_velocity_mps": Key("float", _flow, "flow velocity V_f, along +x", "m/s"),
    },
    "drag": {
        "water_density_kgpm3": Key("float", _positive, "rho in eq. (1)", "kg/m^3"),
        "drag_coefficient": Key("float", _non_negative, "C_d in eq. (1)"),
        "frontal_area_m2": Key("float", _non_negative, "A in eq. (1)", "m^2"),
    },
    "lqr": {
        "Q": Key("matrix", _weights["Q"], "state weight on [phi, phidot, psi, psidot], 4x4 or its diagonal"),
        "R": Key("matrix", _weights["R"], "input weight on [tau1, tau2, tau3], 3x3 or its diagonal"),
    },
    "pid": {
        "kp": Key("float", _non_negative, "proportional gain", "N*m/(m/s)"),
        "ki": Key("float", _non_negative, "integral gain", "N*m/m"),
        "kd": Key("float", _non_negative, "derivative gain", "N*m/(m/s^2)"),
        "derivative_filter_radps": Key("float", _positive, "derivative filter pole N", "rad/s"),
        "derivative_on": Key("str", _one_of("measurement", "error"), "what is differentiated"),
        "integrator_limit_Nm": Key("float", _positive, "integrator clamp (at most control.torque_limit_Nm)", "N*m"),
    },
    "control": {
        "rate_hz": Key("float", _float_range(*RATE_RANGE_HZ, "the firmware's period is whole microseconds"),
                       "control rate f_s", "Hz"),
        "torque_limit_Nm": Key("float", _positive, "per-wheel torque saturation", "N*m"),
    },
    "ranges": {
        "angle_rad": Key("float", _positive, "design range of |phi|, |psi|", "rad"),
        "rate_radps": Key("float", _positive, "design range of |phidot|, |psidot|", "rad/s"),
        "wheel_speed_radps": Key("float", _positive, "design range of |omega_i|", "rad/s"),
        "velocity_mps": Key("float", _positive, "design range of |V_d| (at most wheel_speed_radps * wheel_radius_m)",
                            "m/s"),
    },
    "fixed_point": {
        "signal_bits": Key("int", _int_range(8, 16), "word length of I/O signals", "bit"),
        "coeff_bits": Key("int", _int_range(8, 32), "word length of coefficients (at least signal_bits)", "bit"),
        "accumulator_bits": Key("int", _int_range(32, 64), "word length of accumulators", "bit"),
        "rounding": Key("str", _one_of("nearest", "floor"), "rounding of every right shift"),
    },
    "firmware": {
        "watchdog_periods": Key("int", _int_range(0, 1000), "control periods a watched stream may miss; SAFE in the next",
                                "control period"),
        "link_timeout_ms": Key("int", _int_range(1, 60000), "wall-clock silence before the host firmware goes SAFE",
                               "ms"),
    },
}

MATRIX_SIZES = {"Q": 4, "R": 3}
MAX_FILE_BYTES = 2**20
"""A config file is about 2 kB; 1 MiB is 500 times that, and a bigger file is refused before it is read."""


@dataclass(frozen=True)
class Config:
    """A validated design configuration.

    Attributes
    ----------
    values : dict
        ``section -> key -> value`` with floats, ints and strings as in the
        TOML, and Q, R expanded to full square lists of lists.
    source : str
        Where it came from (a preset name or a file path), for messages.
    """

    values: dict[str, dict[str, Any]]
    source: str

    def __getitem__(self, section: str) -> dict[str, Any]:
        return self.values[section]

    @property
    def Q(self) -> np.ndarray:
        return np.array(self.values["lqr"]["Q"], dtype=float)

    @property
    def R(self) -> np.ndarray:
        return np.array(self.values["lqr"]["R"], dtype=float)

    def with_rate(self, rate_hz: float) -> "Config":
        """Return a copy with another control rate, validated like the file."""
        raw = {s: dict(v) for s, v in self.values.items()}
        raw["control"]["rate_hz"] = rate_hz
        return validate(raw, self.source)


def _float(v: int | float) -> float:
    """``float(v)``, inf for an integer beyond the float range (``robot.mass_kg = 10**400``)."""
    try:
        return float(v)
    except OverflowError:
        return math.inf


_v = Validator(ConfigError)


def _coerce(where: str, key: Key, value: Any, name: str) -> Any:
    if key.kind == "float":
        return _v.number(where, value)
    if key.kind == "int":
        return _v.integer(where, value)
    if key.kind == "str":
        return _v.string(where, value)
    return _coerce_matrix(where, value, MATRIX_SIZES[name])


def _coerce_matrix(where: str, value: Any, n: int) -> list[list[float]]:
    def number(v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(_float(v)):
            raise ConfigError(f"{where}: entries must be finite numbers, got {shown(v)}")
        return float(v)

    if not isinstance(value, list) or not value:
        raise ConfigError(f"{where}: must be a list of {n} numbers (the diagonal) or {n} rows of {n}")
    if all(not isinstance(v, list) for v in value):
        if len(value) != n:
            raise ConfigError(f"{where}: the diagonal must have {n} entries, got {len(value)}")
        diag = [number(v) for v in value]
        return [[diag[i] if i == j else 0.0 for j in range(n)] for i in range(n)]
    if len(value) != n or any(not isinstance(r, list) or len(r) != n for r in value):
        raise ConfigError(f"{where}: must be {n} rows of {n} numbers")
    return [[number(v) for v in row] for row in value]


def validate(raw: dict[str, Any], source: str) -> Config:
    """Check a parsed TOML document against :data:`SCHEMA`.

    Parameters
    ----------
    raw : dict
        The parsed TOML.
    source : str
        A name for messages.

    Returns
    -------
    Config

    Raises
    ------
    ConfigError
        On the first unknown key, missing key, wrong type or non-physical
        value; the message names the key.
    """
    values: dict[str, dict[str, Any]] = {}
    for section in raw:
        if section not in SCHEMA:
            raise ConfigError(f"[{_key(section)}]: unknown section{_suggest(section, list(SCHEMA))}")
        if not isinstance(raw[section], dict):
            raise ConfigError(f"{section}: must be a table [{section}]")
    for section, keys in SCHEMA.items():
        given = raw.get(section)
        if given is None:
            raise ConfigError(f"[{section}]: missing section")
        for name in given:
            if name not in keys:
                raise ConfigError(f"{section}.{_key(name)}: unknown key{_suggest(name, list(keys))}")
        values[section] = {}
        for name, key in keys.items():
            where = f"{section}.{name}"
            if name not in given:
                raise ConfigError(f"{where}: missing")
            value = _coerce(where, key, given[name], name)
            problem = key.check(value)
            if problem:
                raise ConfigError(f"{where}: {problem}, got {shown(value)}")
            values[section][name] = value
    _check_weights(values["lqr"])
    _check_consistency(values)
    return Config(values, source)


def _check_weights(lqr: dict[str, Any]) -> None:
    # Eq. (5): Q must be positive semi-definite and R positive definite.
    for name, definite in (("Q", False), ("R", True)):
        m = np.array(lqr[name])
        if not np.allclose(m, m.T):
            raise ConfigError(f"lqr.{name}: must be symmetric")
        low = float(np.linalg.eigvalsh(m).min())
        if definite and low <= 0:
            raise ConfigError(f"lqr.R: must be positive definite (smallest eigenvalue {low:g})")
        if not definite and low < -1e-12 * max(1.0, float(np.abs(m).max())):
            raise ConfigError(f"lqr.Q: must be positive semi-definite (smallest eigenvalue {low:g})")


def _check_consistency(v: dict[str, dict[str, Any]]) -> None:
    if v["pid"]["integrator_limit_Nm"] > v["control"]["torque_limit_Nm"]:
        raise ConfigError("pid.integrator_limit_Nm: must not exceed control.torque_limit_Nm")
    if v["fixed_point"]["coeff_bits"] < v["fixed_point"]["signal_bits"]:
        raise ConfigError("fixed_point.coeff_bits: must be >= fixed_point.signal_bits")
    speed = v["ranges"]["wheel_speed_radps"] * v["robot"]["wheel_radius_m"]
    if v["ranges"]["velocity_mps"] > speed:
        raise ConfigError(
            f"ranges.velocity_mps: exceeds what the wheel speed range allows "
            f"({speed:g} m/s by eq. (16)); raise ranges.wheel_speed_radps")


def preset_names() -> list[str]:
    """Names of the built-in presets."""
    folder = importlib.resources.files("pipebot.designer.presets")
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def preset_text(name: str) -> str:
    """The TOML text of a built-in preset."""
    if name not in preset_names():
        raise ConfigError(f"preset {name!r} does not exist; choose one of: {', '.join(preset_names())}")
    return importlib.resources.files("pipebot.designer.presets").joinpath(f"{name}.toml").read_text()


def parse(text: str, source: str) -> Config:
    """Parse and validate TOML text."""
    return parse_validated(text, source, validate, ConfigError)


def load(path: str | Path | None = None, preset: str | None = None) -> Config:
    """Load a config file, or a preset (``paper`` when neither is given)."""
    if path is not None:
        p = Path(path)
        text = read_text(p, "config file", ConfigError, MAX_FILE_BYTES,
                         missing=f"; start one with `pipebot presets paper > {p.name}`")
        return parse(text, str(p))
    name = preset or "paper"
    return parse(preset_text(name), f"preset {name}")


def _doc_value(v: Any) -> str:
    """A preset's value as docs/config.md shows it: a diagonal matrix by its diagonal."""
    if isinstance(v, list):
        n = len(v)
        if all(v[i][j] == 0 for i in range(n) for j in range(n) if i != j):
            return "diagonal [" + ", ".join(f"{v[i][i]:g}" for i in range(n)) + "]"
        return "[" + ", ".join("[" + ", ".join(f"{x:g}" for x in row) + "]" for row in v) + "]"
    if isinstance(v, str):
        return f'"{v}"'
    return f"{v:g}"


def key_docs() -> list[KeyDoc]:
    """Every key of :data:`SCHEMA` as docs/config.md lists it (``pipebot config-doc``).

    A config file must give every key; the value shown beside "required" is the ``paper`` preset's,
    which ``pipebot design`` uses without ``--config``.
    """
    paper = load(preset="paper")
    kinds = {"float": "float", "int": "int", "str": "string"}
    out = []
    for section, keys in SCHEMA.items():
        for name, key in keys.items():
            n = MATRIX_SIZES.get(name)
            kind = f"{n}x{n} or list of {n} float (the diagonal)" if key.kind == "matrix" else kinds[key.kind]
            out.append(KeyDoc(f"{section}.{name}", kind, key.unit, f"required; paper: {_doc_value(paper[section][name])}",
                              key.check.text, key.doc))
    return out
