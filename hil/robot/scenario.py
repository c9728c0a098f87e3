"""HIL scenarios: what the simulated robot does, and what it must achieve.

A scenario is a TOML file (the built-in ones are ``hil/robot/scenarios/*.toml``;
``pipebot`` finds them by name)::

    name = "paper-3"                  # required: 1 to 64 printable characters
    description = "..."               # optional
    duration_s = 2.0                  # required, > 0 and at most 600 s; 2 to 10^6 control periods
    flow_velocity_mps = 0.0           # optional: overrides the design's V_f; within +-10 m/s

    [setpoint]                        # required
    profile = [[0.0, 0.5]]            # [t_s, v_mps] steps, held; first t_s = 0,
                                      # times increasing and below duration_s
    [initial]                         # optional, all 0 by default
    phi_deg = -23.0                   # also psi_deg, phidot_radps, psidot_radps, v_mps

    [sensors]                         # optional: ideal sensors by default
    seed = 0
    [sensors.imu]                     # hil.robot.sensors.ImuSettings
    noise_std = [0.0, 0.0, 0.0, 0.0]  # [phi rad, phidot rad/s, psi rad, psidot rad/s]
    bias = [0.0, 0.0, 0.0, 0.0]
    latency_periods = 0
    [sensors.encoders]                # hil.robot.sensors.EncoderSettings
    counts_per_rev = 0                # 0: ideal, the speed of eq. (16)
    noise_std_radps = 0.0
    bias_radps = 0.0
    latency_periods = 0

    [plant]                           # optional: the true robot, where it differs from the design's
    mass_kg = 2.5                     # also Iyy_kgm2, Izz_kgm2, arm_length_m, wheel_radius_m, diameter_m,
                                      # water_density_kgpm3, drag_coefficient, frontal_area_m2 (PLANT_BOUNDS)

    [metrics]                         # optional: hil.results.metrics.MetricOptions
    v_band_pct = 2.0                  # velocity band, % of the step
    angle_tol_deg = 0.5               # angle settling tolerance
    after_s = 1.0                     # start of *_max_after_deg
    torque_band_Nm = 0.03             # torque convergence band (30 N*mm)
    final_fraction = 0.2              # "final part" of the run for means

    [[checks]]                        # any number
    name = "velocity reaches V_d"
    metric = "v_settle_s"             # a key of hil.results.metrics.METRICS
    compare = "<"                     # <, <=, >, >=, or between ([low, high])
    threshold = 0.5
    claim = "Section 5: ... in less than 0.5 seconds"

    [actuators]                       # optional: hil.faults.spec
    hold_periods = 2                  # a missed answer: last command kept N periods, then zero
    [[faults]]                        # any number: hil.faults.spec (kinds, keys, bounds)
    kind = "silent"
    sensor = "imu"
    start_s = 0.5
    end_s = 0.6

``[plant]`` changes only the simulated robot: the firmware keeps the gains of the design it was built from,
so a sweep can ask how one fixed K copes with a heavier robot or another pipe (:meth:`Scenario.params`; the
arm must still reach the wall, ``RobotParams.from_config``'s rule, else one line naming ``plant.diameter_m``).
:func:`load` takes ``overrides`` (``{"initial.phi_deg": 12.5}``: ``pipebot hil --set``), applied to the
parsed TOML before it is validated, so an override is checked like the file.

The metrics are defined precisely in :mod:`hil.results.metrics`. The built-in
``paper-1`` to ``paper-3`` are Table 4's iterations with Section 5's claims
as checks: the velocity within 2 % of V_d for good in under 0.5 s
(``v_settle_s``), ``|phi|`` and ``|psi|`` below 0.5 deg for good within 1 s
(``*_settle_s``) and, for iteration 3 (Fig. 4d), the first torque command
within 10 % of 12 N*m, every torque within +-30 N*mm of its final mean from
0.02 s on, that final mean within 30 N*mm of zero, and the fluctuation after
convergence within +-30 N*mm of its mean.

A bad file raises :class:`ScenarioError`: one line, naming the key. Every value that sizes memory or time
is bounded (the ``MAX_*`` constants below and in :mod:`hil.robot.sensors`; tests/hostile/scenarios holds a
file beyond each bound), and the file itself is at most 16 MiB of UTF-8. The name is shown as written; the run
folder made from it goes through :func:`hil.results.run_folder.safe_slug`.
"""
from __future__ import annotations

