"""The code generator of the specialised step: design.json's plan spelled as the C of pb_ctrl_step_design.c.

Every other template carries numbers and dimensions only (designer/codegen.py).
This one, templates/pb_ctrl_step_design.c.j2, is a code generator: the step's
shape follows the design (which products exist, which sums are int32 and
which int64, which clamps are proven never to act, which wheel reuses
another's column sums), so its context holds C expressions, built here by
the small functions below, one part of the step each. designer/step_plan.py
proves the widths and bounds; this only spells the recorded plan as C: which
product uses which variable and gain macro, and the sums in the plan's
order. Why a generator and not hand-written C: docs/firmware.md, "Why a
code generator".
"""
from __future__ import annotations

import json
import textwrap
from typing import Any

from pipebot.common.errors import UserError

_STATES = ("phi", "phidot", "psi", "psidot")
_INT16 = (-(1 << 15), (1 << 15) - 1)
# the step's arguments: each input variable, what it reads, the comment beside it, the order they are declared in
_SOURCE = {**{n: f"x[{j}]" for j, n in enumerate(_STATES)}, **{f"om{i}": f"omega[{i}]" for i in range(3)},
           "vr": "v_ref"}
_WHAT = {**_SOURCE, **{n: f"{_SOURCE[n]}, {n}" for n in _STATES}}
_ORDER = [*_STATES, *(f"n_{n}" for n in _STATES), "om0", "om1", "om2", *(f"n_om{i}" for i in range(3)), "vr", "n_vr"]
_CLAMP_TEXT = {"integrator": "Integrator clamp", "derivative": "Derivative clamp", "torque": "Torque saturation"}


def step_context(doc: dict[str, Any]) -> dict[str, Any]:
    """What templates/pb_ctrl_step_design.c.j2 prints: the plan of design.json as C terms.

    The widths and bounds are ``fixed_point.specialised_step`` (designer/step_plan.py);
    this only spells them as C: which product uses which variable and gain
    macro, and the sums in the plan's order.

    Raises
    ------
    UserError
        When design.json has no plan, or one that is not what this pipebot's
        designer/step_plan.py derives from the same numbers (another version
        wrote it): the step would not be what the record claims.
    """
    fx = doc["fixed_point"]
    st = _checked_plan(fx)
    q = st["intermediates"]
    pid = fx["pid_coefficients"]
    ops = _Operands(st["input_saturation"])
    for i in range(3):
        ops.var(f"om{i}")
    ops.var("vr")
    shared: list[dict[str, Any]] = []  # the v_ref products, computed once for all wheels
    prop = _pid_pair(ops, q, pid, "P", "pv", "pw", shared)
    inc = _pid_pair(ops, q, pid, "inc", "iv", "iw", shared)
    drive = _drive(q, pid)
    mirrors = {m["wheel"]: m for m in st["lqr_mirrors"]}
    bases = {m["from"]: m for m in st["lqr_mirrors"]}
    wheels = [_wheel(ops, q, fx["lqr_coefficients"], i, mirrors, bases, bool(inc), bool(prop)) for i in range(3)]
    ws = st["signal_bits"]
    return {
        **_proof_header(fx, st),
        "signal_bits": ws, "x_max": 1 << (ws - 1), "dx_max": (1 << ws) - 1,
        "input_saturation": ops.saturate, "word_min": -(1 << (ws - 1)), "word_max": (1 << (ws - 1)) - 1,
        "negated": ", ".join(ops.negated),
        **_shift_constants(fx, st, wheels),
        "inputs": ops.declarations(), "shared": shared, "wheels": wheels,
        "mirror_asserts": [w["mirror_assert"] for w in wheels if w["mirror_assert"]],
        "prop": prop, "inc": inc,
        "inc_sum_bits": q["I+inc"]["bits"] if "I+inc" in q else 32,
        "inc_sum_bound": q["I+inc"]["bound"] if "I+inc" in q else 0,
        "drive": drive, **_derivative_update(q, st, pid, drive),
        "tau_clamp": st["clamps"]["torque"]["acts"],
    }


