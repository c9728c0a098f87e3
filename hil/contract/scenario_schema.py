"""The scenario schema: what the simulated robot does, what it must achieve, and the check of a file.

A scenario is a TOML file (the built-in ones are ``hil/robot/scenarios/*.toml``;
``pipebot`` finds them by name: hil/robot/scenario.py loads them)::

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
    [sensors.imu]                     # hil.contract.sensor_settings.ImuSettings
    noise_std = [0.0, 0.0, 0.0, 0.0]  # [phi rad, phidot rad/s, psi rad, psidot rad/s]
    bias = [0.0, 0.0, 0.0, 0.0]
    latency_periods = 0
    [sensors.encoders]                # hil.contract.sensor_settings.EncoderSettings
    counts_per_rev = 0                # 0: ideal, the speed of eq. (16)
    noise_std_radps = 0.0
    bias_radps = 0.0
    latency_periods = 0

    [plant]                           # optional: the true robot, where it differs from the design's
    mass_kg = 2.5                     # also Iyy_kgm2, Izz_kgm2, arm_length_m, wheel_radius_m, diameter_m,
                                      # water_density_kgpm3, drag_coefficient, frontal_area_m2 (PLANT_BOUNDS)

    [metrics]                         # optional: hil.contract.checks.MetricOptions
    v_band_pct = 2.0                  # velocity band, % of the step
    angle_tol_deg = 0.5               # angle settling tolerance
    after_s = 1.0                     # start of *_max_after_deg
    torque_band_Nm = 0.03             # torque convergence band (30 N*mm)
    final_fraction = 0.2              # "final part" of the run for means

    [[checks]]                        # any number
    name = "velocity reaches V_d"
    metric = "v_settle_s"             # a key of hil.contract.checks.CHECK_METRICS
    compare = "<"                     # <, <=, >, >=, or between ([low, high])
    threshold = 0.5
    claim = "Section 5: ... in less than 0.5 seconds"
    known = "docs/errata.md E9"       # optional: known not to hold, and why (non-empty text, ideally an
                                      # errata entry): KNOWN while it fails, XPASS (fails the run) once it holds

    [actuators]                       # optional: hil.contract.fault_schema
    hold_periods = 2                  # a missed answer: last command kept N periods, then zero
    [[faults]]                        # any number: hil.contract.fault_schema (kinds, keys, bounds)
    kind = "silent"
    sensor = "imu"
    start_s = 0.5
    end_s = 0.6

``[plant]`` changes only the simulated robot: the firmware keeps the gains of the design it was built from,
so a sweep can ask how one fixed K copes with a heavier robot or another pipe (:meth:`Scenario.params`; the
arm must still reach the wall, ``RobotParams.from_config``'s rule, else one line naming ``plant.diameter_m``).
hil/robot/scenario.py's ``load`` takes ``overrides`` (``{"initial.phi_deg": 12.5}``: ``pipebot hil --set``),
applied to the parsed TOML before it is validated here, so an override is checked like the file.

The metrics are defined precisely in :mod:`pipebot.hil.results.metrics`. The built-in
``paper-1`` to ``paper-3`` are Table 4's iterations with Section 5's claims
as checks: the velocity within 2 % of V_d for good in under 0.5 s
(``v_settle_s``), ``|phi|`` and ``|psi|`` below 0.5 deg for good within 1 s
(``*_settle_s``) and, for iteration 3 (Fig. 4d), the first torque command
within 10 % of 12 N*m, every torque within +-30 N*mm of its final mean from
0.02 s on, that final mean within 30 N*mm of zero, and the fluctuation after
convergence within +-30 N*mm of its mean.

A bad file raises :class:`ScenarioError`: one line, naming the key. Every value that sizes memory or time
is bounded (the ``MAX_*`` constants of :mod:`pipebot.hil.contract.scenario_keys` and :mod:`pipebot.hil.contract.sensor_settings`;
tests/hostile/scenarios holds a file beyond each bound; the words are :mod:`pipebot.common.validate`'s), and the
file itself is at most 16 MiB of UTF-8. The name is shown as written; the run
folder made from it goes through :func:`pipebot.hil.results.run_folder.safe_slug`.
"""
from __future__ import annotations

import bisect
import functools
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from pipebot.common.errors import UserError, shown
from pipebot.common.validate import Validator, suggest
from pipebot.designer.config import MAX_FLOW_MPS
from pipebot.designer.model import RobotParams
from pipebot.hil.contract.checks import CHECK_METRICS, COMPARISONS, Check, MetricOptions
from pipebot.hil.contract.fault_schema import FaultPlan, FaultSpecError, parse as parse_faults
from pipebot.hil.contract.scenario_keys import (INITIAL_BOUNDS, MAX_CHECKS, MAX_DURATION_S, MAX_NAME_CHARS, MAX_STEPS,
                                                MAX_SEED, MAX_TEXT_CHARS, MIN_STEPS, PLANT_BOUNDS, PLANT_ZERO_OK,
                                                keys_in)