import bisect
import copy
import functools
import importlib.resources
import json
import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from pipebot.designer.config import MAX_FLOW_MPS
from pipebot.common.errors import UserError, shown
from pipebot.common.keydoc import KeyDoc
from pipebot.common.toml_checks import TableChecks, suggest as _suggest
from pipebot.common.tomlfile import parse_validated, read_text
from pipebot.designer.model import RobotParams
from pipebot.hil.results.metrics import CHECK_METRICS, COMPARISONS, Check, MetricOptions
from pipebot.hil.faults.spec import FaultPlan, FaultSpecError, parse as parse_faults
from pipebot.hil.robot.sensors import (MAX_COUNTS_PER_REV, MAX_LATENCY_PERIODS, MAX_SENSOR_ERROR, EncoderSettings,
                               ImuSettings, SensorSettings)

PACKAGE = "pipebot.hil.robot"
FOLDER = "scenarios"  # hil/robot/scenarios/*.toml, package data

# Bounds on everything that sizes memory or time, or that the plant cannot take (tests/hostile/scenarios holds a
# file beyond each). A run costs about 0.3 ms and 260 bytes of memory per step on sil (measured with pipebot hil: 20,000
# steps in 6.3 s and +4.6 MB over 2,000 steps), so 10^6 steps is about 5 minutes and 260 MB: the most one run may take.
MAX_STEPS = 1_000_000
MIN_STEPS = 2        # the metrics need two samples: fewer would evaluate no check and pass vacuously
MAX_DURATION_S = 600.0  # 10 minutes of simulated time, 300 times the paper's runs
MAX_FILE_BYTES = 16 * 2**20  # a 100,000-step set-point profile is about 2 MB
MAX_NAME_CHARS = 64  # the name is shown in every line and figure; its run folder is made safe apart (run_folder.py)
MAX_TEXT_CHARS = 2000  # description, check names and claims
MAX_CHECKS = 256
MAX_SEED = 2**64 - 1
INITIAL_BOUNDS = {"phi_deg": 180.0, "psi_deg": 180.0, "phidot_radps": 100.0, "psidot_radps": 100.0, "v_mps": 10.0}
"""|initial value| at most: a half turn, 5 times the rate design range, the flow bound; the plant stays finite there."""
PLANT_BOUNDS = {"mass_kg": ("kg", 1000.0, "mass m"), "Iyy_kgm2": ("kg*m^2", 100.0, "moment of inertia about y"),
                "Izz_kgm2": ("kg*m^2", 100.0, "moment of inertia about z"), "arm_length_m": ("m", 10.0, "arm length L_a"),
                "wheel_radius_m": ("m", 10.0, "wheel radius R"), "diameter_m": ("m", 20.0, "pipe diameter D"),
                "water_density_kgpm3": ("kg/m^3", 20000.0, "rho in eq. (1)"),
                "drag_coefficient": ("", 100.0, "C_d in eq. (1)"), "frontal_area_m2": ("m^2", 100.0, "A in eq. (1)")}
"""``[plant]`` keys: unit, upper bound, meaning. Each is > 0 (the drag terms >= 0) and at most the bound: 400 times
Table 1's robot and 50 times the paper's pipe, beyond any in-pipe robot, so the plant stays finite."""
_PLANT_ZERO_OK = ("drag_coefficient", "frontal_area_m2")
MAX_OVERRIDES = 1000
"""Key paths one load may override (``pipebot hil --set``; a sweep sets a few)."""


class ScenarioError(UserError, ValueError):
    """A scenario file is missing, unreadable or invalid; the message names the key."""


