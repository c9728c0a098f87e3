"""The sweep spec schema, SPEC.toml: what a sweep varies, over which scenario and design.

::

    name = "roa"                        # required: 1 to 64 printable characters
    description = "..."                 # optional, one line
    scenario = "paper-3"                # required: a built-in scenario or a .toml file (relative to the spec)
    engine = "batch"                    # optional: batch (default), float, sil, serial, can, pil

    [design]                            # optional: the built-in preset "paper" by default
    preset = "paper"                    # or config = "my.toml" (relative to the spec)
    discrete = false                    # K by dlqr at the control rate (pipebot design --discrete)

    [fixed]                             # optional: key paths set in every run
    "scenario.duration_s" = 1.0

    [checks]                            # optional: what each run is judged by; absent or use = []: no checks
    use = ["phi stabilized"]            # names of the scenario's [[checks]], or use = "all"
    [[checks.add]]                      # more checks, in the scenario's [[checks]] format
    name = "tilt settles in 1.5 s"
    metric = "phi_settle_s"
    compare = "<="
    threshold = 1.5

    [[grid]]                            # any number: their cartesian product
    key = "scenario.initial.phi_deg"    # scenario.<key path> or config.<section>.<key>
    linspace = [-40.0, 40.0, 41]        # start, stop, count; or values = [...]

    [monte_carlo]                       # optional: draws, each crossed with every grid point
    draws = 1000
    seed = 1                            # the draws' and each draw's sensor seed's source
    sensor_seed = "per-draw"            # or "base": every draw keeps the scenario's sensors.seed
    [[monte_carlo.param]]
    key = "scenario.plant.mass_kg"
    dist = "truncnormal"                # uniform (low, high), normal (mean, std), truncnormal (all four)
    mean = 2.23
    std = 0.0372
    low = 2.119
    high = 2.341
    why = "..."                         # optional: the tolerance's source

A key path names a scenario key (``scenario.initial.phi_deg``, ``scenario.plant.diameter_m``,
``scenario.sensors.imu.bias[2]``: one element of a list) or a design config key (``config.pipe.diameter_m``,
``config.control.rate_hz``): a ``config.*`` parameter makes one design per distinct value set
(hil/sweep/plan.py). ``[checks]`` chooses the checks each run is judged by: without it a run has
no checks (its ``outcome``, stabilized / saturated / failed, is judged anyway); the names in ``use`` and the
entries of ``add`` are checked against the scenario when the plan is made (hil/sweep/plan.py), by the
scenario's own validator. docs/sweep.md describes every key. The values themselves are checked by the
scenario's and the config's own validators, run by run; here every count and number is bounded. A bad spec
is one :class:`SpecError` line naming the key, in the words of :mod:`pipebot.common.validate`.
hil/sweep/spec_files.py finds and reads the files.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from pipebot.common.errors import UserError, shown
from pipebot.common.validate import Validator, span, suggest as _suggest
from pipebot.designer import config as _config
from pipebot.hil.contract.scenario_keys import KEY_DOCS as SCENARIO_KEY_DOCS, MAX_CHECKS, MAX_OVERRIDES
from pipebot.hil.contract.transports import ENGINES

DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std"), "truncnormal": ("mean", "std", "low", "high")}
SENSOR_SEEDS = ("per-draw", "base")
MAX_RUNS = 1_000_000
"""Runs one sweep may hold: 10^6 runs of paper-3 (2,000 steps) is a day of batched sil on two cores."""
MAX_POINTS = 100_000  # values of one grid parameter
MAX_PARAMS = 32       # grid and Monte Carlo parameters together
MAX_FILE_BYTES = 2**20
MAX_SEED = 2**64 - 1
MAX_ABS_VALUE = 1e9   # any number in a spec; each key's own bound is its validator's
SCENARIO_PREFIX, CONFIG_PREFIX = "scenario.", "config."
_INDEX = re.compile(r"^(.*)\[(\d{1,2})\]$")


class SpecError(UserError, ValueError):
    """A sweep spec is missing, unreadable or invalid; the message names the key."""


@dataclass(frozen=True)
class Grid:
    """One grid parameter: a key path and its values, in order."""

    key: str
    values: tuple[Any, ...]


@dataclass(frozen=True)
class Draw:
    """One Monte Carlo parameter: a key path, its distribution and that distribution's arguments."""

    key: str
    dist: str
    args: tuple[tuple[str, float], ...]
    why: str = ""

    def arg(self, name: str) -> float:
        return dict(self.args)[name]


