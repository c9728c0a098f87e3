"""The runs of a sweep: grid points x Monte Carlo draws, each with its exact overrides, seed and design.

A run is its scenario overrides (key path -> value, applied to the base scenario's TOML before validation,
as ``pipebot hil --set`` applies them) and the design it runs against. A ``config.*`` parameter changes the
design: one design per distinct set of config values, made once and written to
``DIR/designs/<hash8>/design.json`` (the firmware engines build it once there too: engines.py).

Everything here is deterministic: the same spec gives the same runs, values and seeds, on any machine.
"""
from __future__ import annotations

import itertools
import shlex
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipebot.designer import config as _config
from pipebot.designer.design_file import canonical_json
from pipebot.common.errors import ConfigError, UserError
from pipebot.common.tomlfile import read_text
from pipebot.common.fileio import write_atomic
from pipebot.common.validate import suggest
from pipebot.hil.robot import scenario as _scenario
from pipebot.hil.contract.sweep_schema import CONFIG_PREFIX, SCENARIO_PREFIX, MonteCarlo, Spec, SpecError

SEED_KEY = "sensors.seed"


@dataclass(frozen=True)
class Run:
    """One run of a sweep.

    Attributes
    ----------
    index : int
        Its place in the plan (grid points in the spec's order, the first slowest; draws innermost).
    run_id : str
        ``r`` and the index, zero-padded.
    values : tuple of (key path, value)
        The swept values (``scenario.*`` and ``config.*`` key paths, as the spec names them).
    overrides : tuple of (scenario key, value)
        Everything set in the base scenario: the spec's fixed keys, the swept ones, the draw's sensor seed.
    design : str
        The first 8 hex digits of its design's hash (``DIR/designs/<design>/``).
    seed : int
        The sensors' seed the run uses (``sensors.seed``: overridden, or the base scenario's).
    """

    index: int
    run_id: str
    values: tuple[tuple[str, Any], ...]
    overrides: tuple[tuple[str, Any], ...]
    design: str
    seed: int


@dataclass
class DesignEntry:
    """A design the sweep made: its config values, its design.json and where it is."""

    hash8: str
    doc: dict[str, Any]
    config_values: tuple[tuple[str, Any], ...]
    folder: Path
    design: Any = None
    """The :class:`pipebot.designer.design.Design` (its exact K, for the float engine)."""

    @property
    def path(self) -> Path:
        return self.folder / "design.json"


@dataclass
class Plan:
    """Every run of a sweep and the designs they use."""

    spec: Spec
    scenario_text: str
    scenario_source: str
    runs: list[Run]
    designs: dict[str, DesignEntry] = field(default_factory=dict)
    checks: tuple[dict[str, Any], ...] = ()
    """The checks every run is judged by (the spec's ``[checks]``), as ``[[checks]]`` tables of the scenario."""

    @property
    def check_names(self) -> list[str]:
        """The chosen checks' names, in order (empty: no checks, the outcome is the verdict)."""
        return [str(c["name"]) for c in self.checks]


def draw_values(mc: MonteCarlo) -> tuple[list[list[float]], list[int]]:
    """The Monte Carlo values (one list per param, ``draws`` long) and one sensor seed per draw.

    One ``numpy.random.default_rng(seed)`` draws every param in the spec's order; the sensor seeds come from
    ``SeedSequence([seed, 1])``, apart from the values, so adding a param does not change the seeds.
    """
    rng = np.random.default_rng(mc.seed)
    out = []
    for d in mc.params:
        if d.dist == "uniform":
            x = rng.uniform(d.arg("low"), d.arg("high"), mc.draws)
        elif d.dist == "normal":
            x = rng.normal(d.arg("mean"), d.arg("std"), mc.draws)
        else:  # truncnormal: scipy's, bounds in standard deviations from the mean
            from scipy.stats import truncnorm

            m, s = d.arg("mean"), d.arg("std")
            x = truncnorm.rvs((d.arg("low") - m) / s, (d.arg("high") - m) / s, loc=m, scale=s, size=mc.draws,
                              random_state=rng)
        out.append([float(v) for v in x])
    seeds = np.random.SeedSequence([mc.seed, 1]).generate_state(mc.draws, dtype=np.uint64)
    return out, [int(s) for s in seeds]