@dataclass(frozen=True)
class InitialState:
    """Initial state of the robot (angles in degrees, as Table 4 gives them)."""

    phi_deg: float = 0.0
    psi_deg: float = 0.0
    phidot_radps: float = 0.0
    psidot_radps: float = 0.0
    v_mps: float = 0.0


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (see the module docstring for the file format)."""

    name: str
    duration_s: float
    profile: tuple[tuple[float, float], ...]
    description: str = ""
    flow_velocity_mps: float | None = None
    initial: InitialState = field(default_factory=InitialState)
    sensors: SensorSettings = field(default_factory=SensorSettings)
    metric_options: MetricOptions = field(default_factory=MetricOptions)
    checks: tuple[Check, ...] = ()
    source: str = ""
    faults: FaultPlan = field(default_factory=FaultPlan)  # hil/faults/spec.py: [[faults]] and [actuators]
    plant: tuple[tuple[str, float], ...] = ()  # [plant]: (RobotParams field, value), the true robot's overrides

    def setpoint(self, t_s: float) -> float:
        """``V_d(t)``: the last profile step at or before ``t_s`` (held), m/s; O(log n) per call."""
        k = bisect.bisect_right(self._profile_times, t_s + 1e-9) - 1
        return self.profile[max(k, 0)][1]

    @functools.cached_property
    def _profile_times(self) -> list[float]:
        # built once: rebuilt per call, a 100,000-step profile made every step O(n)
        return [t for t, _ in self.profile]

    def initial_state(self) -> np.ndarray:
        """The plant's initial ``[x, v, phi, phidot, psi, psidot]`` (SI, x = 0)."""
        i = self.initial
        return np.array([0.0, i.v_mps, math.radians(i.phi_deg), i.phidot_radps,
                         math.radians(i.psi_deg), i.psidot_radps])

    def params(self, base: RobotParams) -> RobotParams:
        """The simulated robot: the design's parameters with this scenario's ``[plant]`` and flow velocity.

        Parameters
        ----------
        base : RobotParams
            The robot the design was made for (``hil.robot.plant.params_from_design``).

        Returns
        -------
        RobotParams

        Raises
        ------
        ScenarioError
            The arm cannot reach the wall of the pipe (``L_a cos(theta) + R = D/2`` needs
            ``0 < D/2 - R <= L_a``, as ``RobotParams.from_config`` requires of a design).
        """
        changes: dict[str, float] = dict(self.plant)
        if self.flow_velocity_mps is not None:
            changes["flow_velocity_mps"] = self.flow_velocity_mps
        if not changes:
            return base
        p = replace(base, **changes)
        if not 0.0 < p.diameter_m / 2.0 - p.wheel_radius_m <= p.arm_length_m:
            raise ScenarioError(
                f"plant.diameter_m: an arm of {p.arm_length_m:g} m with wheels of radius {p.wheel_radius_m:g} m "
                f"fits pipes from {2 * p.wheel_radius_m:g} to {2 * (p.arm_length_m + p.wheel_radius_m):g} m, "
                f"got {p.diameter_m:g} m")
        return p

    def periods(self, period_s: float) -> int:
        """Number of control periods in ``duration_s``.

        Raises
        ------
        ScenarioError
            Fewer than :data:`MIN_STEPS` (no check could be evaluated: a pass would be vacuous) or more than
            :data:`MAX_STEPS`.
        """
        n = int(round(self.duration_s / period_s))
        rate = f"{1.0 / period_s:g} Hz"
        if n < MIN_STEPS:
            raise ScenarioError(f"duration_s = {self.duration_s:g} s is {n} control periods at {rate}: nothing "
                                f"could be checked; make it at least {MIN_STEPS * period_s:g} s")
        if n > MAX_STEPS:
            raise ScenarioError(f"duration_s = {self.duration_s:g} s is {n} control periods at {rate}, more than "
                                f"the {MAX_STEPS} one run may take; make it at most {MAX_STEPS * period_s:g} s")
        return n


# --- the keys, as docs/config.md lists them (`pipebot config-doc`) ------------

def _d(x: float) -> str:
    return f"{x:g}"


