"""The arithmetic plan of the control step specialised to one design, with its proof.

The generic step ``pb_ctrl_step_q`` (firmware/core/pb_control.c) reads its
coefficients at run time and is overflow-free for *any* coefficient of its
types, so it does all its sums in 64 bits. For one design the coefficients
are known, and :func:`pipebot.designer.fixedpoint.worst_case`'s argument gives the
largest magnitude of every intermediate; this module carries that argument
down to each product and partial sum, in the order the specialised step
(templates/pb_ctrl_step_design.c.j2) evaluates them, and gives each its width:
``int32`` where ``|value| <= 2**31 - 1`` is proven, else ``int64``
(the ledger and the shift rules it is written in: designer/step_bounds.py).

The evaluation, per wheel i (designer/bittrue.py computes the same values;
integer addition is exact, so the order changes no bit):

    L_i   = sum_j G[i][j] x_j                 nonzero gains only, eq. (6)
    P     = PV v - PW w_i
    inc   = IV v - IW w_i
    I     = clamp(I + inc, i_limit)           unless the previous torque was
                                              saturated the way inc pushes
    drive = DV (v - v_prev) - DW (w_i - w_prev)
    D     = floor((A D + half_A) / 2^f_g) + drive   (clamp only if it can act)
    total = ((I + D) + P) + L_i               widened to int64 where needed
    tau   = sat(floor((total + half) / 2^s), tau_limit)

Proof obligations, every one a sum of magnitudes (never a sample):

- inputs: every raw input is a signal word, ``|x| <= 2**(ws-1)``; a
  difference of two is at most ``2**ws - 1`` (the specialised step saturates
  its int16 arguments to the word first when ``ws < 16``, so this holds for
  any call);
- state, by induction from reset (all zero): ``|I| <= i_limit`` (the clamp),
  ``|D| <= d_limit`` (the D update maps that interval into itself: its bound
  below is at most d_limit, which is the condition for dropping its clamp),
  the previous inputs are words, ``sat_prev`` is -1, 0 or +1;
- a sum of terms evaluated left to right has every partial sum bounded by
  the sum of the magnitudes of its terms so far, at most the bound of the
  whole sum; a chain is int32 when that whole bound fits, else every term of
  it is a 64-bit product or addend;
- a floor shift of a value ``|v| <= b`` by ``s`` is done without shifting a
  negative number: ``2**k`` (``k >= s``, ``2**k > b``) is added, the
  non-negative sum (below ``2**(k+1)``) is shifted as unsigned, and
  ``2**(k-s)`` is subtracted, which is exact since ``2**k`` is a multiple of
  ``2**s``.

The plan is recorded in design.json under ``fixed_point.specialised_step``.
``designer.bittrue.step(..., trace, plan)`` traces every intermediate under
the plan's names as the specialised step evaluates it, so tests hold the
bounds against adversarial inputs, and the one evaluator against both C steps.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

from pipebot.designer.qformat import QFormat
from pipebot.designer.step_bounds import Ledger, Quantity, biased_width, shift_offset, shifted_bound, width

if TYPE_CHECKING:  # the plan needs only the design's numbers: no numerics imported here
    from pipebot.designer.fixedpoint import FixedPointDesign

STATE_INPUTS = ("phi", "phidot", "psi", "psidot")

WHEELS = 3
C_INPUT_BITS = 16  # the step takes int16_t words


@dataclass(frozen=True)
class StepPlan:
    """Widths and bounds of every intermediate of the specialised step.

    Attributes
    ----------
    quantities : dict of Quantity
        Keyed ``name`` (the same for every wheel) or ``w{i}.name`` (wheel i),
        in evaluation order.
    zero_gains : tuple of str
        Coefficients that are zero and whose products the step drops
        (``G[i][j]``, ``pv``, ``pw``, ``iv``, ``iw``, ``dv``, ``dw``, ``a``).
    clamps : dict
        ``integrator``, ``derivative``, ``torque``: whether each can act,
        with the reason; a clamp that cannot act is dropped.
    signal_bits : int
        The word of every input; below 16 the step saturates its arguments.
    out_offset_log2, decay_offset_log2 : int or None
        ``k`` of the floor shifts (None when there is no shift).
    out_shift, a_frac_bits : int
        The two shifts, ``f_a - f_tau`` and ``f_g``.
    half_out, half_a : int
        Their rounding halves (0 with floor rounding).
    order : list of str
        The terms of the output sum in evaluation order (``I``, ``D``, ``P``, ``L``).
    mirrors : dict
        :func:`mirrors` of the LQR gains.
    """

    quantities: dict[str, Quantity]
    zero_gains: tuple[str, ...]
    clamps: dict[str, dict[str, object]]
    signal_bits: int
    out_offset_log2: int | None
    decay_offset_log2: int | None
    out_shift: int
    a_frac_bits: int
    half_out: int
    half_a: int
    order: list[str] = field(default_factory=list)
    mirrors: dict[int, dict[str, Any]] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """The JSON form recorded in design.json (``fixed_point.specialised_step``)."""
        return {
            "intermediates": {k: v.as_dict() for k, v in self.quantities.items()},
            "evaluation_order": list(self.quantities),
            "zero_gains": list(self.zero_gains),
            "clamps": self.clamps,
            "signal_bits": self.signal_bits,
            "input_saturation": self.signal_bits < C_INPUT_BITS,
            "out_offset_log2": self.out_offset_log2,
            "decay_offset_log2": self.decay_offset_log2,
            "output_sum_order": self.order,
            "lqr_mirrors": [{"wheel": k, **v} for k, v in sorted(self.mirrors.items())],
        }


@dataclass(frozen=True)
class _Words:
    """What the proof assumes of the inputs: signal words of ``ws`` bits."""

    ws: int

    @property
    def x_max(self) -> int:
        return 1 << (self.ws - 1)

    @property
    def dx_max(self) -> int:
        return (1 << self.ws) - 1

    @property
    def word(self) -> str:
        return f"|word| 2^{self.ws - 1}"

    @property
    def diff(self) -> str:
        return f"|difference| 2^{self.ws} - 1"


def mirrors(lqr: list[list[int]]) -> dict[int, dict[str, Any]]:
    """Wheels whose gains are an earlier wheel's up to the sign of each column.

    ``k -> {"from": i, "same": columns equal, "opposite": columns negated}``
    (nonzero columns only; both non-empty); each earlier wheel serves one
    mirror at most. The paper's wheels 2 and 3 are such a pair (their arms
    are mirror images about the robot's axis: the phi gains change sign, the
    psi gains do not), so ``L_3 = same - opposite`` of wheel 2's two column
    sums costs no product.
    """
    out: dict[int, dict[str, Any]] = {}
    used: set[int] = set()
    for k in range(1, WHEELS):
        cols = [j for j in range(4) if lqr[k][j] != 0]
        for i in range(k):
            if i in out or i in used or len(cols) < 2:
                continue
            same = [j for j in cols if lqr[k][j] == lqr[i][j]]
            opposite = [j for j in cols if lqr[k][j] == -lqr[i][j]]
            if all(abs(lqr[k][j]) == abs(lqr[i][j]) for j in range(4)) and same and opposite:
                out[k] = {"from": i, "same": same, "opposite": opposite}
                used.add(i)
                break
    return out


def plan_from_doc(fx: dict[str, Any]) -> StepPlan:
    """:func:`plan` from design.json's ``fixed_point`` section (what codegen checks the record against).

    Parameters
    ----------
    fx : dict
        ``doc["fixed_point"]``: formats, coefficients, ``a_frac_bits``, rounding, ``out_shift``.

    Returns
    -------
    StepPlan
    """
    view = SimpleNamespace(
        formats={k: QFormat(v["word_bits"], v["frac_bits"]) for k, v in fx["formats"].items()},
        lqr=fx["lqr_coefficients"], pid=fx["pid_coefficients"], a_frac_bits=fx["a_frac_bits"],
        rounding=fx["rounding"], out_shift=fx["out_shift"])
    return plan(view)  # type: ignore[arg-type]


def plan(d: "FixedPointDesign") -> StepPlan:
    """The specialised step's arithmetic plan for a designed controller.

    Parameters
    ----------
    d : FixedPointDesign
        A design from :func:`pipebot.designer.fixedpoint.choose` (its ``pid`` carries
        ``d_limit``); only its formats, coefficients, rounding and shifts are read.

    Returns
    -------
    StepPlan
    """
    ws = d.formats["phi"].word_bits
    if any(d.formats[n].word_bits != ws for n in (*STATE_INPUTS, "omega", "v_ref")):
        raise AssertionError("every input has the same signal word")
    words = _Words(ws)
    p = d.pid
    nearest = d.rounding == "nearest"
    led = Ledger()
    zero = [f"G[{i}][{j}]" for i in range(WHEELS) for j in range(4) if d.lqr[i][j] == 0]
    zero += [k for k in ("pv", "pw", "iv", "iw", "dv", "dw", "a") if p[k] == 0]
    shares = mirrors(d.lqr)
    lqr_bounds = _lqr_sums(led, d.lqr, shares, words)
    prop = _pid_pair(led, p, words, "P", "pv", "pw", "P = PV v - PW w_i")
    inc = _pid_pair(led, p, words, "inc", "iv", "iw", "inc = IV v - IW w_i")
    clamps = {"integrator": _integrator(led, p["i_limit"], inc)}
    f_g = d.a_frac_bits
    half_a = (1 << (f_g - 1)) if nearest and f_g > 0 else 0
    decay_k, d_sum = _derivative(led, p, f_g, half_a, words)
    dl = p["d_limit"]
    clamps["derivative"] = {
        "acts": d_sum > dl,
        "why": (f"|decay + drive| <= {d_sum} <= d_limit {dl}: never acts, dropped" if d_sum <= dl else
                f"|decay + drive| <= {d_sum} > d_limit {dl}: kept"),
    }
    totals = _output_sums(led, p["i_limit"], min(d_sum, dl), prop, lqr_bounds)
    s = d.out_shift
    half = (1 << (s - 1)) if nearest and s > 0 else 0
    out_k, clamps["torque"] = _output_shift(led, totals, s, half, p["tau_limit"])
    order = ["I", "D"] + (["P"] if prop else []) + ["L"]
    return StepPlan(led.q, tuple(zero), clamps, ws, out_k, decay_k, s, f_g, half, half_a, order, shares)


def _lqr_sums(led: Ledger, lqr: list[list[int]], shares: dict[int, dict[str, Any]], words: _Words) -> list[int]:
    """LQR, eq. (6), per wheel; a wheel mirroring another reuses its column sums. Returns each ``|L_i|`` bound."""
    base_of = {v["from"]: (k, v) for k, v in shares.items()}
    bounds: list[int] = []
    for i in range(WHEELS):
        def term(j: int) -> tuple[str, int, str]:
            return (f"w{i}.G{i}{j}*{STATE_INPUTS[j]}", abs(lqr[i][j]) * words.x_max,
                    f"|G{i}{j}| {abs(lqr[i][j])} * {words.word}")

        cols = [j for j in range(4) if lqr[i][j] != 0]
        if i in shares:
            sh = shares[i]
            base = bounds[sh["from"]]
            led.add(f"w{i}.L", base, f"G{i} is G{sh['from']} with columns {sh['opposite']} negated: L_{i} = "
                                     "same - opposite, no products of its own", led.q[f"w{sh['from']}.L"].bits)
            bounds.append(base)
        elif i in base_of:
            mirror, sh = base_of[i]
            bits = width(sum(term(j)[1] for j in cols), f"w{i}.L")
            same = led.chain(f"w{i}.L.same", [term(j) for j in sh["same"]],
                             f"columns {sh['same']}, equal in G{mirror}", bits)
            opp = led.chain(f"w{i}.L.opposite", [term(j) for j in sh["opposite"]],
                            f"columns {sh['opposite']}, negated in G{mirror}", bits)
            bounds.append(led.add(f"w{i}.L", same.bound + opp.bound, f"L_{i} = same + opposite, "
                                                                     f"{len(cols)} nonzero products", bits).bound)
        elif cols:
            bounds.append(led.chain(f"w{i}.L", [term(j) for j in cols], f"L_{i}, {len(cols)} nonzero products").bound)
        else:
            bounds.append(0)
    return bounds


def _pid_pair(led: Ledger, p: dict[str, int], words: _Words, name: str, kv: str, kw: str, what: str) -> int:
    """P or the integrator increment, ``KV v - KW w_i``: the v_ref product is shared by the wheels. Returns its bound."""
    terms = []
    if p[kv]:
        terms.append((f"{kv}*v_ref", abs(p[kv]) * words.x_max,
                      f"|{kv.upper()}| {abs(p[kv])} * {words.word}, once for all wheels"))
    if p[kw]:
        terms.append((f"{kw}*omega", abs(p[kw]) * words.x_max, f"|{kw.upper()}| {abs(p[kw])} * {words.word}"))
    return led.chain(name, terms, what).bound if terms else 0


def _integrator(led: Ledger, il: int, inc: int) -> dict[str, object]:
    """``I + inc`` before its clamp; the clamp acts unless I never changes (IV = IW = 0)."""
    i_sum = il + inc
    if inc:
        led.add("I+inc", i_sum, f"|I| {il} (i_limit, by induction) + |inc| {inc}; before the clamp")
    return {"acts": inc > 0, "why": (f"|I + inc| <= {i_sum} > i_limit {il}: kept" if inc else
                                     "IV = IW = 0: I never changes, no update and no clamp")}


def _derivative(led: Ledger, p: dict[str, int], f_g: int, half_a: int, words: _Words) -> tuple[int | None, int]:
    """The derivative filter: drive, ``A D`` and its biased shift, the new D. Returns (decay offset k, ``|D|`` bound)."""
    drive_terms = []
    if p["dv"]:
        drive_terms.append(("dv*dv_ref", abs(p["dv"]) * words.dx_max, f"|DV| {abs(p['dv'])} * {words.diff}"))
    if p["dw"]:
        drive_terms.append(("dw*domega", abs(p["dw"]) * words.dx_max, f"|DW| {abs(p['dw'])} * {words.diff}"))
    drive = (led.chain("drive", drive_terms, "drive = DV (v - v_prev) - DW (w_i - w_prev)").bound
             if drive_terms else 0)
    dl = p["d_limit"]
    a_prod = abs(p["a"]) * dl
    decay_k = None
    if p["a"]:
        led.add("A*D", a_prod, f"|A| {abs(p['a'])} * |D| {dl} (d_limit, by induction)")
        if f_g > 0:
            decay_k = shift_offset(a_prod, half_a, f_g)
            top = a_prod + half_a + (1 << decay_k)
            led.add("A*D+bias", top, f"A D + {half_a} (rounding) + 2^{decay_k} (offset), in [0, 2^{decay_k + 1}): "
                                     "shifted as unsigned", biased_width(top))
            decay = shifted_bound(a_prod, half_a, f_g)
            led.add("decay", decay, f"floor((A D + {half_a}) / 2^{f_g}), |A D| {a_prod}")
        else:
            decay = a_prod
            led.add("decay", decay, "A_FRAC = 0: the product itself")
    else:
        decay = 0
    d_sum = decay + drive
    led.add("decay+drive", d_sum, f"|decay| {decay} + |drive| {drive}; the new D")
    return decay_k, d_sum


def _output_sums(led: Ledger, il: int, d_state: int, prop: int, lqr_bounds: list[int]) -> list[int]:
    """Each wheel's output sum: the state terms first (int32 while it fits), then P, then L. Returns the bounds."""
    totals = []
    for i in range(WHEELS):
        acc = il + d_state
        led.add(f"w{i}.I+D", acc, f"|I| {il} + |D| {d_state}")
        if prop:
            acc += prop
            led.add(f"w{i}.I+D+P", acc, f"+ |P| {prop}")
        if lqr_bounds[i]:
            acc += lqr_bounds[i]
            led.add(f"w{i}.total", acc, f"+ |L_{i}| {lqr_bounds[i]}: the output sum")
        else:
            led.add(f"w{i}.total", acc, f"L_{i} = 0 (every gain of the row is zero): the output sum")
        totals.append(acc)
    return totals


def _output_shift(led: Ledger, totals: list[int], s: int, half: int, tl: int) -> tuple[int | None, dict[str, object]]:
    """The output's biased shift (one offset for the three wheels) and whether the torque saturation can act."""
    out_k = max(shift_offset(tb, half, s) for tb in totals) if s > 0 else None
    out_bounds = []
    for i, tb in enumerate(totals):
        if out_k is not None:
            top = tb + half + (1 << out_k)
            led.add(f"w{i}.total+bias", top, f"total + {half} (rounding) + 2^{out_k} (offset), in "
                                             f"[0, 2^{out_k + 1}): shifted as unsigned", biased_width(top))
            ob = shifted_bound(tb, half, s)
            led.add(f"w{i}.out", ob, f"floor((total + {half}) / 2^{s}), |total| {tb}; before saturation")
        else:
            ob = tb
            led.add(f"w{i}.out", ob, "out_shift = 0: the output sum itself; before saturation")
        out_bounds.append(ob)
    top = max(out_bounds)
    return out_k, {"acts": top > tl, "why": (f"|out| <= {top} > tau_limit {tl}: kept" if top > tl else
                                             f"|out| <= {top} <= tau_limit {tl}: never saturates")}