def _checked_plan(fx: dict[str, Any]) -> dict[str, Any]:
    """design.json's ``specialised_step``, refused unless it is this pipebot's plan for the same numbers."""
    from pipebot.designer.step_plan import plan_from_doc

    st = fx.get("specialised_step")
    if not isinstance(st, dict):
        raise UserError("design.json has no fixed_point.specialised_step (an older pipebot wrote it); "
                        "rerun `pipebot design`")
    if json.loads(json.dumps(plan_from_doc(fx).as_dict())) != st:
        raise UserError("design.json's fixed_point.specialised_step is not this pipebot's plan for its numbers "
                        "(another version wrote it); rerun `pipebot design`")
    return st


class _Operands:
    """The step's input variables: each argument read once (saturated to the word when ``ws < 16``).

    A 64-bit product whose gain is beyond int16 takes the negated input and
    the negated gain (``-G * -x``): an int32 operand that is not a plain
    conversion from int16 lets gcc use one 32x32->64 multiply(-accumulate)
    instead of synthesising the product from shifts and adds.
    """

    def __init__(self, saturate: bool) -> None:
        self.saturate = saturate
        self.used: dict[str, str] = {}  # variable -> initialiser
        self.negated: list[str] = []    # inputs negated for a product, in the order first needed

    def var(self, name: str) -> str:
        """The variable of input ``name``, declared."""
        self.used[name] = f"word_q({_SOURCE[name]})" if self.saturate else _SOURCE[name]
        return name

    def term(self, macro: str, value: int, name: str, bits: int, sign: int = 1) -> dict[str, str]:
        """``sign * macro * name`` as a product: ``{"coef", "var"}``; a 64-bit one with a gain beyond int16 takes -name."""
        self.var(name)
        if bits == 64 and not _INT16[0] <= value <= _INT16[1]:
            if f"n_{name}" not in self.used:
                self.negated.append(name)
            self.used[f"n_{name}"] = f"-{name}"
            sign = -sign
            name = f"n_{name}"
        return {"coef": macro if sign > 0 else f"-{macro}", "var": name}

    def declarations(self) -> list[dict[str, str]]:
        """The ``const int32_t`` inputs the step declares, in a fixed order."""
        return [{"var": v, "expr": self.used[v], "what": _WHAT.get(v, f"-{v[2:]}, see Products")}
                for v in _ORDER if v in self.used]


def _cast(bits: int) -> str:
    return "(int64_t)" if bits == 64 else ""


def _pid_pair(ops: _Operands, q: dict[str, Any], pid: dict[str, int], key: str, kv: str, kw: str,
              shared: list[dict[str, Any]]) -> dict[str, Any] | None:
    """P or inc: ``KV v - KW w_i``, with ``KV v`` computed once for all wheels (appended to ``shared``)."""
    if key not in q:
        return None
    bits = q[key]["bits"]
    if pid[kv]:
        shared.append({"var": f"{kv}_v", "bits": bits, "bound": q[f"{kv}*v_ref"]["bound"],
                       "term": ops.term(f"PB_PID_{kv.upper()}", pid[kv], "vr", bits),
                       "what": f"PB_PID_{kv.upper()} v_ref"})
    exprs = []
    for i in range(3):
        parts = [f"{kv}_v"] if pid[kv] else []
        if pid[kw]:
            t = ops.term(f"PB_PID_{kw.upper()}", pid[kw], f"om{i}", bits, -1)
            mag = t["coef"].lstrip("-")
            minus = t["coef"].startswith("-")
            if parts:
                parts.append(f"{'-' if minus else '+'} {_cast(bits)}{mag} * {t['var']}")
            else:
                parts.append(f"{'-' if minus else ''}{_cast(bits)}{mag} * {t['var']}")
        exprs.append(" ".join(parts))
    return {"bits": bits, "bound": q[key]["bound"], "expr": exprs}