from pipebot.hil.contract.sensor_settings import (MAX_COUNTS_PER_REV, MAX_LATENCY_PERIODS, MAX_SENSOR_ERROR,
                                                  EncoderSettings, ImuSettings, SensorSettings)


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
    faults: FaultPlan = field(default_factory=FaultPlan)  # [[faults]] and [actuators]: fault_schema.py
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


_v = Validator(ScenarioError)


def validate(raw: dict[str, Any], source: str = "") -> Scenario:
    """Check a parsed scenario.

    Parameters
    ----------
    raw : dict
        The parsed TOML (overrides already set in it).
    source : str
        Where it came from, kept in :attr:`Scenario.source`.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        One line naming the first bad key.
    """
    _v.known("", raw, [*keys_in(""), "faults", "actuators"])
    name = _v.text("name", _v.required("name", raw), MAX_NAME_CHARS, min_chars=1, printable=True)
    duration = _v.number("duration_s", _v.required("duration_s", raw), 0.0, MAX_DURATION_S, low_open=True,
                         unit="s", why="10 minutes")
    flow = raw.get("flow_velocity_mps")
    if flow is not None:
        flow = _v.number("flow_velocity_mps", flow, -MAX_FLOW_MPS, MAX_FLOW_MPS, unit="m/s",
                         why="water mains run at 1-3 m/s")
    setpoint = _v.table("setpoint", _v.required("setpoint", raw))
    _v.known("setpoint", setpoint, keys_in("setpoint"))
    initial = _v.table("initial", raw.get("initial", {}))
    _v.known("initial", initial, keys_in("initial"))
    return Scenario(
        name=name,
        duration_s=duration,
        profile=_profile(_v.required("setpoint.profile", setpoint, "profile"), duration),
        description=_v.text("description", raw.get("description", ""), MAX_TEXT_CHARS),
        flow_velocity_mps=flow,
        initial=InitialState(**{k: _v.number(f"initial.{k}", v, -INITIAL_BOUNDS[k], INITIAL_BOUNDS[k])
                                for k, v in initial.items()}),
        sensors=_sensors(_v.table("sensors", raw.get("sensors", {}))),
        metric_options=_metric_options(_v.table("metrics", raw.get("metrics", {}))),
        checks=_checks(raw.get("checks", [])),
        faults=_faults(raw, duration),
        source=source,
        plant=_plant(_v.table("plant", raw.get("plant", {}))),
    )


# --- sections ----------------------------------------------------------------

def _faults(raw: dict[str, Any], duration: float) -> FaultPlan:
    try:
        return parse_faults(raw.get("faults", []), raw.get("actuators", {}), duration)
    except FaultSpecError as exc:
        raise ScenarioError(str(exc)) from None


def _plant(raw: dict[str, Any]) -> tuple[tuple[str, float], ...]:
    _v.known("plant", raw, keys_in("plant"))
    # in a fixed order: the same table gives the same Scenario
    return tuple((k, _v.number(f"plant.{k}", raw[k], 0.0, hi, low_open=k not in PLANT_ZERO_OK))
                 for k, (_, hi, _) in PLANT_BOUNDS.items() if k in raw)


def _profile(value: Any, duration: float) -> tuple[tuple[float, float], ...]:
    where = "setpoint.profile"
    if not isinstance(value, list) or not value:
        raise ScenarioError(f"{where}: must be a non-empty list of [t_s, v_mps] steps")
    if len(value) > MAX_STEPS:
        raise ScenarioError(f"{where}: {len(value)} steps, more than the {MAX_STEPS} control periods a run may take")
    steps: list[tuple[float, float]] = []
    for k, step in enumerate(value):
        at = f"{where}[{k}]"
        if not isinstance(step, list) or len(step) != 2:
            raise ScenarioError(f"{at}: must be a pair [t_s, v_mps], got {shown(step)}")
        t, v = _v.number(at, step[0]), _v.number(at, step[1])
        if k == 0 and t != 0.0:
            raise ScenarioError(f"{at}: the first step must be at t_s = 0, got {t!r}")
        if steps and t <= steps[-1][0]:
            raise ScenarioError(f"{at}: times must increase, got {t!r} after {steps[-1][0]!r}")
        if t >= duration:
            raise ScenarioError(f"{at}: t_s = {t!r} is not before duration_s = {duration!r}")
        steps.append((t, v))
    return tuple(steps)


