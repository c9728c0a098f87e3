"""The arithmetic plan of the control step specialised to one design, with its proof.

The generic step ``pb_ctrl_step_q`` (firmware/core/pb_control.c) reads its
coefficients at run time and is overflow-free for *any* coefficient of its
types, so it does all its sums in 64 bits. For one design the coefficients
are known, and :func:`designer.fixedpoint.worst_case`'s argument gives the
largest magnitude of every intermediate; this module carries that argument
down to each product and partial sum, in the order the specialised step
(templates/pb_ctrl_step_design.c.j2) evaluates them, and gives each its width:
``int32`` where ``|value| <= 2**31 - 1`` is proven, else ``int64``.

The evaluation, per wheel i (designer/bittrue.py is the same arithmetic in
the generic order; integer addition is exact, so the order changes no bit):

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

The plan is recorded in design.json under ``fixed_point.specialised_step``;
:func:`evaluate` runs the plan's arithmetic in Python integers and records
every intermediate, so tests hold it against :func:`designer.bittrue.step`
and against the bounds with adversarial inputs.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

from pipebot.designer.qformat import QFormat, saturate

if TYPE_CHECKING:  # the plan needs only the design's numbers: no numerics imported here
    from pipebot.designer.fixedpoint import FixedPointDesign

STATE_INPUTS = ("phi", "phidot", "psi", "psidot")

INT32_MAX = (1 << 31) - 1
INT64_MAX = (1 << 63) - 1
UINT32_LIMIT = 1 << 32
WHEELS = 3
C_INPUT_BITS = 16  # the step takes int16_t words


@dataclass(frozen=True)
class Quantity:
    """One intermediate of the step: its proven magnitude bound and its C width."""

    bound: int
    bits: int
    why: str

    def as_dict(self) -> dict[str, object]:
        """``{"bound", "bits", "why"}``, as design.json records it."""
        return {"bound": self.bound, "bits": self.bits, "why": self.why}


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


def _width(bound: int, name: str) -> int:
    if bound > INT64_MAX:
        raise AssertionError(f"{name}: bound {bound} exceeds int64; the fixed-point design is not proven")
    return 32 if bound <= INT32_MAX else 64


def _shift_offset(bound: int, half: int, shift: int) -> int:
    """``k`` with ``2**k > bound + half`` and ``k >= shift``: the offset that makes a floor shift unsigned.

    The biased value is below ``2**(k+1)``, so it must fit 64 bits: ``k <= 63``
    (a proven design's sums are below 2**63, so this holds).
    """
    k = max(shift, (bound + half).bit_length())
    if k > 63:
        raise AssertionError(f"a floor shift of |v| <= {bound} needs an offset of 2^{k}: beyond uint64")
    return k


def _shifted_bound(bound: int, half: int, shift: int) -> int:
    """Largest ``|floor((v + half) / 2**shift)|`` over ``|v| <= bound``."""
    return max((bound + half) >> shift, -((-bound + half) >> shift))


class _Builder:
    """Collects quantities in evaluation order."""

    def __init__(self) -> None:
        self.q: dict[str, Quantity] = {}

    def add(self, name: str, bound: int, why: str, bits: int | None = None) -> Quantity:
        q = Quantity(bound, _width(bound, name) if bits is None else bits, why)
        self.q[name] = q
        return q

    def chain(self, name: str, terms: list[tuple[str, int, str]], why: str, bits: int | None = None) -> Quantity:
        """A sum of products evaluated left to right, int32 only if the whole sum fits (or ``bits``, wider)."""
        total = sum(b for _, b, _ in terms)
        bits = max(bits or 32, _width(total, name))
        for tname, b, twhy in terms:
            self.add(tname, b, f"{twhy}; a term of {name}, so int{bits}", bits)
        return self.add(name, total, f"{why}: the sum of its terms' bounds", bits)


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
        A design from :func:`designer.fixedpoint.choose` (its ``pid`` carries
        ``d_limit``); only its formats, coefficients, rounding and shifts are read.

    Returns
    -------
    StepPlan
    """
    ws = d.formats["phi"].word_bits
    if any(d.formats[n].word_bits != ws for n in (*STATE_INPUTS, "omega", "v_ref")):
        raise AssertionError("every input has the same signal word")
    x_max = 1 << (ws - 1)
    dx_max = (1 << ws) - 1
    p = d.pid
    il, dl, tl = p["i_limit"], p["d_limit"], p["tau_limit"]
    b = _Builder()
    zero = [f"G[{i}][{j}]" for i in range(WHEELS) for j in range(4) if d.lqr[i][j] == 0]
    zero += [k for k in ("pv", "pw", "iv", "iw", "dv", "dw", "a") if p[k] == 0]
    word = f"|word| 2^{ws - 1}"
    diff = f"|difference| 2^{ws} - 1"

    # LQR, eq. (6), per wheel; a wheel mirroring another reuses its column sums
    shares = mirrors(d.lqr)
    base_of = {v["from"]: (k, v) for k, v in shares.items()}
    lqr_bounds = []
    for i in range(WHEELS):
        def term(j: int) -> tuple[str, int, str]:
            return (f"w{i}.G{i}{j}*{STATE_INPUTS[j]}", abs(d.lqr[i][j]) * x_max,
                    f"|G{i}{j}| {abs(d.lqr[i][j])} * {word}")

        cols = [j for j in range(4) if d.lqr[i][j] != 0]
        if i in shares:
            sh = shares[i]
            base = lqr_bounds[sh["from"]]
            b.add(f"w{i}.L", base, f"G{i} is G{sh['from']} with columns {sh['opposite']} negated: L_{i} = "
                                   "same - opposite, no products of its own", b.q[f"w{sh['from']}.L"].bits)
            lqr_bounds.append(base)
        elif i in base_of:
            _, sh = base_of[i]
            total = sum(term(j)[1] for j in cols)
            bits = _width(total, f"w{i}.L")
            same = b.chain(f"w{i}.L.same", [term(j) for j in sh["same"]],
                           f"columns {sh['same']}, equal in G{base_of[i][0]}", bits)
            opp = b.chain(f"w{i}.L.opposite", [term(j) for j in sh["opposite"]],
                          f"columns {sh['opposite']}, negated in G{base_of[i][0]}", bits)
            lqr_bounds.append(b.add(f"w{i}.L", same.bound + opp.bound, f"L_{i} = same + opposite, "
                                                                       f"{len(cols)} nonzero products", bits).bound)
        elif cols:
            lqr_bounds.append(b.chain(f"w{i}.L", [term(j) for j in cols], f"L_{i}, {len(cols)} nonzero products").bound)
        else:
            lqr_bounds.append(0)

    # P and the integrator increment: the v_ref product is shared by the wheels
    def pid_pair(name: str, kv: str, kw: str, what: str) -> int:
        terms = []
        if p[kv]:
            terms.append((f"{kv}*v_ref", abs(p[kv]) * x_max, f"|{kv.upper()}| {abs(p[kv])} * {word}, once for all wheels"))
        if p[kw]:
            terms.append((f"{kw}*omega", abs(p[kw]) * x_max, f"|{kw.upper()}| {abs(p[kw])} * {word}"))
        return b.chain(name, terms, what).bound if terms else 0

    prop = pid_pair("P", "pv", "pw", "P = PV v - PW w_i")
    inc = pid_pair("inc", "iv", "iw", "inc = IV v - IW w_i")
    i_sum = il + inc
    if inc:
        b.add("I+inc", i_sum, f"|I| {il} (i_limit, by induction) + |inc| {inc}; before the clamp")
    clamps: dict[str, dict[str, object]] = {
        "integrator": {"acts": inc > 0, "why": (f"|I + inc| <= {i_sum} > i_limit {il}: kept" if inc else
                                                "IV = IW = 0: I never changes, no update and no clamp")},
    }

    # the derivative filter
    drive_terms = []
    if p["dv"]:
        drive_terms.append(("dv*dv_ref", abs(p["dv"]) * dx_max, f"|DV| {abs(p['dv'])} * {diff}"))
    if p["dw"]:
        drive_terms.append(("dw*domega", abs(p["dw"]) * dx_max, f"|DW| {abs(p['dw'])} * {diff}"))
    drive = b.chain("drive", drive_terms, "drive = DV (v - v_prev) - DW (w_i - w_prev)").bound if drive_terms else 0
    f_g = d.a_frac_bits
    nearest = d.rounding == "nearest"
    half_a = (1 << (f_g - 1)) if nearest and f_g > 0 else 0
    a_prod = abs(p["a"]) * dl
    decay_k = None
    if p["a"]:
        b.add("A*D", a_prod, f"|A| {abs(p['a'])} * |D| {dl} (d_limit, by induction)")
        if f_g > 0:
            decay_k = _shift_offset(a_prod, half_a, f_g)
            top = a_prod + half_a + (1 << decay_k)
            b.add("A*D+bias", top, f"A D + {half_a} (rounding) + 2^{decay_k} (offset), in [0, 2^{decay_k + 1}): "
                                     "shifted as unsigned", 32 if top < UINT32_LIMIT else 64)
            decay = _shifted_bound(a_prod, half_a, f_g)
            b.add("decay", decay, f"floor((A D + {half_a}) / 2^{f_g}), |A D| {a_prod}")
        else:
            decay = a_prod
            b.add("decay", decay, "A_FRAC = 0: the product itself")
    else:
        decay = 0
    d_sum = decay + drive
    b.add("decay+drive", d_sum, f"|decay| {decay} + |drive| {drive}; the new D")
    clamps["derivative"] = {
        "acts": d_sum > dl,
        "why": (f"|decay + drive| <= {d_sum} <= d_limit {dl}: never acts, dropped" if d_sum <= dl else
                f"|decay + drive| <= {d_sum} > d_limit {dl}: kept"),
    }
    d_state = min(d_sum, dl)

    # the output sum: the state terms first (int32 while it fits), then P, then L
    order = ["I", "D"] + (["P"] if prop else []) + ["L"]
    out_q = []
    for i in range(WHEELS):
        acc = il + d_state
        b.add(f"w{i}.I+D", acc, f"|I| {il} + |D| {d_state}")
        names = ["I", "D"]
        if prop:
            acc += prop
            names.append("P")
            b.add(f"w{i}.I+D+P", acc, f"+ |P| {prop}")
        if lqr_bounds[i]:
            acc += lqr_bounds[i]
            names.append("L")
            b.add(f"w{i}.total", acc, f"+ |L_{i}| {lqr_bounds[i]}: the output sum")
        else:
            b.add(f"w{i}.total", acc, f"L_{i} = 0 (every gain of the row is zero): the output sum")
        out_q.append(acc)
    s = d.out_shift
    half = (1 << (s - 1)) if nearest and s > 0 else 0
    out_k = None
    out_bounds = []
    for i in range(WHEELS):
        tb = out_q[i]
        if s > 0:
            out_k = max(out_k or 0, _shift_offset(tb, half, s))
    for i in range(WHEELS):
        tb = out_q[i]
        if s > 0:
            top = tb + half + (1 << out_k)
            b.add(f"w{i}.total+bias", top, f"total + {half} (rounding) + 2^{out_k} (offset), in "
                                             f"[0, 2^{out_k + 1}): shifted as unsigned", 32 if top < UINT32_LIMIT else 64)
            ob = _shifted_bound(tb, half, s)
            b.add(f"w{i}.out", ob, f"floor((total + {half}) / 2^{s}), |total| {tb}; before saturation")
        else:
            ob = tb
            b.add(f"w{i}.out", ob, "out_shift = 0: the output sum itself; before saturation")
        out_bounds.append(ob)
    clamps["torque"] = {
        "acts": max(out_bounds) > tl,
        "why": (f"|out| <= {max(out_bounds)} > tau_limit {tl}: kept" if max(out_bounds) > tl else
                f"|out| <= {max(out_bounds)} <= tau_limit {tl}: never saturates"),
    }
    return StepPlan(b.q, tuple(zero), clamps, ws, out_k, decay_k, s, f_g, half, half_a, order, shares)


# ---- the plan's arithmetic, for tests -------------------------------------------

def _floor_shift(v: int, half: int, shift: int, k: int | None, trace: dict[str, int] | None, name: str) -> int:
    if shift == 0:
        return v
    biased = v + half + (1 << k)
    if biased < 0:
        raise AssertionError(f"{name}: the offset 2^{k} does not make {v} non-negative")
    _see(trace, f"{name}+bias", biased)
    return (biased >> shift) - (1 << (k - shift))


def _see(trace: dict[str, int] | None, name: str, value: int) -> None:
    if trace is not None:
        trace[name] = max(trace.get(name, 0), abs(value))


def evaluate(pl: StepPlan, d: "FixedPointDesign", s: Any, x: list[int], omega: list[int], v_ref: int,
             trace: dict[str, int] | None = None) -> list[int]:
    """One step with the plan's arithmetic (its order, its biased shifts); updates ``s`` like bittrue.step.

    Parameters
    ----------
    pl : StepPlan
    d : FixedPointDesign
    s : designer.bittrue.ControllerState
    x, omega, v_ref : raw inputs, as :func:`designer.bittrue.step`
    trace : dict, optional
        Receives the largest magnitude seen of each plan quantity, under the
        plan's names.

    Returns
    -------
    list of 3 int
        The raw torques.
    """
    p = d.pid
    ws = pl.signal_bits
    lo, hi = -(1 << (ws - 1)), (1 << (ws - 1)) - 1
    x = [min(hi, max(lo, v)) for v in x]
    omega = [min(hi, max(lo, v)) for v in omega]
    v_ref = min(hi, max(lo, v_ref))
    if not s.primed:
        for i, w in enumerate(s.wheels):
            w.omega_prev, w.v_ref_prev = omega[i], v_ref
        s.primed = True
    pv_v, iv_v = p["pv"] * v_ref, p["iv"] * v_ref
    _see(trace, "pv*v_ref", pv_v)
    _see(trace, "iv*v_ref", iv_v)
    taus = []
    parts: dict[int, tuple[int, int]] = {}  # base wheel -> (same, opposite) column sums
    bases = {v["from"]: v for v in pl.mirrors.values()}
    for i, w in enumerate(s.wheels):
        if i in pl.mirrors:
            same, opp = parts[pl.mirrors[i]["from"]]
            lqr = same - opp
            _see(trace, f"w{i}.L", lqr)
        else:
            split = i in bases
            sums = {"same": 0, "opposite": 0}
            lqr = 0
            for j in range(4):
                if d.lqr[i][j]:
                    term = d.lqr[i][j] * x[j]
                    _see(trace, f"w{i}.G{i}{j}*{STATE_INPUTS[j]}", term)
                    if split:
                        group = "same" if j in bases[i]["same"] else "opposite"
                        sums[group] += term
                        _see(trace, f"w{i}.L.{group}", sums[group])
                    lqr += term
                    if not split:
                        _see(trace, f"w{i}.L", lqr)
            if split:
                lqr = sums["same"] + sums["opposite"]
                _see(trace, f"w{i}.L", lqr)
                parts[i] = (sums["same"], sums["opposite"])
        pw_w = p["pw"] * omega[i]
        _see(trace, "pw*omega", pw_w)
        prop = pv_v - pw_w
        _see(trace, "P", pv_v)
        _see(trace, "P", prop)
        iw_w = p["iw"] * omega[i]
        _see(trace, "iw*omega", iw_w)
        inc = iv_v - iw_w
        _see(trace, "inc", iv_v)
        _see(trace, "inc", inc)
        if "inc" in pl.quantities and not w.sat_prev * inc > 0:
            _see(trace, "I+inc", w.integ + inc)
            w.integ = saturate(w.integ + inc, p["i_limit"])
        dvr = p["dv"] * (v_ref - w.v_ref_prev)
        dwo = p["dw"] * (omega[i] - w.omega_prev)
        _see(trace, "dv*dv_ref", dvr)
        _see(trace, "dw*domega", dwo)
        drive = dvr - dwo
        _see(trace, "drive", dvr)
        _see(trace, "drive", drive)
        a_d = p["a"] * w.deriv
        _see(trace, "A*D", a_d)
        if pl.a_frac_bits > 0 and p["a"]:
            decay = _floor_shift(a_d, pl.half_a, pl.a_frac_bits, pl.decay_offset_log2, trace, "A*D")
        elif pl.a_frac_bits > 0:
            decay = 0
        else:
            decay = a_d
        _see(trace, "decay", decay)
        d_new = decay + drive
        _see(trace, "decay+drive", d_new)
        w.deriv = saturate(d_new, p["d_limit"]) if pl.clamps["derivative"]["acts"] else d_new
        acc = w.integ + w.deriv
        _see(trace, f"w{i}.I+D", acc)
        if "P" in pl.order:
            acc += prop
            _see(trace, f"w{i}.I+D+P", acc)
        acc += lqr
        _see(trace, f"w{i}.total", acc)
        out = _floor_shift(acc, pl.half_out, pl.out_shift, pl.out_offset_log2, trace, f"w{i}.total")
        _see(trace, f"w{i}.out", out)
        tl = p["tau_limit"]
        w.sat_prev = 1 if out > tl else -1 if out < -tl else 0
        taus.append(saturate(out, tl))
        w.omega_prev, w.v_ref_prev = omega[i], v_ref
    return taus
