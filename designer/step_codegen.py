"""The C terms of the step specialised to the design (templates/pb_ctrl_step_design.c.j2).

designer/step_plan.py proves the widths and bounds; this spells the recorded
plan as C for the template: which product uses which variable and gain
macro, and the sums in the plan's order. designer/codegen.py adds it to the
context every template is rendered with.
"""
from __future__ import annotations

import json
import textwrap
from typing import Any

from pipebot.common.errors import UserError

_STATES = ("phi", "phidot", "psi", "psidot")
_INT16 = (-(1 << 15), (1 << 15) - 1)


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
    from pipebot.designer.step_plan import plan_from_doc

    fx = doc["fixed_point"]
    st = fx.get("specialised_step")
    if not isinstance(st, dict):
        raise UserError("design.json has no fixed_point.specialised_step (an older pipebot wrote it); "
                        "rerun `pipebot design`")
    if json.loads(json.dumps(plan_from_doc(fx).as_dict())) != st:
        raise UserError("design.json's fixed_point.specialised_step is not this pipebot's plan for its numbers "
                        "(another version wrote it); rerun `pipebot design`")
    q = st["intermediates"]
    G = fx["lqr_coefficients"]
    pid = fx["pid_coefficients"]
    ws = st["signal_bits"]
    nearest = fx["rounding"] == "nearest"
    saturate = st["input_saturation"]
    used: dict[str, str] = {}  # variable -> initialiser
    negated: list[str] = []
    source = {**{n: f"x[{j}]" for j, n in enumerate(_STATES)}, **{f"om{i}": f"omega[{i}]" for i in range(3)},
              "vr": "v_ref"}
    what = {**source, **{n: f"{source[n]}, {n}" for n in _STATES}}  # the comment beside each input

    def var(name: str) -> str:
        used[name] = f"word_q({source[name]})" if saturate else source[name]
        return name

    def term(macro: str, value: int, name: str, bits: int, sign: int = 1) -> dict[str, str]:
        """``sign * macro * name`` as a product; a 64-bit one with a gain beyond int16 takes -name."""
        if bits == 64 and not _INT16[0] <= value <= _INT16[1]:
            var(name)
            if f"n_{name}" not in used:
                negated.append(name)
            used[f"n_{name}"] = f"-{name}"
            sign = -sign
            name = f"n_{name}"
        else:
            var(name)
        return {"coef": macro if sign > 0 else f"-{macro}", "var": name}

    for i in range(3):
        var(f"om{i}")
    var("vr")

    def pair(key: str, kv: str, kw: str, shared: list[dict[str, Any]]) -> dict[str, Any] | None:
        """P or inc: ``KV v - KW w_i``, with ``KV v`` computed once for all wheels."""
        if key not in q:
            return None
        bits = q[key]["bits"]
        exprs = []
        if pid[kv]:
            shared.append({"var": f"{kv}_v", "bits": bits, "bound": q[f"{kv}*v_ref"]["bound"],
                           "term": term(f"PB_PID_{kv.upper()}", pid[kv], "vr", bits),
                           "what": f"PB_PID_{kv.upper()} v_ref"})
        for i in range(3):
            parts = [f"{kv}_v"] if pid[kv] else []
            if pid[kw]:
                t = term(f"PB_PID_{kw.upper()}", pid[kw], f"om{i}", bits, -1)
                cast = "(int64_t)" if bits == 64 else ""
                mag = t["coef"].lstrip("-")
                op = "-" if t["coef"].startswith("-") else "+"
                parts.append(f"{op} {cast}{mag} * {t['var']}" if parts else
                             f"{'-' if op == '-' else ''}{cast}{mag} * {t['var']}")
            exprs.append(" ".join(parts))
        return {"bits": bits, "bound": q[key]["bound"], "expr": exprs}

    shared: list[dict[str, Any]] = []
    prop = pair("P", "pv", "pw", shared)
    inc = pair("inc", "iv", "iw", shared)

    drive = None
    if "drive" in q:
        bits = q["drive"]["bits"]
        cast = "(int64_t)" if bits == 64 else ""
        exprs = []
        for i in range(3):
            parts = []
            if pid["dv"]:
                parts.append(f"{cast}PB_PID_DV * (vr - w->v_ref_prev)")
            if pid["dw"]:
                parts.append(f"{cast}PB_PID_DW * (w->omega_prev - om{i})")
            exprs.append(" + ".join(parts))
        drive = {"bits": bits, "bound": q["drive"]["bound"], "expr": exprs}
    decay_shift = "A*D+bias" in q
    decay_product = pid["a"] != 0
    d_parts = (["decay"] if decay_product else []) + (["drive"] if drive else [])
    d_clamp = st["clamps"]["derivative"]["acts"]
    d_sum_bits = q["decay+drive"]["bits"]
    d_sum_expr = " + ".join(d_parts) or "0"
    if d_sum_bits == 64 and len(d_parts) == 2 and q["decay"]["bits"] == 32 and drive["bits"] == 32:
        d_sum_expr = "(int64_t)decay + drive"

    def products(i: int, cols: list[int], bits: int) -> str:
        cast = "(int64_t)" if bits == 64 else ""
        return " + ".join(f"{cast}{t['coef']} * {t['var']}"
                          for t in (term(f"PB_LQR_G{i}{j}", G[i][j], _STATES[j], bits) for j in cols))

    mirrors = {m["wheel"]: m for m in st["lqr_mirrors"]}
    bases = {m["from"]: m for m in st["lqr_mirrors"]}
    mirror_asserts = []
    wheels = []
    for i in range(3):
        lqr_bits = q[f"w{i}.L"]["bits"] if f"w{i}.L" in q else 32
        cols = [j for j in range(4) if G[i][j] != 0]
        pre = []
        if i in mirrors:
            m = mirrors[i]
            lqr_expr = f"lqr{m['from']}_same - lqr{m['from']}_opposite"
            mirror_asserts.append({
                "expr": " && ".join(f"PB_LQR_G{i}{j} == {'' if j in m['same'] else '-'}PB_LQR_G{m['from']}{j}"
                                    for j in sorted(m["same"] + m["opposite"])),
                "text": f"wheel {i}'s gains are wheel {m['from']}'s with columns {m['opposite']} negated"})
        elif i in bases:
            m = bases[i]
            for part in ("same", "opposite"):
                pre.append({"var": f"lqr{i}_{part}", "bits": lqr_bits, "expr": products(i, m[part], lqr_bits),
                            "bound": q[f"w{i}.L.{part}"]["bound"],
                            "what": f"L_{i}'s columns {m[part]}, {'equal' if part == 'same' else 'negated'} "
                                    f"in wheel {bases[i]['wheel']}'s gains"})
            lqr_expr = f"lqr{i}_same + lqr{i}_opposite"
        else:
            lqr_expr = products(i, cols, lqr_bits) if cols else ""
        expr, bits = "w->integ", 32
        if inc:
            expr = "integ"
        steps = [("deriv", f"w{i}.I+D")] + ([("prop", f"w{i}.I+D+P")] if prop else []) + \
                ([("lqr", f"w{i}.total")] if lqr_expr else [])
        for addend, name in steps:
            nb = q[name]["bits"]
            if nb == 64 and bits == 32:
                expr = f"(int64_t)({expr})" if " " in expr else f"(int64_t){expr}"
            expr, bits = f"{expr} + {addend}", nb
        total = q[f"w{i}.total"]
        wheels.append({
            "i": i, "lqr_expr": lqr_expr, "pre": pre,
            "lqr_bits": lqr_bits,
            "lqr_bound": q[f"w{i}.L"]["bound"] if lqr_expr else 0,
            "total_expr": expr if total["bits"] == bits else f"(int64_t)({expr})",
            "total_bits": total["bits"], "total_bound": total["bound"],
            "biased_bits": q[f"w{i}.total+bias"]["bits"] if f"w{i}.total+bias" in q else 64,
            "out_bits": q[f"w{i}.out"]["bits"], "out_bound": q[f"w{i}.out"]["bound"],
        })

    s, f_g = fx["out_shift"], fx["a_frac_bits"]
    out_k, decay_k = st["out_offset_log2"], st["decay_offset_log2"]

    def bias(k: int | None, shift: int, biased_bits: int) -> str:
        if k is None:
            return ""
        value = (1 << k) + ((1 << (shift - 1)) if nearest else 0)
        return f"UINT{biased_bits}_C({value})"

    table = []
    for name in st["evaluation_order"]:
        v = q[name]
        biased = name.endswith("+bias")
        table.append({"name": name, "bound": v["bound"], "why": textwrap.wrap(v["why"], 66),
                      "type": f"{'u' if biased else ''}int{v['bits']}"})
    clamp_text = {"integrator": "Integrator clamp", "derivative": "Derivative clamp", "torque": "Torque saturation"}
    word_min, word_max = -(1 << (ws - 1)), (1 << (ws - 1)) - 1
    inputs = [{"var": v, "expr": used[v], "what": what.get(v, f"-{v[2:]}, see Products")}
              for v in [*_STATES, *(f"n_{n}" for n in _STATES), "om0", "om1", "om2",
                        *(f"n_om{i}" for i in range(3)), "vr", "n_vr"] if v in used]
    return {
        "acc_frac": fx["formats"]["acc"]["frac_bits"],
        "signal_bits": ws, "x_max": 1 << (ws - 1), "dx_max": (1 << ws) - 1,
        "input_saturation": saturate, "word_min": word_min, "word_max": word_max,
        "i_limit": pid["i_limit"], "d_limit": pid["d_limit"],
        "table": table,
        "zero_gains": ", ".join(st["zero_gains"]) or "none",
        "clamps": [f"{text}: {st['clamps'][k]['why']}." for k, text in clamp_text.items()],  # not the JSON's order
        "round_nearest": nearest,
        "negated": ", ".join(negated),
        "out_shift": s, "out_k": out_k,
        "out_bias": bias(out_k, s, max((w["biased_bits"] for w in wheels), default=64)),
        "out_unbias": (1 << (out_k - s)) if out_k is not None else 0,
        "a_frac": f_g, "decay_shift": decay_shift, "decay_product": decay_product,
        "decay_k": decay_k,
        "decay_bias": bias(decay_k, f_g, q["A*D+bias"]["bits"]) if decay_shift else "",
        "decay_unbias": (1 << (decay_k - f_g)) if decay_k is not None else 0,
        "decay_bits": q["decay"]["bits"] if "decay" in q else 32,
        "decay_product_bits": q["A*D"]["bits"] if "A*D" in q else 32,
        "decay_biased_bits": q["A*D+bias"]["bits"] if decay_shift else 64,
        "decay_bound": q["decay"]["bound"] if "decay" in q else 0,
        "inputs": inputs, "shared": shared, "wheels": wheels, "mirror_asserts": mirror_asserts,
        "prop": prop, "inc": inc,
        "inc_sum_bits": q["I+inc"]["bits"] if "I+inc" in q else 32,
        "inc_sum_bound": q["I+inc"]["bound"] if "I+inc" in q else 0,
        "drive": drive, "d_clamp": d_clamp, "d_sum_bits": d_sum_bits, "d_sum_expr": d_sum_expr,
        "d_sum_bound": q["decay+drive"]["bound"],
        "tau_clamp": st["clamps"]["torque"]["acts"],
    }