def base_config_raw(spec: Spec) -> tuple[dict[str, Any], str]:
    """The spec's design config as parsed TOML, and its source name."""
    if spec.config_path is not None:
        text = read_text(spec.config_path, "config file", ConfigError, _config.MAX_FILE_BYTES)
        source = spec.config_path
    else:
        text, source = _config.preset_text(spec.preset or "paper"), f"preset {spec.preset or 'paper'}"
    try:
        return tomllib.loads(text), source
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{source}: not valid TOML: {' '.join(str(exc).split())}") from None


def make_plan(spec: Spec, out_dir: Path | None = None) -> Plan:
    """The runs of ``spec``; with ``out_dir``, each distinct design is made and written under ``out_dir/designs``.

    Every run's scenario is validated here, before anything runs, so a bad value is one line naming the
    run and the key (the scenario's or the config's validator, and the arm's reach of ``[plant]``).

    Raises
    ------
    UserError
        A value a validator refuses, a design that cannot be made (an unstable sampled loop ...).
    """
    text, source = _scenario.source_text(spec.scenario)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _scenario.ScenarioError(f"{source}: not valid TOML: {' '.join(str(exc).split())}") from None
    checks = chosen_checks(spec, raw, source)
    raw = {**raw, "checks": [dict(c) for c in checks]}
    base_seed = _scenario.validate(raw, source).sensors.seed
    grid_points = list(itertools.product(*[[(g.key, v) for v in g.values] for g in spec.grids]))
    mc = spec.monte_carlo
    if mc is not None:
        drawn, draw_seeds = draw_values(mc)
    width = max(4, len(str(spec.n_runs - 1)))
    runs: list[Run] = []
    cfg_raw, cfg_source = base_config_raw(spec)
    designs: dict[tuple, DesignEntry] = {}
    by_hash: dict[str, DesignEntry] = {}
    for point in grid_points:
        for j in range(mc.draws if mc else 1):
            values = list(point)
            seed_override: list[tuple[str, Any]] = []
            if mc is not None:
                values += [(d.key, drawn[i][j]) for i, d in enumerate(mc.params)]
                if mc.sensor_seed == "per-draw":
                    seed_override = [(SEED_KEY, draw_seeds[j])]
            every = list(spec.fixed) + values
            overrides = tuple([(k[len(SCENARIO_PREFIX):], v) for k, v in every if k.startswith(SCENARIO_PREFIX)]
                              + seed_override)
            cfg_values = tuple((k, v) for k, v in every if k.startswith(CONFIG_PREFIX))
            index = len(runs)
            run_id = f"r{index:0{width}d}"
            where = f"run {run_id} ({', '.join(_scenario.format_assignment(k, v) for k, v in values) or 'base'})"
            entry = designs.get(cfg_values)
            if entry is None:
                entry = _design(spec, cfg_raw, cfg_source, cfg_values, where, out_dir)
                entry = by_hash.setdefault(entry.hash8, entry)  # two value sets may give one design
                designs[cfg_values] = entry
            seed = dict(overrides).get(SEED_KEY, base_seed)
            run = Run(index, run_id, tuple(values), overrides, entry.hash8, int(seed))
            _check_run(run, raw, source, entry, where)
            runs.append(run)
    return Plan(spec, text, source, runs, by_hash, checks)


