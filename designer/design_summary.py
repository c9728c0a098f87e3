"""The human summary that ``pipebot design`` prints."""
from __future__ import annotations

from typing import Any

import numpy as np

from pipebot.designer.design import Design

STATES = ("phi", "phidot", "psi", "psidot")


def _matrix(m: Any, fmt: str = "{:10.4f}", indent: str = "    ") -> str:
    rows = np.asarray(m, dtype=float) + 0.0  # -0.0 prints as 0.0
    return "\n".join(indent + " ".join(fmt.format(v) for v in row) for row in rows)


def _pole(p: list[float]) -> str:
    re, im = p
    return f"{re:.4g}" if im == 0 else f"{re:.4g}{im:+.4g}j"


def summary(d: Design) -> str:
    """Gains, poles, sampled-loop stability, PID coefficients, formats and error bounds."""
    doc = d.doc
    m, lqr, s, pid, fx, q = (doc[k] for k in ("model", "lqr", "sampled", "pid", "fixed_point", "quantization"))
    cfg = doc["inputs"]["config"]
    lines = [
        f"pipebot design  ({doc['inputs']['source']}, {s['rate_hz']:g} Hz, {lqr['method']})",
        f"design hash {doc['design_hash'][:16]}",
        "",
        f"geometry: D = {cfg['pipe']['diameter_m']:g} m, arm angle {np.degrees(m['arm_angle_rad']):.2f} deg, "
        f"contact offset x_c = {m['contact_offset_m'] * 1000:.1f} mm",
        "A by linearizing eqs. (3)-(4) numerically (eq. 12), rows:  "
        + "  ".join("[" + " ".join(f"{v:g}" for v in row) + "]" for row in m["A_numerical"]),
        "A in closed form, eq. (14), rows:                          "
        + "  ".join("[" + " ".join(f"{v:g}" for v in row) + "]" for row in m["A_closed_form"]),
        "B by linearizing eqs. (3)-(4) numerically (eq. 13):",
        _matrix(m["B_numerical"]),
        "B in closed form, eq. (15) as read (docs/errata.md E2):",
        _matrix(m["B_closed_form"]),
        "largest difference |A,B numerical - closed form|: " + (
            f"{m['max_abs_difference']:.2e}" if m["max_abs_difference"] else "below 1e-10"),
        "",
        "K (u = -K x_s, x_s = [phi phidot psi psidot]):",
        _matrix(lqr["K"]),
        f"closed-loop poles ({lqr['poles_plane']}-plane): " + ", ".join(_pole(p) for p in lqr["poles"]),
        "",
        "sampled loops at the control rate (zero-order hold):",
        f"    stabilizer  spectral radius {s['stabilizer']['spectral_radius']:.6f}, "
        f"stable from {_rate(s['stabilizer']['lowest_stable_rate_hz'])}",
        f"    velocity    spectral radius {s['velocity']['spectral_radius']:.6f}, "
        f"stable from {_rate(s['velocity']['lowest_stable_rate_hz'])}",
        "",
        f"PID per wheel ({pid['method']}, derivative on {pid['derivative_on']}, T_s = {pid['ts_s'] * 1e3:g} ms):",
    ]
    for name, formula in pid["formulas"].items():
        lines.append(f"    {name:7s} = {formula:32s} = {pid[name]:.6g}")
    lines += [f"    |I| <= {pid['integrator_limit_Nm']:g} N*m, |tau| <= {pid['torque_limit_Nm']:g} N*m", "",
              "fixed-point formats:"]
    for name, f in fx["formats"].items():
        lines.append(f"    {name:7s} {f['name']:8s} ({f['word_bits']}-bit, lsb {f['lsb']:.3g}, max {f['max']:.6g})")
    worst = max(fx["worst_case_abs"].values())
    lines.append(f"    worst-case intermediate {worst:.3e} of {2.0 ** (fx['formats']['acc']['word_bits'] - 1):.3e} "
                 "(accumulator limit)")
    kerr = [[q["coefficients"][f"K[{i}][{j}]"]["abs_error"] for j in range(4)] for i in range(3)]
    perr = {k[4:]: v["abs_error"] for k, v in q["coefficients"].items() if k.startswith("pid.")}
    lines += [
        "    gain quantization error |K_q - K|:",
        _matrix(kerr, "{:10.2e}"),
        "    PID coefficient quantization error: " + ", ".join(f"{k} {v:.1e}" for k, v in perr.items()),
        "    torque error bound per step (bit-true vs float): "
        + ", ".join(f"{b * 1e3:.4f}" for b in q["torque_error_bound_Nm"]) + " mN*m",
    ]
    return "\n".join(lines)


def _rate(hz: float | None) -> str:
    return "no rate (unstable at every rate searched)" if hz is None else f"{hz:.2f} Hz"
