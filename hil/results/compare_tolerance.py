"""The tolerances of ``pipebot compare``: Simulink Test's baseline criteria, per signal and per metric.

A sample of signal ``s`` passes when ``|a - b| <= max(abs, rel * |b|)``, ``b`` being the baseline (the second
folder): the criteria of Simulink Test's baseline comparison (absolute and relative tolerance, the larger of
the two wins). With a time tolerance ``time`` (seconds) a sample of ``a`` passes when it lies within that value
tolerance of the baseline anywhere in ``[t - time, t + time]`` (Simulink's tube around the baseline).

The defaults are **exact** (``abs = rel = time = 0``) for every signal and metric, frames compared, checks
compared: a lockstep run is bit-for-bit repeatable, and its torques (hence its whole trajectory) are the same on
every transport (docs/reproduction.md), so anything else is a difference worth a look. A realtime run is not
repeatable: compare realtime runs with a tolerance file.

The file (``--tol FILE``), every table and key optional::

    [signals]            # the default of every signal
    abs = 0.0
    rel = 0.0
    time = 0.0           # seconds
    [signals.phi_rad]    # one signal, by its trajectories.csv column
    abs = 1e-6
    rel = 1e-3
    [metrics]            # the default of every metric
    rel = 1e-6
    [metrics.v_settle_s] # one metric, by its metrics.json name
    abs = 0.001
    [frames]
    compare = false      # do not compare can.log
    [checks]
    compare = false      # do not compare the checks' verdicts

It is checked with the project's one validator (common/validate.py): an unknown key, a negative or non-finite
tolerance is one line naming the key.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from pipebot.common.errors import UserError
from pipebot.common.tomlfile import parse_validated, read_text
from pipebot.common.validate import Validator
from pipebot.hil.contract.checks import FAULT_METRICS, METRICS
from pipebot.hil.results.recorder import NUMERIC_COLUMNS

MAX_TOL_BYTES = 1 << 20
"""A tolerance file is a few lines: anything over 1 MiB is refused before it is read."""
MAX_TIME_TOL_S = 60.0
"""The largest time tolerance: a tube wider than a minute says nothing about a trajectory."""
SWEEP_NUMBERS = ("peak_torque_Nm", "saturation_s", "sat_steps", "headroom_bits", "steps")
"""The numeric columns of a sweep's results besides ``metric.*`` (hil/sweep/results.py's LEAD), compared as metrics."""
TOL_KEYS = ("abs", "rel")
SIGNAL_KEYS = (*TOL_KEYS, "time")


class ToleranceError(UserError, ValueError):
    """A tolerance file (or ``tol=`` mapping) that is not as this module's docstring says."""


_v = Validator(ToleranceError)


@dataclass(frozen=True)
class Tol:
    """One criterion: ``|a - b| <= max(abs, rel * |b|)``, and for a signal a time tolerance in seconds."""

    abs: float = 0.0
    rel: float = 0.0
    time: float = 0.0

    def text(self) -> str:
        """``exact``, or ``abs 1e-06, rel 0.001`` (and ``time 0.002 s``)."""
        parts = [f"{k} {getattr(self, k):g}" for k in TOL_KEYS if getattr(self, k)]
        if self.time:
            parts.append(f"time {self.time:g} s")
        return ", ".join(parts) or "exact"


@dataclass(frozen=True)
class Tolerances:
    """Every criterion of one comparison (the defaults: exact, frames and checks compared)."""

    signal_default: Tol = Tol()
    signals: Mapping[str, Tol] = field(default_factory=dict)
    metric_default: Tol = Tol()
    metrics: Mapping[str, Tol] = field(default_factory=dict)
    frames: bool = True
    checks: bool = True
    source: str = "defaults (exact)"

    def signal(self, name: str) -> Tol:
        """The criterion of trajectories.csv column ``name``."""
        return self.signals.get(name, self.signal_default)

    def metric(self, name: str) -> Tol:
        """The criterion of metric ``name`` (``metric.`` of a sweep column left off)."""
        return self.metrics.get(name.removeprefix("metric."), self.metric_default)

    def to_dict(self) -> dict[str, Any]:
        """The criteria as compare.json states them."""
        def d(t: Tol, keys=SIGNAL_KEYS) -> dict[str, float]:
            return {k: getattr(t, k) for k in keys}
        return {"source": self.source, "signals": {"default": d(self.signal_default),
                                                   **{k: d(t) for k, t in self.signals.items()}},
                "metrics": {"default": d(self.metric_default, TOL_KEYS),
                            **{k: d(t, TOL_KEYS) for k, t in self.metrics.items()}},
                "frames": {"compare": self.frames}, "checks": {"compare": self.checks}}


