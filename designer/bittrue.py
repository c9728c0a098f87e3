"""Bit-true model of the firmware's control step: raw integers in, raw integers out.

This is the one Python integer evaluator of the step. Both C steps compute
it: the generic ``pb_ctrl_step_q`` (firmware/core/pb_control.c, all sums in
64 bits) and the step specialised to a design (``pb_ctrl_step_design_q``,
rendered from templates/pb_ctrl_step_design.c.j2 by the plan of
designer/step_plan.py, each intermediate in its proven width). Integer
addition is exact, so the order of a sum changes no bit; this model sums in
the specialised step's order (I + D, then P, then L) so that its partial sums
are the ones the plan bounds. Python integers never overflow: they compute
what the C computes wherever :mod:`pipebot.designer.fixedpoint` and the plan prove
the C's words hold every intermediate, and ``trace`` checks that proof
against the values met. Every right shift is :func:`pipebot.designer.qformat.shift_round`,
every clamp :func:`pipebot.designer.qformat.saturate`. The inputs are raw signal
words (the codec rejects anything else; the proof assumes it). The float
twin is :mod:`pipebot.designer.controller`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from pipebot.designer.fixedpoint import FixedPointDesign
from pipebot.designer.qformat import saturate, shift_round

if TYPE_CHECKING:  # only for the type: the plan is passed in by the caller that traces
    from pipebot.designer.step_plan import StepPlan

STATE_INPUTS = ("phi", "phidot", "psi", "psidot")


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


@dataclass(frozen=True)
class WheelIntermediates:
    """Every intermediate of one wheel's step, as :func:`step` computed it (for its traces)."""

    products: list[int]   # G[i][j] x_j, eq. (6)
    lqr: int              # L_i = sum_j G[i][j] x_j
    pw_w: int             # PW w_i
    prop: int             # P = PV v - PW w_i
    iw_w: int             # IW w_i
    inc: int              # inc = IV v - IW w_i
    integ_sum: int        # I + inc, before the clamp
    integrated: bool      # False where conditional integration held I
    dv_term: int          # DV (v - v_prev)
    dw_term: int          # DW (w_i - w_prev)
    drive: int            # DV (v - v_prev) - DW (w_i - w_prev)
    a_d: int              # A D, D the previous state
    decay: int            # round(A D / 2^f_g)
    d_sum: int            # decay + drive, before the clamp
    integ: int            # the new I
    deriv: int            # the new D
    i_d: int              # I + D, the new states
    i_d_p: int            # I + D + P
    total: int            # I + D + P + L, the output sum
    out: int              # round(total / 2^s), before saturation


def step(d: FixedPointDesign, s: ControllerState, x: list[int], omega: list[int], v_ref: int,
         trace: dict[str, int] | None = None, plan: "StepPlan | None" = None) -> list[int]:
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
        If given, receives the largest magnitude met of each intermediate:
        under the names of :func:`pipebot.designer.fixedpoint.worst_case`, or, with
        ``plan``, under the plan's names (for tests).
    plan : StepPlan, optional
        The design's :func:`pipebot.designer.step_plan.plan`: the trace then follows
        the specialised step's evaluation (each product and partial sum, the
        mirrored wheels' column sums, the biased floor shifts) and checks the
        plan's two identities on every value: a mirrored wheel's ``L`` is its
        base's ``same - opposite``, and a biased shift lands in ``[0, 2^(k+1))``
        and gives :func:`pipebot.designer.qformat.shift_round`'s result.

    Returns
    -------
    list of 3 int
        Raw torques in ``d.formats["tau"]``, saturated to ``pid["tau_limit"]``.

    Raises
    ------
    AssertionError
        With ``plan``: where the plan's arithmetic would not give this value.
    """
    p = d.pid
    il, dl, tl = p["i_limit"], p["d_limit"], p["tau_limit"]
    if not s.primed:
        for i, w in enumerate(s.wheels):
            w.omega_prev, w.v_ref_prev = omega[i], v_ref
        s.primed = True
    pv_v, iv_v = p["pv"] * v_ref, p["iv"] * v_ref  # once for all wheels
    seen = []
    taus = []
    for i, w in enumerate(s.wheels):
        products = [g * xj for g, xj in zip(d.lqr[i], x)]
        lqr = sum(products)
        pw_w, iw_w = p["pw"] * omega[i], p["iw"] * omega[i]
        prop, inc = pv_v - pw_w, iv_v - iw_w
        integ_sum = w.integ + inc
        # Conditional integration: no winding further into the limit that
        # the previous output hit (anti-windup, with the clamp).
        integrated = not (w.sat_prev > 0 and inc > 0) and not (w.sat_prev < 0 and inc < 0)
        if integrated:
            w.integ = saturate(integ_sum, il)
        dv_term = p["dv"] * (v_ref - w.v_ref_prev)
        dw_term = p["dw"] * (omega[i] - w.omega_prev)
        drive = dv_term - dw_term
        a_d = p["a"] * w.deriv
        decay = shift_round(a_d, d.a_frac_bits, d.rounding)
        d_sum = decay + drive
        w.deriv = saturate(d_sum, dl)
        i_d = w.integ + w.deriv
        i_d_p = i_d + prop
        total = i_d_p + lqr
        out = shift_round(total, d.out_shift, d.rounding)
        w.sat_prev = 1 if out > tl else -1 if out < -tl else 0
        taus.append(saturate(out, tl))
        w.omega_prev, w.v_ref_prev = omega[i], v_ref
        if trace is not None:
            seen.append(WheelIntermediates(products, lqr, pw_w, prop, iw_w, inc, integ_sum, integrated, dv_term,
                                           dw_term, drive, a_d, decay, d_sum, w.integ, w.deriv, i_d, i_d_p, total,
                                           out))
    if trace is not None:
        if plan is None:
            _trace_worst_case(trace, seen)
        else:
            _trace_plan(trace, plan, d, pv_v, iv_v, seen)
    return taus


def _see(trace: dict[str, int], name: str, value: int) -> None:
    trace[name] = max(trace.get(name, 0), abs(value))


def _trace_worst_case(trace: dict[str, int], seen: list[WheelIntermediates]) -> None:
    """The intermediates under :func:`pipebot.designer.fixedpoint.worst_case`'s names."""
    for v in seen:
        for name, value in (("lqr_sum", v.lqr), ("proportional", v.prop), ("derivative_state", v.deriv),
                            ("derivative_product", v.a_d), ("derivative_sum", v.d_sum), ("output_sum", v.total)):
            _see(trace, name, value)
        if v.integrated:  # I + inc is computed only where the step integrates
            _see(trace, "integrator_before_clamp", v.integ_sum)