def _sensors(raw: dict[str, Any]) -> SensorSettings:
    _v.known("sensors", raw, keys_in("sensors"))
    imu = _v.table("sensors.imu", raw.get("imu", {}))
    _v.known("sensors.imu", imu, keys_in("sensors.imu"))
    enc = _v.table("sensors.encoders", raw.get("encoders", {}))
    _v.known("sensors.encoders", enc, keys_in("sensors.encoders"))
    err = MAX_SENSOR_ERROR
    latency = "whole periods of delay; a second at 1 kHz"
    return SensorSettings(
        imu=ImuSettings(
            _v.numbers("sensors.imu.noise_std", imu.get("noise_std", [0.0] * 4), 4, 0.0, err),  # type: ignore[arg-type]
            _v.numbers("sensors.imu.bias", imu.get("bias", [0.0] * 4), 4, -err, err),  # type: ignore[arg-type]
            _v.integer("sensors.imu.latency_periods", imu.get("latency_periods", 0), 0, MAX_LATENCY_PERIODS,
                       why=latency)),
        encoders=EncoderSettings(
            _v.integer("sensors.encoders.counts_per_rev", enc.get("counts_per_rev", 0), 0, MAX_COUNTS_PER_REV,
                       why="2**24, beyond any real encoder"),
            _v.number("sensors.encoders.noise_std_radps", enc.get("noise_std_radps", 0.0), 0.0, err),
            _v.number("sensors.encoders.bias_radps", enc.get("bias_radps", 0.0), -err, err),
            _v.integer("sensors.encoders.latency_periods", enc.get("latency_periods", 0), 0, MAX_LATENCY_PERIODS,
                       why=latency)),
        seed=_v.integer("sensors.seed", raw.get("seed", 0), 0, MAX_SEED, why="2**64 - 1"),
    )


def _metric_options(raw: dict[str, Any]) -> MetricOptions:
    _v.known("metrics", raw, keys_in("metrics"))
    # every tolerance > 0, but after_s (a start time) >= 0; final_fraction is a part of the run: at most 1
    return MetricOptions(**{k: _v.number(f"metrics.{k}", v, 0.0, 1.0 if k == "final_fraction" else None,
                                         low_open=k != "after_s") for k, v in raw.items()})


def _checks(value: Any) -> tuple[Check, ...]:
    if not isinstance(value, list):
        raise ScenarioError("checks: must be an array of tables [[checks]]")
    if len(value) > MAX_CHECKS:
        raise ScenarioError(f"checks: {len(value)} checks, at most {MAX_CHECKS}")
    out: list[Check] = []
    for k, raw in enumerate(value):
        at = f"checks[{k}]"
        c = _v.table(at, raw)
        _v.known(at, c, keys_in("checks[]"))
        name = _v.text(f"{at}.name", _v.required(f"{at}.name", c, "name"), MAX_TEXT_CHARS, min_chars=1,
                       printable=True)
        if any(prev.name == name for prev in out):
            raise ScenarioError(f"{at}.name: duplicate check name {shown(name)}")
        metric = _v.string(f"{at}.metric", _v.required(f"{at}.metric", c, "metric"))
        if metric not in CHECK_METRICS:
            raise ScenarioError(f"{at}.metric: unknown metric {shown(metric)}{suggest(metric, list(CHECK_METRICS))}")
        compare = _v.one_of(f"{at}.compare", _v.string(f"{at}.compare", _v.required(f"{at}.compare", c, "compare")),
                            COMPARISONS)
        th_raw = _v.required(f"{at}.threshold", c, "threshold")
        threshold: float | tuple[float, float]
        if compare == "between":
            low, high = _v.numbers(f"{at}.threshold", th_raw, 2)
            if low > high:
                raise ScenarioError(f"{at}.threshold: [low, high] needs low <= high, got {[low, high]!r}")
            threshold = (low, high)
        else:
            threshold = _v.number(f"{at}.threshold", th_raw)
        out.append(Check(name, metric, compare, threshold, _v.text(f"{at}.claim", c.get("claim", ""), MAX_TEXT_CHARS),
                         _known(f"{at}.known", c)))
    return tuple(out)


def _known(at: str, c: dict[str, Any]) -> str:
    """``known``: why the check is known not to hold (non-empty printable text, ideally an errata entry)."""
    if "known" not in c:
        return ""
    text = _v.text(at, c["known"], MAX_TEXT_CHARS, printable=True)
    if not text.strip():
        raise ScenarioError(f"{at}: give the reason the check is known not to hold (e.g. \"docs/errata.md E9\"), "
                            "or remove the key")
    return text.strip()