_IMU, _ENC, _MET = ImuSettings(), EncoderSettings(), MetricOptions()
_SIGNAL_UNITS = "rad, rad/s, rad, rad/s"
_LATENCY = f"0 to {MAX_LATENCY_PERIODS}"
KEY_DOCS: tuple[KeyDoc, ...] = (
    KeyDoc("name", "string", "", "required", f"1 to {MAX_NAME_CHARS} printable characters", "shown in every line"),
    KeyDoc("description", "string", "", '""', f"at most {MAX_TEXT_CHARS} characters",
           "one line: `pipebot scenarios` lists it"),
    KeyDoc("duration_s", "float", "s", "required",
           f"> 0, at most {_d(MAX_DURATION_S)}; {MIN_STEPS} to {MAX_STEPS} control periods", "simulated time"),
    KeyDoc("flow_velocity_mps", "float", "m/s", "the design's pipe.flow_velocity_mps",
           f"-{_d(MAX_FLOW_MPS)} to {_d(MAX_FLOW_MPS)}", "flow velocity V_f, overriding the design's"),
    KeyDoc("setpoint.profile", "list of [t_s, v_mps]", "s, m/s", "required",
           f"first t_s = 0, increasing, below duration_s; at most {MAX_STEPS} steps",
           "velocity set-point V_d: each step held until the next"),
    *(KeyDoc(f"initial.{f.name}", "float", "deg" if f.name.endswith("_deg") else
             "rad/s" if f.name.endswith("_radps") else "m/s", _d(f.default),
             f"-{_d(INITIAL_BOUNDS[f.name])} to {_d(INITIAL_BOUNDS[f.name])}", f"initial {f.name.rsplit('_', 1)[0]}")
      for f in fields(InitialState)),
    KeyDoc("sensors.seed", "int", "", "0", "0 to 2^64 - 1", "seed of the sensors' noise generators"),
    KeyDoc("sensors.imu.noise_std", "list of 4 float", _SIGNAL_UNITS, str(list(_IMU.noise_std)),
           f"0 to {_d(MAX_SENSOR_ERROR)}", "std of the Gaussian noise on [phi, phidot, psi, psidot]"),
    KeyDoc("sensors.imu.bias", "list of 4 float", _SIGNAL_UNITS, str(list(_IMU.bias)),
           f"-{_d(MAX_SENSOR_ERROR)} to {_d(MAX_SENSOR_ERROR)}", "offset on [phi, phidot, psi, psidot]"),
    KeyDoc("sensors.imu.latency_periods", "int", "control period", str(_IMU.latency_periods), _LATENCY,
           "delay of every IMU reading"),
    KeyDoc("sensors.encoders.counts_per_rev", "int", "count/rev", str(_ENC.counts_per_rev),
           f"0 to {MAX_COUNTS_PER_REV}", "encoder resolution; 0: ideal, the speed of eq. (16)"),
    KeyDoc("sensors.encoders.noise_std_radps", "float", "rad/s", _d(_ENC.noise_std_radps),
           f"0 to {_d(MAX_SENSOR_ERROR)}", "std of the Gaussian noise on each wheel speed"),
    KeyDoc("sensors.encoders.bias_radps", "float", "rad/s", _d(_ENC.bias_radps),
           f"-{_d(MAX_SENSOR_ERROR)} to {_d(MAX_SENSOR_ERROR)}", "offset on each wheel speed"),
    KeyDoc("sensors.encoders.latency_periods", "int", "control period", str(_ENC.latency_periods), _LATENCY,
           "delay of every wheel-speed reading"),
    *(KeyDoc(f"plant.{k}", "float", unit, "the design's",
             f"{'>= 0' if k in _PLANT_ZERO_OK else '> 0'}, at most {_d(hi)}",
             f"the simulated robot's {what}; the firmware keeps the design's gains")
      for k, (unit, hi, what) in PLANT_BOUNDS.items()),
    KeyDoc("metrics.v_band_pct", "float", "%", _d(_MET.v_band_pct), "> 0", "velocity band, % of the step"),
    KeyDoc("metrics.angle_tol_deg", "float", "deg", _d(_MET.angle_tol_deg), "> 0", "angle settling tolerance"),
    KeyDoc("metrics.after_s", "float", "s", _d(_MET.after_s), ">= 0", "start of the `*_max_after_deg` metrics"),
    KeyDoc("metrics.torque_band_Nm", "float", "N*m", _d(_MET.torque_band_Nm), "> 0", "torque convergence band"),
    KeyDoc("metrics.final_fraction", "float", "", _d(_MET.final_fraction), "> 0, at most 1",
           "final part of the run, for the final means"),
    KeyDoc("checks[].name", "string", "", "required", f"printable, 1 to {MAX_TEXT_CHARS} characters, unique",
           f"one check (at most {MAX_CHECKS})"),
    KeyDoc("checks[].metric", "string", "", "required", "a metric of hil/results/metrics.py (METRICS, FAULT_METRICS)",
           "what is checked"),
    KeyDoc("checks[].compare", "string", "", "required", " or ".join(f'"{c}"' for c in COMPARISONS),
           "how the metric is compared"),
    KeyDoc("checks[].threshold", "float, or [low, high] for between", "the metric's", "required", "finite; low <= high",
           "what the metric is compared with"),
    KeyDoc("checks[].claim", "string", "", '""', f"at most {MAX_TEXT_CHARS} characters", "the claim it stands for"),
)
"""Every key of a scenario outside ``[[faults]]`` and ``[actuators]`` (those: :data:`hil.faults.spec.KEY_DOCS`)."""


