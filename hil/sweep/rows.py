"""One row of the results table from one finished run, whichever engine ran it.

The row is built where the run ran (a pool process, a Dask worker) from plain numbers, so the table is
the same bit for bit wherever that was. Its columns are :func:`columns`.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from pipebot.hil.contract.checks import METRICS
from pipebot.hil.results.metrics import CheckResult, Trajectory, compute, evaluate
from pipebot.hil.robot.scenario import Scenario

OUTCOMES = ("stabilized", "saturated", "failed")
"""A run's outcome for the region of attraction: the angles settled (``phi_settle_s`` and ``psi_settle_s``
exist: ``|phi|``, ``|psi|`` below the scenario's ``angle_tol_deg`` to the end) and the firmware stayed in RUN,
without or with a torque at its limit on the way; or not (``failed``, also a run that stopped with an error)."""


def saturation_level(doc: dict[str, Any], engine: str) -> float:
    """The |torque| (N*m) at or above which a wheel counts as saturated.

    The firmware's torque is an integer, clamped to ``pid_coefficients.tau_limit`` LSBs: half an LSB below
    that, as a decoded float. The float model clamps to ``pid.torque_limit_Nm`` itself.
    """
    if engine == "float":
        return float(doc["pid"]["torque_limit_Nm"])
    fp = doc["fixed_point"]
    return (fp["pid_coefficients"]["tau_limit"] - 0.5) * fp["formats"]["tau"]["lsb"]


def stayed_in_run(states_seen: Sequence[str] | None) -> bool | None:
    """The firmware reached RUN and never left it (None: no firmware, the float model)."""
    if states_seen is None:
        return None
    seen = list(states_seen)
    return "RUN" in seen and all(s == "RUN" for s in seen[seen.index("RUN"):])


def headroom_bits(max_abs_raw: dict[str, float] | None, limits: dict[str, float]) -> tuple[float | None, str]:
    """The worst fixed-point headroom, ``min log2(limit / max |raw|)`` in bits, and the signal that has it.

    Over the signals both dicts name but the torques (``TAU*``): a torque at its limit is saturation, which
    ``saturation_s`` reports; the headroom is how near the inputs, integrators and derivative states came
    to their words' limits. 0 means one reached it; a signal that stayed 0 has infinite headroom and is
    skipped.
    """
    if not max_abs_raw:
        return None, ""
    bits = [(math.log2(limits[k] / v), k) for k, v in max_abs_raw.items()
            if k in limits and v > 0 and not k.upper().startswith("TAU")]
    if not bits:
        return None, ""
    low = min(bits)
    return low[0], low[1]


def run_row(sc: Scenario, arrays: dict[str, np.ndarray] | None, states_seen: Sequence[str] | None,
            sat_level: float, ts: float, error: str | None = None, sat_steps: int | None = None,
            headroom: tuple[float | None, str] = (None, ""), metrics: dict[str, Any] | None = None,
            checks: Sequence[CheckResult] | None = None, steps: int | None = None) -> dict[str, Any]:
    """The engine-independent part of a row: metrics, checks, outcome, torque peak and saturation.

    Parameters
    ----------
    sc : Scenario
        The run's scenario (its checks and metric options).
    arrays : dict of arrays, optional
        ``Recorder.arrays()``'s columns; None or fewer than 2 rows: a run that did not get going.
    states_seen : list of str, optional
        The firmware's states in order (None for the float model).
    sat_level : float
        :func:`saturation_level`.
    ts : float
        The control period, s (saturation time = saturated steps x ts).
    error : str, optional
        Why the run stopped early.
    sat_steps : int, optional
        Steps with a wheel saturated, when the engine counted them (else from ``arrays``).
    headroom : float, optional
        :func:`headroom_bits`, when the engine measured raw values.
    metrics, checks : optional
        What the run itself computed from its exact arrays (hil.runners.session.run), when ``arrays`` were
        read back from trajectories.csv, whose 9 digits are not the doubles; or by the batch engine.
    steps : int, optional
        Steps recorded, when ``arrays`` are not given (the batch engine keeps no arrays for a sweep).
    """
    row: dict[str, Any] = {"steps": 0, "error": error or ""}
    given = metrics
    metrics = dict.fromkeys(METRICS)
    n = len(arrays["t_s"]) if arrays is not None else (steps or 0)
    if given is not None:
        metrics.update(given)
    elif n > 1 and arrays is not None:
        traj = Trajectory.from_arrays(*(arrays[k] for k in ("t_s", "v_mps", "phi_rad", "phidot_radps", "psi_rad",
                                                            "psidot_radps", "tau1_Nm", "tau2_Nm", "tau3_Nm",
                                                            "v_ref_mps")))
        with np.errstate(all="ignore"):
            metrics.update(compute(traj, sc.metric_options))
    if n > 1 and sat_steps is None and arrays is not None:
        tau = np.abs(np.column_stack([arrays[f"tau{i}_Nm"] for i in (1, 2, 3)]))
        sat_steps = int(np.count_nonzero((tau >= sat_level).any(axis=1)))
    peak = metrics.get("tau_peak_Nm")
    if checks is None:
        checks = evaluate(sc.checks, metrics)
    run_ok = stayed_in_run(states_seen)
    settled = metrics.get("phi_settle_s") is not None and metrics.get("psi_settle_s") is not None
    stabilized = n > 1 and not error and settled and run_ok is not False
    row.update(steps=n, states=">".join(states_seen) if states_seen is not None else "",
               stayed_in_run=run_ok, peak_torque_Nm=peak,
               saturation_s=None if sat_steps is None else sat_steps * ts, sat_steps=sat_steps,
               headroom_bits=headroom[0], headroom_signal=headroom[1],
               outcome="failed" if not stabilized else ("saturated" if sat_steps else "stabilized"),
               # no check chosen: nothing to pass (None), the outcome is the verdict; else the one rule of every
               # command (hil/contract/checks.py): a check declared known fails the run only once it holds
               passed=bool(not error and n > 1 and not any(c.fails for c in checks)) if checks else None)
    row.update({f"metric.{k}": metrics[k] for k in METRICS})
    row.update({f"check.{c.name}": c.passed for c in checks})
    return row
