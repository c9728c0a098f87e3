"""Bit-true model of the firmware's control step: raw integers in, raw integers out.

This is the arithmetic of ``pb_control_step_q`` in the C core, operation by
operation: Python integers, with :func:`designer.qformat.shift_round` for
every right shift and :func:`designer.qformat.saturate` for every clamp.
:mod:`designer.fixedpoint` proves that no intermediate here leaves the
accumulator word, so the unbounded Python integers compute what the C
``int64_t`` computes. The float twin is :mod:`designer.controller`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from pipebot.designer.fixedpoint import FixedPointDesign
from pipebot.designer.qformat import saturate, shift_round


@dataclass
class WheelState:
    """One wheel's PID memory, all raw.

    ``integ`` and ``deriv`` are in the accumulator format, stored in 32 bits
    (clamped to ``i_limit`` and ``d_limit``); ``omega_prev`` and
    ``v_ref_prev`` are the previous inputs (signal words); ``sat_prev`` is
    -1, 0 or +1: which limit the previous torque hit.
    """

    integ: int = 0
    deriv: int = 0
    omega_prev: int = 0
    v_ref_prev: int = 0
    sat_prev: int = 0


@dataclass
class ControllerState:
    """The whole controller memory: three wheels.

    ``primed`` is False after a reset: the first step then takes its own
    inputs as the previous ones, so a restart does not kick the derivative.
    """

    wheels: list[WheelState] = field(default_factory=lambda: [WheelState() for _ in range(3)])
    primed: bool = False


def step(d: FixedPointDesign, s: ControllerState, x: list[int], omega: list[int], v_ref: int,
         trace: dict[str, int] | None = None) -> list[int]:
    """One control step; updates ``s`` in place and returns the raw torques.

    Parameters
    ----------
    d : FixedPointDesign
    s : ControllerState
    x : list of 4 int
        Raw ``[phi, phidot, psi, psidot]`` in their formats.
    omega : list of 3 int
        Raw wheel speeds.
    v_ref : int
        Raw velocity set-point.
    trace : dict, optional
        If given, receives the largest magnitude of each intermediate, under
        the names of :func:`designer.fixedpoint.worst_case` (for tests).

    Returns
    -------
    list of 3 int
        Raw torques in ``d.formats["tau"]``, saturated to ``pid["tau_limit"]``.
    """
    p = d.pid
    taus = []
    if not s.primed:
        for i, w in enumerate(s.wheels):
            w.omega_prev, w.v_ref_prev = omega[i], v_ref
        s.primed = True
    for i, w in enumerate(s.wheels):
        lqr = sum(g * xj for g, xj in zip(d.lqr[i], x))
        prop = p["pv"] * v_ref - p["pw"] * omega[i]
        inc = p["iv"] * v_ref - p["iw"] * omega[i]
        # Conditional integration: no winding further into the limit that
        # the previous output hit (anti-windup, with the clamp below).
        if not (w.sat_prev > 0 and inc > 0) and not (w.sat_prev < 0 and inc < 0):
            w.integ = saturate(w.integ + inc, p["i_limit"])
        prev_deriv = w.deriv
        drive = p["dv"] * (v_ref - w.v_ref_prev) - p["dw"] * (omega[i] - w.omega_prev)
        w.deriv = saturate(shift_round(p["a"] * w.deriv, d.a_frac_bits, d.rounding) + drive, p["d_limit"])
        total = lqr + prop + w.integ + w.deriv
        if trace is not None:
            seen = {"lqr_sum": lqr, "proportional": prop, "integrator_before_clamp": w.integ + inc,
                    "derivative_state": w.deriv, "derivative_product": p["a"] * prev_deriv,
                    "derivative_sum": w.deriv, "output_sum": total}
            for name, value in seen.items():
                trace[name] = max(trace.get(name, 0), abs(value))
        tau = shift_round(total, d.out_shift, d.rounding)
        w.sat_prev = 1 if tau > p["tau_limit"] else -1 if tau < -p["tau_limit"] else 0
        taus.append(saturate(tau, p["tau_limit"]))
        w.omega_prev, w.v_ref_prev = omega[i], v_ref
    return taus