def _drive(q: dict[str, Any], pid: dict[str, int]) -> dict[str, Any] | None:
    """The derivative's drive, ``DV (v - v_prev) + DW (w_prev - w_i)``, per wheel."""
    if "drive" not in q:
        return None
    bits = q["drive"]["bits"]
    exprs = []
    for i in range(3):
        parts = []
        if pid["dv"]:
            parts.append(f"{_cast(bits)}PB_PID_DV * (vr - w->v_ref_prev)")
        if pid["dw"]:
            parts.append(f"{_cast(bits)}PB_PID_DW * (w->omega_prev - om{i})")
        exprs.append(" + ".join(parts))
    return {"bits": bits, "bound": q["drive"]["bound"], "expr": exprs}


def _derivative_update(q: dict[str, Any], st: dict[str, Any], pid: dict[str, int],
                       drive: dict[str, Any] | None) -> dict[str, Any]:
    """The new D, ``decay + drive``: the decay's widths, the sum's expression and width, whether its clamp stays."""
    parts = (["decay"] if pid["a"] != 0 else []) + (["drive"] if drive else [])
    bits = q["decay+drive"]["bits"]
    expr = " + ".join(parts) or "0"
    if bits == 64 and len(parts) == 2 and q["decay"]["bits"] == 32 and drive["bits"] == 32:
        expr = "(int64_t)decay + drive"
    return {"decay_product": pid["a"] != 0,
            "decay_bits": q["decay"]["bits"] if "decay" in q else 32,
            "decay_product_bits": q["A*D"]["bits"] if "A*D" in q else 32,
            "decay_bound": q["decay"]["bound"] if "decay" in q else 0,
            "d_clamp": st["clamps"]["derivative"]["acts"], "d_sum_bits": bits, "d_sum_expr": expr,
            "d_sum_bound": q["decay+drive"]["bound"]}


def _products(ops: _Operands, G: list[list[int]], i: int, cols: list[int], bits: int) -> str:
    """``G[i][j] x_j`` over ``cols``, summed left to right."""
    return " + ".join(f"{_cast(bits)}{t['coef']} * {t['var']}"
                      for t in (ops.term(f"PB_LQR_G{i}{j}", G[i][j], _STATES[j], bits) for j in cols))


def _lqr(ops: _Operands, q: dict[str, Any], G: list[list[int]], i: int, mirrors: dict[int, dict[str, Any]],
         bases: dict[int, dict[str, Any]], bits: int) -> tuple[str, list[dict[str, Any]], dict[str, str] | None]:
    """Wheel i's ``L``: (its expression, the column sums computed before it, the mirror's ``_Static_assert``)."""
    if i in mirrors:  # no products of its own: its base's column sums
        m = mirrors[i]
        check = {"expr": " && ".join(f"PB_LQR_G{i}{j} == {'' if j in m['same'] else '-'}PB_LQR_G{m['from']}{j}"
                                     for j in sorted(m["same"] + m["opposite"])),
                 "text": f"wheel {i}'s gains are wheel {m['from']}'s with columns {m['opposite']} negated"}
        return f"lqr{m['from']}_same - lqr{m['from']}_opposite", [], check
    if i in bases:  # a mirror's base: its two column sums, kept for the mirror
        m = bases[i]
        pre = [{"var": f"lqr{i}_{part}", "bits": bits, "expr": _products(ops, G, i, m[part], bits),
                "bound": q[f"w{i}.L.{part}"]["bound"],
                "what": f"L_{i}'s columns {m[part]}, {'equal' if part == 'same' else 'negated'} "
                        f"in wheel {m['wheel']}'s gains"} for part in ("same", "opposite")]
        return f"lqr{i}_same + lqr{i}_opposite", pre, None
    cols = [j for j in range(4) if G[i][j] != 0]
    return (_products(ops, G, i, cols, bits) if cols else ""), [], None


def _output_sum(q: dict[str, Any], i: int, has_inc: bool, has_prop: bool, has_lqr: bool) -> str:
    """``total = I + D (+ P) (+ L)``, left to right, widened to int64 at the first partial sum the plan makes int64."""
    expr, bits = ("integ" if has_inc else "w->integ"), 32
    steps = [("deriv", f"w{i}.I+D")] + ([("prop", f"w{i}.I+D+P")] if has_prop else []) + \
            ([("lqr", f"w{i}.total")] if has_lqr else [])
    for addend, name in steps:
        nb = q[name]["bits"]
        if nb == 64 and bits == 32:
            expr = f"(int64_t)({expr})" if " " in expr else f"(int64_t){expr}"
        expr, bits = f"{expr} + {addend}", nb
    return expr if q[f"w{i}.total"]["bits"] == bits else f"(int64_t)({expr})"