@dataclass(frozen=True)
class MonteCarlo:
    """``draws`` draws of every :class:`Draw` from one seeded generator (hil/sweep/plan.py)."""

    draws: int
    seed: int
    params: tuple[Draw, ...]
    sensor_seed: str = "per-draw"


@dataclass(frozen=True)
class Checks:
    """The spec's ``[checks]``: the scenario's checks it uses (by name, or all) and the ones it adds.

    Attributes
    ----------
    use_all : bool
        ``use = "all"``: every check of the scenario.
    use : tuple of str
        The scenario's checks by name (empty with ``use_all``).
    add : tuple of dict
        ``[[checks.add]]`` entries as parsed, in the scenario's ``[[checks]]`` format (checked by the
        scenario's validator when the plan is made).
    """

    use_all: bool = False
    use: tuple[str, ...] = ()
    add: tuple[dict[str, Any], ...] = ()

    @property
    def none(self) -> bool:
        """No check chosen: the runs are judged by their outcome only."""
        return not self.use_all and not self.use and not self.add


@dataclass(frozen=True)
class Spec:
    """A validated sweep spec (see the module docstring for the file)."""

    name: str
    scenario: str
    description: str = ""
    engine: str = "batch"
    preset: str | None = "paper"
    config_path: str | None = None
    discrete: bool = False
    fixed: tuple[tuple[str, Any], ...] = ()
    grids: tuple[Grid, ...] = ()
    monte_carlo: MonteCarlo | None = None
    source: str = ""
    checks: Checks = Checks()

    @property
    def keys(self) -> list[str]:
        """The swept key paths: the grids', then the draws'."""
        return [g.key for g in self.grids] + [d.key for d in (self.monte_carlo.params if self.monte_carlo else ())]

    @property
    def n_runs(self) -> int:
        n = math.prod(len(g.values) for g in self.grids)
        return n * (self.monte_carlo.draws if self.monte_carlo else 1)


def validate(raw: dict[str, Any], source: str = "", folder: Path | None = None,
             builtin_scenarios: Sequence[str] = ()) -> Spec:
    """Check a parsed spec.

    Parameters
    ----------
    raw : dict
        The parsed TOML.
    source : str
        Where it came from, kept in :attr:`Spec.source`.
    folder : Path, optional
        The folder the spec's relative paths start from (default: the working folder); the paths are made
        absolute, so that a re-run command works from any folder.
    builtin_scenarios : sequence of str
        The built-in scenarios' names (hil/robot/scenario.py's ``builtin_names``): such a ``scenario`` is kept
        as a name, not made a path.

    Returns
    -------
    Spec

    Raises
    ------
    SpecError
        One line naming the first bad key.
    """
    _known("", raw, ("name", "description", "scenario", "engine", "design", "checks", "fixed", "grid", "monte_carlo"))
    name = _v.text("name", _required("name", raw), 64, min_chars=1, printable=True)
    scenario = _v.text("scenario", _required("scenario", raw), 4096)
    scenario = scenario if scenario in builtin_scenarios else _resolve(scenario, folder)
    engine = _v.one_of("engine", _v.text("engine", raw.get("engine", "batch"), 16), ENGINES)
    design = _table("design", raw.get("design", {}))
    _known("design", design, ("preset", "config", "discrete"))
    if "preset" in design and "config" in design:
        raise SpecError("design: give preset or config, not both")
    preset = None
    config_path = None
    if "config" in design:
        config_path = _resolve(_v.text("design.config", design["config"], 4096), folder)
    else:
        preset = _v.text("design.preset", design.get("preset", "paper"), 64)
        if preset not in _config.preset_names():
            raise SpecError(f"design.preset: {shown(preset)} is not a preset; choose one of "
                            f"{', '.join(_config.preset_names())}")
    discrete = _v.boolean("design.discrete", design.get("discrete", False))
    fixed_raw = _table("fixed", raw.get("fixed", {}))
    if len(fixed_raw) > MAX_OVERRIDES // 2:
        raise SpecError(f"fixed: {len(fixed_raw)} keys, at most {MAX_OVERRIDES // 2}")
    fixed = tuple((key_path(f"fixed.{k}", k), _value(f"fixed.{k}", v)) for k, v in fixed_raw.items())
    grids = _grids(raw.get("grid", []))
    mc = _monte_carlo(raw["monte_carlo"]) if "monte_carlo" in raw else None
    keys = [g.key for g in grids] + [d.key for d in (mc.params if mc else ())]
    if len(keys) > MAX_PARAMS:
        raise SpecError(f"grid, monte_carlo.param: {len(keys)} parameters, at most {MAX_PARAMS}")
    for k in keys:
        if keys.count(k) > 1:
            raise SpecError(f"{k}: swept twice (once in grid or monte_carlo.param)")
        if k in dict(fixed):
            raise SpecError(f"{k}: both fixed and swept")
    spec = Spec(name=name, scenario=scenario, description=_v.text("description", raw.get("description", ""), 2000),
                engine=engine, preset=preset, config_path=config_path, discrete=discrete, fixed=fixed,
                grids=grids, monte_carlo=mc, source=source, checks=_checks(raw.get("checks", {})))
    if spec.n_runs > MAX_RUNS:
        raise SpecError(f"grid, monte_carlo.draws: {spec.n_runs} runs, at most {MAX_RUNS}")
    return spec


