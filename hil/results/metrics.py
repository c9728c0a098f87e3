"""Metrics of one run, and the pass/fail checks of a scenario, computed (their names: hil/contract/checks.py).

A trajectory is sampled once per control period: at ``t_k`` the plant state
(before the command) and the torque command ``tau_k`` held over
``[t_k, t_{k+1})``, and the set-point ``V_d(t_k)``. :func:`compute` returns a
flat, JSON-ready dict (floats, or ``None`` where a metric does not exist,
e.g. a settling time of a signal that never settles). Its keys are exactly
:data:`~pipebot.hil.contract.checks.METRICS`.

Definitions (the tolerances are :class:`MetricOptions`; defaults in brackets)
---------------------------------------------------------------------------
Velocity, for the last set-point step: at ``t_step`` (the last time ``V_d``
changes, 0 when it never does) from ``v0 = v(t_step)`` to ``V_d``, amplitude
``A = V_d - v0``. Crossing times are linearly interpolated between samples;
times are measured from ``t_step``. All ``None`` when ``A = 0``.

* ``v_rise_time_s``: 10-90 % rise time, first crossing of ``v0 + 0.9 A``
  minus first crossing of ``v0 + 0.1 A``.
* ``v_time_to_90pct_s``: first crossing of ``v0 + 0.9 A``.
* ``v_reach_s``: first time ``|v - V_d| <= band``, ``band = v_band_pct % * |A|``
  [2 %].
* ``v_settle_s``: the time after which ``|v - V_d| <= band`` holds to the end
  (the sample after the last one outside the band).
* ``v_overshoot_pct``: largest excursion beyond ``V_d`` in the step's
  direction, % of ``|A|`` (0 if none).
* ``v_ss_error_mps``, ``v_ss_error_pct``: mean of ``v - V_d`` over the last
  ``final_fraction`` of the run [20 %], and that in % of ``|V_d|``.

Angles (``phi``, ``psi``, reported in degrees; times from the first sample):

* ``phi_settle_s``: time after which ``|phi| < angle_tol_deg`` [0.5 deg]
  holds to the end (the sample after the last one outside), 0 if it always
  does.
* ``phi_max_after_deg``: ``max |phi|`` for ``t >= after_s`` [1 s].
* ``phi_peak_deg``: ``max |phi|``; ``phi_ss_deg``: mean over the final part.
* the same for ``psi``.

Torques (N*m; wheel ``i`` = 1, 2, 3, and aggregates over the wheels; times
from the first sample):

* ``tau{i}_initial_Nm``: the first command; ``tau_initial_max_abs_Nm`` the
  largest magnitude of the three.
* ``tau{i}_peak_Nm``: ``max |tau_i|``; ``tau_peak_Nm`` over all wheels.
* ``tau{i}_final_mean_Nm``: mean over the final part;
  ``tau_final_max_abs_Nm`` the largest magnitude of the three.
* ``tau{i}_converge_s``: time after which ``|tau_i - final mean_i| <=
  torque_band_Nm`` [0.03 N*m, the paper's 30 N*mm] holds to the end;
  ``tau_converge_s`` the latest of the three.
* ``tau{i}_ripple_pp_Nm``: ``max - min`` of ``tau_i`` from its convergence to
  the end; ``tau{i}_ripple_dev_Nm``: ``max |tau_i - mean|`` over the same
  stretch; ``tau_ripple_pp_Nm``, ``tau_ripple_dev_Nm`` the largest of the three.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from pipebot.hil.contract.checks import COMPARISONS, Check, MetricOptions, fails, verdict, verdict_note

__all__ = ["CheckResult", "Trajectory", "compute", "evaluate", "record_verdict"]


@dataclass(frozen=True)
class Trajectory:
    """One run, one row per control period (see the module docstring)."""

    t_s: np.ndarray
    v_mps: np.ndarray
    phi_rad: np.ndarray
    phidot_radps: np.ndarray
    psi_rad: np.ndarray
    psidot_radps: np.ndarray
    tau_Nm: np.ndarray  # (n, 3)
    v_ref_mps: np.ndarray

    @classmethod
    def from_arrays(cls, t_s: ArrayLike, v_mps: ArrayLike, phi_rad: ArrayLike, phidot_radps: ArrayLike,
                    psi_rad: ArrayLike, psidot_radps: ArrayLike, tau1_Nm: ArrayLike, tau2_Nm: ArrayLike,
                    tau3_Nm: ArrayLike, v_ref_mps: ArrayLike) -> "Trajectory":
        """Build and check a trajectory from equally long 1-D arrays (at least two samples)."""
        cols = [np.asarray(a, dtype=float).reshape(-1) for a in
                (t_s, v_mps, phi_rad, phidot_radps, psi_rad, psidot_radps, tau1_Nm, tau2_Nm, tau3_Nm, v_ref_mps)]
        n = len(cols[0])
        if n < 2 or any(len(c) != n for c in cols):
            raise ValueError("a trajectory needs at least two samples and arrays of one length")
        if np.any(np.diff(cols[0]) <= 0):
            raise ValueError("t_s must increase")
        return cls(*cols[:6], np.column_stack(cols[6:9]), cols[9])


@dataclass(frozen=True)
class CheckResult:
    """The outcome of a :class:`Check`; ``measured`` is ``None`` when the metric does not exist.

    ``passed`` is the comparison: whether the measured value met the threshold. :attr:`verdict` is what the
    run makes of it (hil/contract/checks.py's one rule): with the check declared ``known`` (its reason), a
    failure is ``KNOWN`` and a pass ``XPASS``; :attr:`fails` says whether it fails the run.
    """

    name: str
    claim: str
    metric: str
    compare: str
    measured: float | None
    threshold: float | tuple[float, float]
    passed: bool
    known: str = ""

    @property
    def verdict(self) -> str:
        """``PASS``, ``FAIL``, ``KNOWN`` or ``XPASS`` (:func:`pipebot.hil.contract.checks.verdict`)."""
        return verdict(self.passed, self.known)

    @property
    def fails(self) -> bool:
        """Whether this check fails the run: ``FAIL`` or ``XPASS``."""
        return fails(self.verdict)

    @property
    def note(self) -> str:
        """The known deviation's reason, or what to do about an unexpected pass; "" otherwise."""
        return verdict_note(self.verdict, self.known)

    def as_dict(self) -> dict[str, Any]:
        """As metrics.json holds it: the fields, and the ``verdict``."""
        d = asdict(self)
        d["threshold"] = list(self.threshold) if isinstance(self.threshold, tuple) else self.threshold
        d["verdict"] = self.verdict
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "CheckResult":
        """The inverse of :meth:`as_dict` (a check read back from metrics.json; one written before ``known``
        existed has none)."""
        t = d["threshold"]
        return cls(d["name"], d["claim"], d["metric"], d["compare"], d["measured"],
                   tuple(t) if isinstance(t, list) else t, d["passed"], d.get("known") or "")


def record_verdict(d: dict[str, Any]) -> str:
    """The verdict of a check as metrics.json holds it (a file written before verdicts existed: by ``passed``)."""
    return d.get("verdict") or verdict(bool(d.get("passed")), d.get("known") or "")


def evaluate(checks: Sequence[Check], metrics: dict[str, Any]) -> list[CheckResult]:
    """Apply each check to the metrics; a missing (``None``) metric fails (and so is ``KNOWN`` if declared)."""
    out = []
    for c in checks:
        value = metrics.get(c.metric)
        ok = value is not None and math.isfinite(value) and bool(COMPARISONS[c.compare](value, c.threshold))
        out.append(CheckResult(c.name, c.claim, c.metric, c.compare, value, c.threshold, ok, c.known))
    return out


def compute(traj: Trajectory, options: MetricOptions | None = None) -> dict[str, float | None]:
    """Every metric of :data:`METRICS` for a trajectory."""
    o = options or MetricOptions()
    t = traj.t_s
    final = t >= t[-1] - o.final_fraction * (t[-1] - t[0])
    out: dict[str, float | None] = {}
    out.update(_velocity(traj, o, final))
    for name, x in (("phi", traj.phi_rad), ("psi", traj.psi_rad)):
        deg = np.degrees(x)
        after = t >= t[0] + o.after_s
        out[f"{name}_settle_s"] = _settle(t, np.abs(deg) < o.angle_tol_deg, float(t[0]))
        out[f"{name}_max_after_deg"] = float(np.abs(deg[after]).max()) if after.any() else None
        out[f"{name}_peak_deg"] = float(np.abs(deg).max())
        out[f"{name}_ss_deg"] = float(deg[final].mean())
    out.update(_torques(traj, o, final))
    # JSON-ready: None for a missing or non-finite value, and no -0.0.
    return {k: (None if v is None or not math.isfinite(v) else float(v) + 0.0) for k, v in out.items()}


def _settle(t: np.ndarray, inside: np.ndarray, t0: float) -> float | None:
    """Time (from ``t0``) after which ``inside`` holds to the end; None if the last sample is outside."""
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return 0.0 if outside.size == 0 else float(t[outside[-1] + 1] - t0)


def _crossing(t: np.ndarray, y: np.ndarray, level: float) -> float | None:
    """First time ``y`` (rising) reaches ``level``, interpolated linearly; None if never."""
    hit = np.flatnonzero(y >= level)
    if hit.size == 0:
        return None
    k = int(hit[0])
    if k == 0 or y[k] == y[k - 1]:
        return float(t[k])
    return float(t[k - 1] + (level - y[k - 1]) * (t[k] - t[k - 1]) / (y[k] - y[k - 1]))


def _velocity(traj: Trajectory, o: MetricOptions, final: np.ndarray) -> dict[str, float | None]:
    t, v, vd = traj.t_s, traj.v_mps, traj.v_ref_mps
    changes = np.flatnonzero(np.diff(vd) != 0)
    k0 = int(changes[-1] + 1) if changes.size else 0
    target = float(vd[-1])
    t0, v0 = float(t[k0]), float(v[k0])
    amp = target - v0
    err = v - vd
    out: dict[str, float | None] = {
        "v_setpoint_mps": target, "v_step_time_s": t0,
        "v_ss_error_mps": float(err[final].mean()),
        "v_ss_error_pct": float(100.0 * err[final].mean() / abs(target)) if target else None,
    }
    keys = ("v_rise_time_s", "v_time_to_90pct_s", "v_reach_s", "v_settle_s", "v_overshoot_pct")
    if amp == 0.0:
        return {**out, **dict.fromkeys(keys)}
    ts, s = t[k0:], np.sign(amp) * (v[k0:] - v0) / abs(amp)  # the step normalized to rise 0 -> 1
    t10, t90 = _crossing(ts, s, 0.1), _crossing(ts, s, 0.9)
    inside = np.abs(err[k0:]) <= o.v_band_pct / 100.0 * abs(amp)
    first = np.flatnonzero(inside)
    out.update({
        "v_rise_time_s": None if t10 is None or t90 is None else t90 - t10,
        "v_time_to_90pct_s": None if t90 is None else t90 - t0,
        "v_reach_s": float(ts[first[0]] - t0) if first.size else None,
        "v_settle_s": _settle(ts, inside, t0),
        "v_overshoot_pct": float(100.0 * max(0.0, s.max() - 1.0)),
    })
    return out


def _torques(traj: Trajectory, o: MetricOptions, final: np.ndarray) -> dict[str, float | None]:
    t, tau = traj.t_s, traj.tau_Nm
    out: dict[str, float | None] = {}
    for i in range(3):
        x = tau[:, i]
        mean = float(x[final].mean())
        conv = _settle(t, np.abs(x - mean) <= o.torque_band_Nm, float(t[0]))
        w = f"tau{i + 1}_"
        out[w + "initial_Nm"] = float(x[0])
        out[w + "peak_Nm"] = float(np.abs(x).max())
        out[w + "final_mean_Nm"] = mean
        out[w + "converge_s"] = conv
        if conv is None:
            out[w + "ripple_pp_Nm"] = out[w + "ripple_dev_Nm"] = None
        else:
            tail = x[t >= t[0] + conv - 1e-12]
            out[w + "ripple_pp_Nm"] = float(tail.max() - tail.min())
            out[w + "ripple_dev_Nm"] = float(np.abs(tail - tail.mean()).max())

    def worst(key: str, f: Callable[[list[float]], float] = max) -> float | None:
        vals = [out[f"tau{i}_{key}"] for i in (1, 2, 3)]
        return None if any(v is None for v in vals) else f([abs(v) for v in vals])  # type: ignore[arg-type]

    out.update({
        "tau_initial_max_abs_Nm": worst("initial_Nm"),
        "tau_peak_Nm": worst("peak_Nm"),
        "tau_final_max_abs_Nm": worst("final_mean_Nm"),
        "tau_converge_s": worst("converge_s"),
        "tau_ripple_pp_Nm": worst("ripple_pp_Nm"),
        "tau_ripple_dev_Nm": worst("ripple_dev_Nm"),
    })
    return out
