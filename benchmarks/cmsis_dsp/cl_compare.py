"""The CMSIS-style torques against pipebot's bit-true model: how far apart, and from which term.

Every CMSIS-style torque from the image is first checked against its own model
(cmsis_like.py); then each difference from pipebot's torque is split into its
sources (stabilizer product, P, I, D, truncation drift, rounding).
"""
from __future__ import annotations

import statistics
from dataclasses import dataclass

from cmsis_dsp import cmsis_like
from cmsis_dsp.cl_tools import BenchError

AFTER_STEP = 100
"""The differences from this step on are given apart: the start-up transient is over by then."""


def pipebot_terms(fx, state, x, omega, v_ref) -> tuple[list[int], list[dict[str, int]]]:
    """bittrue.step, and per wheel the terms it summed (Q(f_a))."""
    from pipebot.designer import bittrue

    p = fx.pid
    taus = bittrue.step(fx, state, x, omega, v_ref)
    terms = [{"lqr": sum(g * xj for g, xj in zip(fx.lqr[i], x)), "prop": p["pv"] * v_ref - p["pw"] * omega[i],
              "integ": w.integ, "deriv": w.deriv} for i, w in enumerate(state.wheels)]
    return taus, terms


@dataclass
class Difference:
    """How far the CMSIS-style torques are from pipebot's over a run, in torque LSB, and from which terms."""

    steps: int
    max_lsb: int
    at_step: int
    at_wheel: int
    nonzero_steps: int
    max_after: int                    # max |d tau| from step AFTER_STEP on
    median_abs: float
    sources_at_max: dict[str, float]  # LSB
    sources_max: dict[str, float]     # max |.| over the run, LSB
    sources_max_after: dict[str, float]  # max |.| from step AFTER_STEP on, LSB


def compare(doc, fx, inputs, c_tau: list[list[int]], prime: bool) -> Difference:
    """CMSIS-style torques (checked against its model) against pipebot's bit-true model, with sources."""
    from pipebot.designer import bittrue

    s = cmsis_like.scales(doc)
    model = cmsis_like.CmsisLikeController(s)
    state = bittrue.ControllerState()
    x_all, w_all, v_all = inputs
    worst = (-1, 0, 0)
    sources_at: dict[str, float] = {}
    smax: dict[str, float] = {}
    smax_after: dict[str, float] = {}
    diffs, nonzero = [], 0
    for k, (x, w, v) in enumerate(zip(x_all, w_all, v_all)):
        if k == 0 and prime:
            model.prime(w, v)
        m_tau, m_terms = model.step(x, w, v)
        if m_tau != c_tau[k]:
            raise BenchError(f"step {k}: the CMSIS-style C gave {c_tau[k]}, its model {m_tau}")
        p_tau, p_terms = pipebot_terms(fx, state, x, w, v)
        step_max = 0
        for i in range(3):
            d = c_tau[k][i] - p_tau[i]
            parts = cmsis_like.breakdown(s, c_tau[k][i], m_terms[i], p_tau[i], p_terms[i])
            for name, val in parts.items():
                smax[name] = max(smax.get(name, 0.0), abs(val))
                if k >= AFTER_STEP:
                    smax_after[name] = max(smax_after.get(name, 0.0), abs(val))
            if abs(d) > worst[0]:
                worst, sources_at = (abs(d), k, i), parts
            step_max = max(step_max, abs(d))
        diffs.append(step_max)
        nonzero += step_max != 0
    after = diffs[AFTER_STEP:] or [0]
    return Difference(len(diffs), worst[0], worst[1], worst[2], nonzero, max(after),
                      statistics.median(diffs), sources_at, smax, smax_after)