# --- key paths -----------------------------------------------------------------

def key_path(where: str, value: Any) -> str:
    """A checked key path: ``scenario.<a scenario key>[index]`` or ``config.<section>.<key>``."""
    key = _v.text(where, value, 200)
    if key.startswith(CONFIG_PREFIX):
        parts = key[len(CONFIG_PREFIX):].split(".")
        if len(parts) != 2 or parts[0] not in _config.SCHEMA or parts[1] not in _config.SCHEMA[parts[0]]:
            known = [f"{CONFIG_PREFIX}{s}.{k}" for s, keys in _config.SCHEMA.items() for k in keys]
            raise SpecError(f"{where}: unknown key path {shown(key)}{_suggest(key, known)}")
        return key
    if key.startswith(SCENARIO_PREFIX):
        inner = key[len(SCENARIO_PREFIX):]
        m = _INDEX.match(inner)
        base = m.group(1) if m else inner
        known = {k.key: k for k in SCENARIO_KEY_DOCS if "[]" not in k.key and k.key not in ("name", "description")}
        if base not in known or (m and not known[base].kind.startswith("list of")):
            raise SpecError(f"{where}: unknown key path {shown(key)}"
                            f"{_suggest(key, [SCENARIO_PREFIX + k for k in known])}")
        return key
    raise SpecError(f"{where}: a key path starts with scenario. or config., got {shown(key)}")


# --- sections --------------------------------------------------------------------

def _grids(value: Any) -> tuple[Grid, ...]:
    if not isinstance(value, list):
        raise SpecError("grid: must be an array of tables [[grid]]")
    out = []
    for k, item in enumerate(value):
        at = f"grid[{k}]"
        g = _table(at, item)
        _known(at, g, ("key", "linspace", "values"))
        key = key_path(f"{at}.key", _required(f"{at}.key", g, "key"))
        if ("linspace" in g) == ("values" in g):
            raise SpecError(f"{at}: give linspace = [start, stop, count] or values = [...], one of them")
        if "linspace" in g:
            ls = g["linspace"]
            if not isinstance(ls, list) or len(ls) != 3:
                raise SpecError(f"{at}.linspace: must be [start, stop, count], got {shown(ls)}")
            start, stop = _number(f"{at}.linspace", ls[0]), _number(f"{at}.linspace", ls[1])
            n = ls[2]
            if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_POINTS:
                raise SpecError(f"{at}.linspace: count must be an integer from 1 to {MAX_POINTS}, got {shown(n)}")
            if n == 1 and start != stop:
                raise SpecError(f"{at}.linspace: a count of 1 needs start = stop, got {start!r} and {stop!r}")
            # numpy.linspace's formula, in Python floats: start + i * step, the last point exactly stop
            step = (stop - start) / (n - 1) if n > 1 else 0.0
            values = tuple(float(start + i * step) if i < n - 1 else stop for i in range(n))
        else:
            vs = g["values"]
            if not isinstance(vs, list) or not 1 <= len(vs) <= MAX_POINTS:
                raise SpecError(f"{at}.values: must be a list of 1 to {MAX_POINTS} values, got {shown(vs)}")
            values = tuple(_value(f"{at}.values", v) for v in vs)
        out.append(Grid(key, values))
    return tuple(out)