def _trace_plan(trace: dict[str, int], pl: "StepPlan", d: FixedPointDesign, pv_v: int, iv_v: int,
                seen: list[WheelIntermediates]) -> None:
    """The intermediates under the plan's names, as the specialised step evaluates them.

    The names, and which of them the step computes, are the plan's
    (designer/step_plan.py); a sum is seen at each of its partial sums, left
    to right, as the C adds it.
    """
    p = d.pid
    _see(trace, "pv*v_ref", pv_v)
    _see(trace, "iv*v_ref", iv_v)
    for i, v in enumerate(seen):
        _trace_lqr(trace, pl, d, i, seen)
        for name, partials in (("pw*omega", (v.pw_w,)), ("P", (pv_v, v.prop)), ("iw*omega", (v.iw_w,)),
                               ("inc", (iv_v, v.inc))):
            for value in partials:
                _see(trace, name, value)
        if "inc" in pl.quantities and v.integrated:
            _see(trace, "I+inc", v.integ_sum)
        for name, value in (("dv*dv_ref", v.dv_term), ("dw*domega", v.dw_term), ("drive", v.dv_term),
                            ("drive", v.drive), ("A*D", v.a_d)):
            _see(trace, name, value)
        if pl.a_frac_bits > 0 and p["a"]:
            _biased_shift(trace, "A*D", v.a_d, pl.half_a, pl.a_frac_bits, pl.decay_offset_log2, v.decay)
        _see(trace, "decay", v.decay)
        _see(trace, "decay+drive", v.d_sum)
        _see(trace, f"w{i}.I+D", v.i_d)
        if "P" in pl.order:
            _see(trace, f"w{i}.I+D+P", v.i_d_p)
        _see(trace, f"w{i}.total", v.total)
        if pl.out_shift > 0:
            _biased_shift(trace, f"w{i}.total", v.total, pl.half_out, pl.out_shift, pl.out_offset_log2, v.out)
        _see(trace, f"w{i}.out", v.out)


def _trace_lqr(trace: dict[str, int], pl: "StepPlan", d: FixedPointDesign, i: int,
               seen: list[WheelIntermediates]) -> None:
    """Wheel i's LQR products and partial sums; a mirrored wheel's ``L`` checked as its base's ``same - opposite``."""
    v = seen[i]
    if i in pl.mirrors:
        m = pl.mirrors[i]
        base = seen[m["from"]].products
        if sum(base[j] for j in m["same"]) - sum(base[j] for j in m["opposite"]) != v.lqr:
            raise AssertionError(f"w{i}.L: wheel {i}'s gains are not wheel {m['from']}'s with columns "
                                 f"{m['opposite']} negated")
        _see(trace, f"w{i}.L", v.lqr)
        return
    split = next((m for m in pl.mirrors.values() if m["from"] == i), None)  # this wheel is a mirror's base
    partial = {"same": 0, "opposite": 0, "": 0}
    for j, g in enumerate(d.lqr[i]):
        if g == 0:  # a zero gain's product is dropped
            continue
        _see(trace, f"w{i}.G{i}{j}*{STATE_INPUTS[j]}", v.products[j])
        group = "" if split is None else "same" if j in split["same"] else "opposite"
        partial[group] += v.products[j]
        _see(trace, f"w{i}.L.{group}" if group else f"w{i}.L", partial[group])
    if split is not None:
        _see(trace, f"w{i}.L", v.lqr)


def _biased_shift(trace: dict[str, int], name: str, value: int, half: int, shift: int, k: int | None,
                  result: int) -> None:
    """The specialised step's floor shift, ``((value + half + 2^k) >> shift) - 2^(k - shift)``, checked.

    The biased value must lie in ``[0, 2^(k+1))`` (the C shifts it as unsigned in
    the width the plan gave it) and the shift must give ``result``, the model's
    :func:`pipebot.designer.qformat.shift_round` (so the plan's rounding half is the design's).
    """
    if k is None:
        raise AssertionError(f"{name}: the plan has no offset for a shift by {shift}")
    biased = value + half + (1 << k)
    if not 0 <= biased < 1 << (k + 1):
        raise AssertionError(f"{name}: the offset 2^{k} does not bring {value} + {half} into [0, 2^{k + 1})")
    if (biased >> shift) - (1 << (k - shift)) != result:
        raise AssertionError(f"{name}: the biased shift gives {(biased >> shift) - (1 << (k - shift))}, not {result}")
    _see(trace, f"{name}+bias", biased)