def _wheel(ops: _Operands, q: dict[str, Any], G: list[list[int]], i: int, mirrors: dict[int, dict[str, Any]],
           bases: dict[int, dict[str, Any]], has_inc: bool, has_prop: bool) -> dict[str, Any]:
    """What the template prints for wheel i: its LQR sum, output sum and output widths."""
    lqr_bits = q[f"w{i}.L"]["bits"] if f"w{i}.L" in q else 32
    lqr_expr, pre, check = _lqr(ops, q, G, i, mirrors, bases, lqr_bits)
    total = q[f"w{i}.total"]
    return {
        "i": i, "lqr_expr": lqr_expr, "pre": pre, "lqr_bits": lqr_bits,
        "lqr_bound": q[f"w{i}.L"]["bound"] if lqr_expr else 0,
        "total_expr": _output_sum(q, i, has_inc, has_prop, bool(lqr_expr)),
        "total_bits": total["bits"], "total_bound": total["bound"],
        "biased_bits": q[f"w{i}.total+bias"]["bits"] if f"w{i}.total+bias" in q else 64,
        "out_bits": q[f"w{i}.out"]["bits"], "out_bound": q[f"w{i}.out"]["bound"],
        "mirror_assert": check,
    }


def _bias(k: int | None, shift: int, nearest: bool, biased_bits: int) -> str:
    """The constant of a biased floor shift: the offset ``2^k``, plus the rounding half to nearest."""
    if k is None:
        return ""
    return f"UINT{biased_bits}_C({(1 << k) + ((1 << (shift - 1)) if nearest else 0)})"


def _shift_constants(fx: dict[str, Any], st: dict[str, Any], wheels: list[dict[str, Any]]) -> dict[str, Any]:
    """The two biased shifts' constants: the output's (``OUT_BIAS``) and the decay's (``DECAY_BIAS``)."""
    q = st["intermediates"]
    nearest = fx["rounding"] == "nearest"
    s, f_g = fx["out_shift"], fx["a_frac_bits"]
    out_k, decay_k = st["out_offset_log2"], st["decay_offset_log2"]
    decay_shift = "A*D+bias" in q
    return {
        "round_nearest": nearest,
        "out_shift": s, "out_k": out_k,
        "out_bias": _bias(out_k, s, nearest, max((w["biased_bits"] for w in wheels), default=64)),
        "out_unbias": (1 << (out_k - s)) if out_k is not None else 0,
        "a_frac": f_g, "decay_shift": decay_shift, "decay_k": decay_k,
        "decay_bias": _bias(decay_k, f_g, nearest, q["A*D+bias"]["bits"]) if decay_shift else "",
        "decay_unbias": (1 << (decay_k - f_g)) if decay_k is not None else 0,
        "decay_biased_bits": q["A*D+bias"]["bits"] if decay_shift else 64,
    }


def _proof_header(fx: dict[str, Any], st: dict[str, Any]) -> dict[str, Any]:
    """The header comment's proof: one table row per intermediate, the zero gains, each clamp's reason."""
    q = st["intermediates"]
    table = [{"name": name, "bound": q[name]["bound"], "why": textwrap.wrap(q[name]["why"], 66),
              "type": f"{'u' if name.endswith('+bias') else ''}int{q[name]['bits']}"}
             for name in st["evaluation_order"]]
    pid = fx["pid_coefficients"]
    return {
        "acc_frac": fx["formats"]["acc"]["frac_bits"],
        "i_limit": pid["i_limit"], "d_limit": pid["d_limit"],
        "table": table,
        "zero_gains": ", ".join(st["zero_gains"]) or "none",
        "clamps": [f"{text}: {st['clamps'][k]['why']}." for k, text in _CLAMP_TEXT.items()],  # not the JSON's order
    }