METRIC_NAMES = (*METRICS, *FAULT_METRICS, *SWEEP_NUMBERS)
"""What ``[metrics.<name>]`` may name."""


def _tol(where: str, table: Any, keys: tuple[str, ...], base: Tol, names: tuple[str, ...] = ()) -> Tol:
    """A :class:`Tol` from ``table``'s ``keys``, the others from ``base``; sub-tables (``names``) are skipped."""
    t = _v.table(where, table)
    _v.known(where, t, (*keys, *names))
    values = {k: _v.number(f"{where}.{k}", t[k], 0.0, MAX_TIME_TOL_S if k == "time" else None,
                           unit="s" if k == "time" else "")
              for k in keys if k in t}
    return Tol(**{k: values.get(k, getattr(base, k)) for k in SIGNAL_KEYS})


def validate(raw: Mapping[str, Any], source: str = "tol") -> Tolerances:
    """The :class:`Tolerances` of a parsed tolerance file.

    Parameters
    ----------
    raw : mapping
        The TOML document (or the same structure as a dict: the plug-in's ``tol=``).
    source : str
        What to call it in :attr:`Tolerances.source`.

    Raises
    ------
    ToleranceError
        One line naming the key: unknown (with the closest known one), not a table, not a number, negative,
        not finite, a time tolerance beyond :data:`MAX_TIME_TOL_S`.
    """
    doc = _v.table("tol", raw)
    _v.known("", doc, ("signals", "metrics", "frames", "checks"))
    sig = _v.table("signals", doc.get("signals", {}))
    signal_default = _tol("signals", sig, SIGNAL_KEYS, Tol(), NUMERIC_COLUMNS)
    signals = {name: _tol(f"signals.{name}", sig[name], SIGNAL_KEYS, signal_default)
               for name in NUMERIC_COLUMNS if name in sig}
    met = _v.table("metrics", doc.get("metrics", {}))
    metric_default = _tol("metrics", met, TOL_KEYS, Tol(), METRIC_NAMES)
    metrics = {name: _tol(f"metrics.{name}", met[name], TOL_KEYS, metric_default)
               for name in METRIC_NAMES if name in met}
    flags = {}
    for part in ("frames", "checks"):
        t = _v.table(part, doc.get(part, {}))
        _v.known(part, t, ("compare",))
        flags[part] = _v.boolean(f"{part}.compare", t.get("compare", True))
    return Tolerances(signal_default, signals, metric_default, metrics, flags["frames"], flags["checks"], source)


def load(path: str | Path) -> Tolerances:
    """The tolerances of the TOML file ``path``; every problem is one :class:`ToleranceError` line naming it."""
    text = read_text(path, "tolerance file", ToleranceError, MAX_TOL_BYTES)
    return parse_validated(text, str(path), lambda raw, src: validate(raw, src), ToleranceError)


def given(tol: Tolerances | str | Path | Mapping[str, Any] | None) -> Tolerances:
    """``tol`` as :class:`Tolerances`: None for the defaults, a TOML file's path, or its structure as a mapping."""
    if tol is None:
        return Tolerances()
    if isinstance(tol, Tolerances):
        return tol
    if isinstance(tol, (str, Path)):
        return load(tol)
    try:
        return validate(tol, "tol")
    except ToleranceError as exc:  # as a file's line names the file: the mapping is the test's ``tol=``
        raise ToleranceError(f"tol: {exc}") from None