@functools.lru_cache(maxsize=None)
def _keys_in(table: str) -> tuple[str, ...]:
    """The keys :data:`KEY_DOCS` gives table ``table`` ("" for the top level, "checks[]" for a check); cached:
    a sweep validates thousands of scenarios."""
    prefix = f"{table}." if table else ""
    names = [k.key[len(prefix):].split(".")[0].removesuffix("[]") for k in KEY_DOCS if k.key.startswith(prefix)]
    return tuple(dict.fromkeys(names))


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
        raise ScenarioError(f"scenario {shown(name)} does not exist{_suggest(name, builtin_names())}; "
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
    raise ScenarioError(f"scenario {shown(text)} does not exist{_suggest(text, builtin_names())}; "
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
        raise ScenarioError(f"scenario {shown(text)} does not exist{_suggest(text, builtin_names())}; "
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


def validate(raw: dict[str, Any], source: str = "") -> Scenario:
    """Check a parsed scenario; raise :class:`ScenarioError` naming the first bad key."""
    _known("", raw, [*_keys_in(""), "faults", "actuators"])
    name = _name(_required("name", raw))
    duration = _number("duration_s", _required("duration_s", raw))
    if not 0 < duration <= MAX_DURATION_S:
        raise ScenarioError(f"duration_s: must be > 0 and at most {MAX_DURATION_S:g} s (10 minutes), got {duration!r}")
    flow = raw.get("flow_velocity_mps")
    if flow is not None and abs(_number("flow_velocity_mps", flow)) > MAX_FLOW_MPS:
        raise ScenarioError(f"flow_velocity_mps: must be within +-{MAX_FLOW_MPS:g} m/s (water mains run at "
                            f"1-3 m/s), got {flow!r}")
    setpoint = _table("setpoint", _required("setpoint", raw))
    _known("setpoint", setpoint, _keys_in("setpoint"))
    initial = _table("initial", raw.get("initial", {}))
    _known("initial", initial, _keys_in("initial"))
    return Scenario(
        name=name,
        duration_s=duration,
        profile=_profile(_required("setpoint.profile", setpoint, "profile"), duration),
        description=_text("description", raw.get("description", "")),
        flow_velocity_mps=None if flow is None else _number("flow_velocity_mps", flow),
        initial=InitialState(**{k: _bounded(f"initial.{k}", v, INITIAL_BOUNDS[k]) for k, v in initial.items()}),
        sensors=_sensors(_table("sensors", raw.get("sensors", {}))),
        metric_options=_metric_options(_table("metrics", raw.get("metrics", {}))),
        checks=_checks(raw.get("checks", [])),
        faults=_faults(raw, duration),
        source=source,
        plant=_plant(_table("plant", raw.get("plant", {}))),
    )


# --- sections ----------------------------------------------------------------

def _faults(raw: dict[str, Any], duration: float) -> FaultPlan:
    try:
        return parse_faults(raw.get("faults", []), raw.get("actuators", {}), duration)
    except FaultSpecError as exc:
        raise ScenarioError(str(exc)) from None


def _plant(raw: dict[str, Any]) -> tuple[tuple[str, float], ...]:
    _known("plant", raw, _keys_in("plant"))
    out = []
    for k in PLANT_BOUNDS:  # in a fixed order: the same table gives the same Scenario
        if k not in raw:
            continue
        x = _number(f"plant.{k}", raw[k])
        hi = PLANT_BOUNDS[k][1]
        if not (0.0 <= x if k in _PLANT_ZERO_OK else 0.0 < x) or x > hi:
            low = ">= 0" if k in _PLANT_ZERO_OK else "> 0"
            raise ScenarioError(f"plant.{k}: must be {low} and at most {hi:g}, got {x!r}")
        out.append((k, x))
    return tuple(out)


def _profile(value: Any, duration: float) -> tuple[tuple[float, float], ...]:
    where = "setpoint.profile"
    if not isinstance(value, list) or not value:
        raise ScenarioError(f"{where}: must be a non-empty list of [t_s, v_mps] steps")
    if len(value) > MAX_STEPS:
        raise ScenarioError(f"{where}: {len(value)} steps, more than the {MAX_STEPS} control periods a run may take")
    steps = []
    for k, step in enumerate(value):
        at = f"{where}[{k}]"
        if not isinstance(step, list) or len(step) != 2:
            raise ScenarioError(f"{at}: must be a pair [t_s, v_mps], got {shown(step)}")
        t, v = _number(at, step[0]), _number(at, step[1])
        if k == 0 and t != 0.0:
            raise ScenarioError(f"{at}: the first step must be at t_s = 0, got {t!r}")
        if steps and t <= steps[-1][0]:
            raise ScenarioError(f"{at}: times must increase, got {t!r} after {steps[-1][0]!r}")
        if t >= duration:
            raise ScenarioError(f"{at}: t_s = {t!r} is not before duration_s = {duration!r}")
        steps.append((t, v))
    return tuple(steps)


def _sensors(raw: dict[str, Any]) -> SensorSettings:
    _known("sensors", raw, _keys_in("sensors"))
    imu = _table("sensors.imu", raw.get("imu", {}))
    _known("sensors.imu", imu, _keys_in("sensors.imu"))
    enc = _table("sensors.encoders", raw.get("encoders", {}))
    _known("sensors.encoders", enc, _keys_in("sensors.encoders"))
    noise = _numbers("sensors.imu.noise_std", imu.get("noise_std", [0.0] * 4), 4, MAX_SENSOR_ERROR)
    if min(noise) < 0:
        raise ScenarioError(f"sensors.imu.noise_std: must be >= 0, got {list(noise)!r}")
    enc_noise = _bounded("sensors.encoders.noise_std_radps", enc.get("noise_std_radps", 0.0), MAX_SENSOR_ERROR)
    if enc_noise < 0:
        raise ScenarioError(f"sensors.encoders.noise_std_radps: must be >= 0, got {enc_noise!r}")
    latency = "whole periods of delay; a second at 1 kHz"
    return SensorSettings(
        imu=ImuSettings(noise, _numbers("sensors.imu.bias", imu.get("bias", [0.0] * 4), 4, MAX_SENSOR_ERROR),
                        _int("sensors.imu.latency_periods", imu.get("latency_periods", 0), MAX_LATENCY_PERIODS,
                             latency)),
        encoders=EncoderSettings(
            _int("sensors.encoders.counts_per_rev", enc.get("counts_per_rev", 0), MAX_COUNTS_PER_REV,
                 "2**24, beyond any real encoder"),
            enc_noise,
            _bounded("sensors.encoders.bias_radps", enc.get("bias_radps", 0.0), MAX_SENSOR_ERROR),
            _int("sensors.encoders.latency_periods", enc.get("latency_periods", 0), MAX_LATENCY_PERIODS, latency)),
        seed=_int("sensors.seed", raw.get("seed", 0), MAX_SEED, "2**64 - 1"),
    )


def _metric_options(raw: dict[str, Any]) -> MetricOptions:
    _known("metrics", raw, _keys_in("metrics"))
    values = {k: _number(f"metrics.{k}", v) for k, v in raw.items()}
    for k, v in values.items():
        if v < 0 or (v == 0 and k != "after_s") or (k == "final_fraction" and v > 1):
            rule = "in (0, 1]" if k == "final_fraction" else ">= 0" if k == "after_s" else "> 0"
            raise ScenarioError(f"metrics.{k}: must be {rule}, got {v!r}")
    return MetricOptions(**values)


def _checks(value: Any) -> tuple[Check, ...]:
    if not isinstance(value, list):
        raise ScenarioError("checks: must be an array of tables [[checks]]")
    if len(value) > MAX_CHECKS:
        raise ScenarioError(f"checks: {len(value)} checks, at most {MAX_CHECKS}")
    out: list[Check] = []
    for k, raw in enumerate(value):
        at = f"checks[{k}]"
        c = _table(at, raw)
        _known(at, c, _keys_in("checks[]"))
        name = _text(f"{at}.name", _required(f"{at}.name", c, "name"), printable=True)
        if any(prev.name == name for prev in out):
            raise ScenarioError(f"{at}.name: duplicate check name {name!r}")
        metric = _str(f"{at}.metric", _required(f"{at}.metric", c, "metric"))
        if metric not in CHECK_METRICS:
            raise ScenarioError(f"{at}.metric: unknown metric {shown(metric)}{_suggest(metric, list(CHECK_METRICS))}")
        compare = _str(f"{at}.compare", _required(f"{at}.compare", c, "compare"))
        if compare not in COMPARISONS:
            raise ScenarioError(f"{at}.compare: must be one of {', '.join(COMPARISONS)}, got {shown(compare)}")
        th_raw = _required(f"{at}.threshold", c, "threshold")
        threshold: float | tuple[float, float]
        if compare == "between":
            threshold = _numbers(f"{at}.threshold", th_raw, 2)  # type: ignore[assignment]
            if threshold[0] > threshold[1]:
                raise ScenarioError(f"{at}.threshold: [low, high] needs low <= high, got {list(threshold)!r}")
        else:
            threshold = _number(f"{at}.threshold", th_raw)
        out.append(Check(name, metric, compare, threshold, _text(f"{at}.claim", c.get("claim", ""))))
    return tuple(out)


# --- value checks ------------------------------------------------------------

_table_checks = TableChecks(ScenarioError)
_known, _required, _table = _table_checks.known, _table_checks.required, _table_checks.table


def _str(where: str, value: Any) -> str:
    if not isinstance(value, str):
        raise ScenarioError(f"{where}: must be a string, got {shown(value)}")
    return value


def _name(value: Any) -> str:
    """The scenario's name: 1 to 64 printable characters (no NUL, newline or escape to garble a line)."""
    name = _str("name", value)
    if not name or len(name) > MAX_NAME_CHARS:
        raise ScenarioError(f"name: must be 1 to {MAX_NAME_CHARS} characters, got {len(name)}")
    if not name.isprintable():
        raise ScenarioError(f"name: must be printable characters, got {shown(name)}")
    return name


def _text(where: str, value: Any, printable: bool = False) -> str:
    text = _str(where, value)
    if len(text) > MAX_TEXT_CHARS:
        raise ScenarioError(f"{where}: must be at most {MAX_TEXT_CHARS} characters, got {len(text)}")
    if printable and not (text and text.isprintable()):
        raise ScenarioError(f"{where}: must be non-empty printable characters, got {shown(text)}")
    return text


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{where}: must be a number, got {shown(value)}")
    try:
        x = float(value)
    except OverflowError:  # an integer beyond the float range (10**400)
        x = math.inf
    if not math.isfinite(x):
        raise ScenarioError(f"{where}: must be finite, got {shown(value)}")
    return x


def _bounded(where: str, value: Any, limit: float) -> float:
    x = _number(where, value)
    if abs(x) > limit:
        raise ScenarioError(f"{where}: must be within +-{limit:g}, got {x!r}")
    return x


def _numbers(where: str, value: Any, n: int, limit: float = math.inf) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != n:
        raise ScenarioError(f"{where}: must be a list of {n} numbers, got {shown(value)}")
    return tuple(_bounded(where, v, limit) for v in value)


def _int(where: str, value: Any, limit: int, why: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(f"{where}: must be an integer, got {shown(value)}")
    if value < 0:
        raise ScenarioError(f"{where}: must be >= 0, got {shown(value)}")
    if value > limit:
        raise ScenarioError(f"{where}: must be at most {limit} ({why}), got {shown(value)}")
    return value