def _checks(value: Any) -> Checks:
    if isinstance(value, list):
        raise SpecError("checks: a sweep's checks are a table: [checks] use = [names of the scenario's checks] "
                        "(or \"all\"), and [[checks.add]] for checks of its own")
    c = _table("checks", value)
    _known("checks", c, ("use", "add"))
    use = c.get("use", [])
    if use == "all":
        use_all, names = True, ()
    elif isinstance(use, list) and len(use) <= MAX_CHECKS:
        use_all = False
        names = tuple(_v.text(f"checks.use[{k}]", n, 200, min_chars=1) for k, n in enumerate(use))
        for n in names:
            if names.count(n) > 1:
                raise SpecError(f"checks.use: {shown(n)} named twice")
    else:
        raise SpecError(f"checks.use: must be \"all\" or a list of at most {MAX_CHECKS} check names, got {shown(use)}")
    add = c.get("add", [])
    if not isinstance(add, list) or len(add) > MAX_CHECKS:
        raise SpecError(f"checks.add: must be an array of at most {MAX_CHECKS} tables [[checks.add]]")
    entries = tuple(dict(_table(f"checks.add[{k}]", a)) for k, a in enumerate(add))
    return Checks(use_all, names, entries)


def _monte_carlo(value: Any) -> MonteCarlo:
    mc = _table("monte_carlo", value)
    _known("monte_carlo", mc, ("draws", "seed", "sensor_seed", "param"))
    draws = _v.integer("monte_carlo.draws", _required("monte_carlo.draws", mc, "draws"), 1, MAX_RUNS)
    seed = _v.integer("monte_carlo.seed", mc.get("seed", 0), 0, MAX_SEED)
    sensor_seed = _v.one_of("monte_carlo.sensor_seed",
                            _v.text("monte_carlo.sensor_seed", mc.get("sensor_seed", "per-draw"), 16), SENSOR_SEEDS)
    items = mc.get("param", [])
    if not isinstance(items, list):
        raise SpecError("monte_carlo.param: must be an array of tables [[monte_carlo.param]]")
    params = []
    for k, item in enumerate(items):
        at = f"monte_carlo.param[{k}]"
        p = _table(at, item)
        dist = _v.one_of(f"{at}.dist", _v.text(f"{at}.dist", _required(f"{at}.dist", p, "dist"), 16), DISTRIBUTIONS)
        _known(at, p, ("key", "dist", "why", *DISTRIBUTIONS[dist]))
        key = key_path(f"{at}.key", _required(f"{at}.key", p, "key"))
        args = {a: _number(f"{at}.{a}", _required(f"{at}.{a}", p, a)) for a in DISTRIBUTIONS[dist]}
        if "std" in args and not args["std"] > 0:
            raise SpecError(f"{at}.std: must be > 0, got {args['std']!r}")
        if "low" in args and not args["low"] < args["high"]:
            raise SpecError(f"{at}.low: must be below high, got {args['low']!r} and {args['high']!r}")
        params.append(Draw(key, dist, tuple(args.items()), _v.text(f"{at}.why", p.get("why", ""), 2000)))
    if sensor_seed == "per-draw" and "scenario.sensors.seed" in [d.key for d in params]:
        raise SpecError("monte_carlo.sensor_seed: \"per-draw\" sets scenario.sensors.seed, which a param draws too")
    return MonteCarlo(draws, seed, tuple(params), sensor_seed)


# --- value checks ------------------------------------------------------------------

def _resolve(text: str, folder: Path | None) -> str:
    """A path relative to the spec's folder, absolute (a re-run command works from any folder)."""
    p = Path(text)
    return str(p if p.is_absolute() or folder is None else (folder / p).resolve())


_v = Validator(SpecError)
_known, _required, _table = _v.known, _v.required, _v.table


def _number(where: str, value: Any) -> float:
    return _v.number(where, value, -MAX_ABS_VALUE, MAX_ABS_VALUE)


def _value(where: str, value: Any) -> Any:
    """A value to set: a bounded number (an int stays an int: seeds, counts), a short string, or a list of them."""
    if isinstance(value, bool):
        return value
    if isinstance(value, int):
        if not 0 <= value <= MAX_SEED and abs(value) > MAX_ABS_VALUE:
            raise SpecError(f"{where}: must be {span(-MAX_ABS_VALUE, MAX_ABS_VALUE)} (or a seed, "
                            f"{span(0, MAX_SEED, integer=True)}), got {shown(value)}")
        return value
    if isinstance(value, float):
        return _number(where, value)
    if isinstance(value, str):
        return _v.text(where, value, 200)
    if isinstance(value, list) and len(value) <= 16:
        return [_value(where, v) for v in value]
    raise SpecError(f"{where}: must be a number, a string or a list of at most 16, got {shown(value)}")