def chosen_checks(spec: Spec, raw: dict[str, Any], source: str) -> tuple[dict[str, Any], ...]:
    """The ``[[checks]]`` tables the runs are judged by: the scenario's that ``[checks] use`` names, then ``add``.

    Raises
    ------
    SpecError
        A name the scenario has no check of, or an added check its validator refuses (one line).
    """
    own = [c for c in raw.get("checks", []) if isinstance(c, dict)]
    names = [str(c.get("name")) for c in own]
    if spec.checks.use_all:
        picked = list(own)
    else:
        picked = []
        for name in spec.checks.use:
            if name not in names:
                raise SpecError(f"checks.use: {source} has no check {name!r}{suggest(name, names)}; its checks: "
                                f"{', '.join(repr(n) for n in names) or 'none'}")
            picked.append(own[names.index(name)])
    out = tuple(picked) + spec.checks.add
    # the scenario's own validator: metrics known, thresholds well formed (the added ones, named as the spec
    # names them), then the names unique over the chosen and the added
    for which, checks in (("add", spec.checks.add), ("", out)):
        try:
            _scenario.validate({**raw, "checks": [dict(c) for c in checks]}, source)
        except _scenario.ScenarioError as exc:
            text = str(exc).replace("checks[", "checks.add[", 1) if which else f"checks.use and checks.add: {exc}"
            raise SpecError(f"{text} (the sweep's [checks], over {source})") from None
    return out


def _design(spec: Spec, cfg_raw: dict[str, Any], cfg_source: str, cfg_values: tuple[tuple[str, Any], ...],
            where: str, out_dir: Path | None) -> DesignEntry:
    from pipebot.designer.design import make_design

    raw = {s: dict(v) if isinstance(v, dict) else v for s, v in cfg_raw.items()}
    for key, value in cfg_values:
        section, name = key[len(CONFIG_PREFIX):].split(".")
        raw.setdefault(section, {})[name] = value
    try:
        design = make_design(_config.validate(raw, cfg_source), discrete=spec.discrete)
    except UserError as exc:
        raise UserError(f"{where}: {exc}") from None
    hash8 = design.hash[:8]
    folder = (out_dir / "designs" / hash8) if out_dir is not None else Path("designs") / hash8
    if out_dir is not None:
        folder.mkdir(parents=True, exist_ok=True)
        write_atomic(folder / "design.json", canonical_json(design.doc))
    return DesignEntry(hash8, design.doc, cfg_values, folder, design)


def _check_run(run: Run, raw: dict[str, Any], source: str, entry: DesignEntry, where: str) -> None:
    try:
        sc = _scenario.validate(_scenario.with_overrides(raw, dict(run.overrides)), source)
        sc.periods(1.0 / float(entry.doc["sampled"]["rate_hz"]))
        sc.params(entry.design.params if entry.design is not None else _params(entry.doc))
    except _scenario.ScenarioError as exc:
        raise SpecError(f"{where}: {exc}") from None


def _params(doc: dict[str, Any]):
    from pipebot.hil.robot.plant import params_from_design

    return params_from_design(doc)


def scenario_of(plan: Plan, run: Run) -> _scenario.Scenario:
    """The validated scenario of one run, with the sweep's checks in place of the scenario's."""
    raw = {**tomllib.loads(plan.scenario_text), "checks": [dict(c) for c in plan.checks]}
    return _scenario.validate(_scenario.with_overrides(raw, dict(run.overrides)), plan.scenario_source)


def rerun_command(plan: Plan, run: Run, transport: str = "sil") -> str:
    """``pipebot hil`` of this run alone, with its exact overrides and seed, against its design."""
    entry = plan.designs[run.design]
    args = ["pipebot", "hil", "--scenario", plan.spec.scenario, "--transport", transport]
    for k, v in run.overrides:
        args += ["--set", _scenario.format_assignment(k, v)]
    if not any(k == SEED_KEY for k, _ in run.overrides):
        args += ["--set", _scenario.format_assignment(SEED_KEY, run.seed)]
    args += ["--design", str(entry.path), "--build-dir", str(entry.folder / "build"), "--plots", "none"]
    return shlex.join(args)
