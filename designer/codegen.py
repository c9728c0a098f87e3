"""Rendering: design.json -> C headers, the C message codec and the DBC.

acados-style: the templates in templates/ carry numbers and dimensions only;
:func:`context` turns design.json into the names and values they print, and
the algorithm stays in the hand-written core (firmware/core). One template is
a code generator instead, and says so: templates/pb_ctrl_step_design.c.j2, the
control step specialised to the design, whose shape (products, widths,
clamps) follows the design's proof; designer/step_codegen.py builds its C
expressions (docs/firmware.md says why it is generated, not hand-written).
Rendering is a pure function of design.json: no date, no path, no
environment, so the same design gives byte-identical files.
"""
from __future__ import annotations

import importlib.resources
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jinja2

from pipebot.designer import generator_stamp, wire
from pipebot.designer.design_file import short_hash
from pipebot.common.errors import UserError
from pipebot.common.fileio import write_atomic
from pipebot.designer.step_codegen import step_context

# What `pipebot generate` writes, and from which template.
OUTPUTS = {
    "pb_design.h": "pb_design.h.j2",
    "pb_messages.h": "pb_messages.h.j2",
    "pb_messages.c": "pb_messages.c.j2",
    "pb_ctrl_step_design.c": "pb_ctrl_step_design.c.j2",
    "pipebot.dbc": "pipebot.dbc.j2",
}


# Control periods between two sends of each cyclic message: the firmware sends TORQUE every period
# and STATUS every 10, COUNTERS, REJECTS and SEQUENCE every 100 (firmware/app/pb_app_period.c, STATUS_EVERY,
# COUNTERS_EVERY); the harness IMU, WHEELS and (lockstep) SYNC every period. hil/links/link_budget.py
# budgets the same rates (tests/test_dbc_attributes.py holds the two equal). A message not named here is
# sent on an event: SETPOINT when the set-point or the mode changes.
SEND_EVERY_PERIODS = {"IMU": 1, "WHEELS": 1, "SYNC": 1, "TORQUE": 1, "STATUS": 10,
                      "COUNTERS": 100, "REJECTS": 100, "SEQUENCE": 100, "GUARDS": 100}


def cycle_times_ms(doc: dict[str, Any]) -> dict[str, int]:
    """Each message's DBC ``GenMsgCycleTime``: its period in whole ms at the design's rate, 0 for an event message.

    A cyclic message's period is rounded to the nearest ms but kept at least 1 (0 would mean "on an
    event"); at 1 kHz every period is exact.
    """
    rate = float(doc["sampled"]["rate_hz"])
    return {m.name: max(1, round(SEND_EVERY_PERIODS[m.name] * 1e3 / rate)) if m.name in SEND_EVERY_PERIODS else 0
            for m in wire.messages(doc)}


@dataclass(frozen=True)
class Macro:
    """One ``#define``: name, C value, and the comment with real value and unit."""

    name: str
    value: str
    comment: str



def comment_safe(text: str, limit: int = 200) -> str:
    """``text`` as it may stand inside a C block comment: printable ASCII, no ``*/``, bounded length.

    The design's source is a user's file path; ``/tmp/x*/y.toml`` must not end the comment early and
    put the rest of the path into the header as code.
    """
    clean = "".join(c if " " <= c <= "~" else "?" for c in text).replace("*/", "*?")
    return clean if len(clean) <= limit else clean[: limit - 3] + "..."

def _num(x: float) -> str:
    """Shortest text that reads back as the same float; integers without a point."""
    return str(int(x)) if float(x).is_integer() else repr(float(x))


def environment() -> jinja2.Environment:
    """The Jinja2 environment over templates/: undefined variables are errors."""
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(template_dir())),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        autoescape=False,
    )
    env.filters["num"] = _num
    return env


def template_dir() -> Path:
    """templates/, installed as the package data ``pipebot_templates`` or beside designer/ in a checkout."""
    return Path(str(importlib.resources.files("pipebot.templates")))


def _q(value: float, quantized: float, unit: str) -> str:
    return f"{value:.10g} {unit}, quantization error {abs(quantized - value):.2e}"


def context(doc: dict[str, Any]) -> dict[str, Any]:
    """Everything the templates print, from design.json alone."""
    fx = doc["fixed_point"]
    f = fx["formats"]
    cfg = doc["inputs"]["config"]
    coeffs = doc["quantization"]["coefficients"]
    pid = fx["pid_coefficients"]
    rate = doc["sampled"]["rate_hz"]
    f_a = f["acc"]["frac_bits"]

    timing = [
        Macro("PB_CONTROL_RATE_HZ", f"{round(rate)}u", f"{rate:g} Hz control rate"),
        Macro("PB_CONTROL_PERIOD_US", f"{round(1e6 / rate)}u", f"T_s = {1e3 / rate:g} ms"),
    ]
    formats = []
    for name in ("phi", "phidot", "psi", "psidot", "omega", "v_ref", "tau", "acc"):
        q = f[name]
        formats.append(Macro(f"PB_{name.upper()}_FRAC", f"{q['frac_bits']}u",
                             f"{q['name']}, {q['word_bits']}-bit, lsb {q['lsb']:.6g}, max {q['max']:.6g}"))
    states = ("phi", "phidot", "psi", "psidot")
    units = ("N*m/rad", "N*m/(rad/s)", "N*m/rad", "N*m/(rad/s)")
    lqr = []
    for i in range(3):
        for j in range(4):
            c = coeffs[f"K[{i}][{j}]"]
            lqr.append(Macro(f"PB_LQR_G{i}{j}", f"({fx['lqr_coefficients'][i][j]})",
                             f"-K[{i}][{j}] = {_q(c['real'], c['quantized'], units[j])}, Q{f_a - f[states[j]]['frac_bits']}"))
    pid_units = {"pv": ("K_p", "N*m/(m/s)"), "pw": ("K_p R", "N*m/(rad/s)"), "iv": ("K_i T_s", "N*m/(m/s)"),
                 "iw": ("K_i T_s R", "N*m/(rad/s)"), "dv": ("K_d/(T_f+T_s) on error", "N*m/(m/s)"),
                 "dw": ("K_d R/(T_f+T_s)", "N*m/(rad/s)")}
    pid_m = []
    for key, (formula, unit) in pid_units.items():
        c = coeffs[f"pid.{key}"]
        pid_m.append(Macro(f"PB_PID_{key.upper()}", f"({pid[key]})", f"{formula} = {_q(c['real'], c['quantized'], unit)}"))
    a = coeffs["pid.a"]
    pid_m += [
        Macro("PB_PID_A", f"({pid['a']})", f"T_f/(T_f+T_s) = {_q(a['real'], a['quantized'], '(1)')}"),
        Macro("PB_PID_A_FRAC", f"{fx['a_frac_bits']}u", "fraction bits of PB_PID_A"),
        Macro("PB_PID_I_LIMIT", f"({pid['i_limit']})", f"|I| <= {cfg['pid']['integrator_limit_Nm']:g} N*m, Q(f_a)"),
        Macro("PB_PID_D_LIMIT", f"({pid['d_limit']})", f"|D| <= {pid['d_limit'] * 2.0 ** -f_a:.6g} N*m (proven bound), Q(f_a)"),
        Macro("PB_TAU_LIMIT", f"({pid['tau_limit']})", f"|tau| <= {pid['tau_limit'] * f['tau']['lsb']:.6g} N*m "
              f"(configured {cfg['control']['torque_limit_Nm']:g}), raw"),
        Macro("PB_OUT_SHIFT", f"{fx['out_shift']}u", "f_a - f_tau"),
        Macro("PB_ROUND_NEAREST", "1u" if fx["rounding"] == "nearest" else "0u", f"rounding: {fx['rounding']}"),
        Macro("PB_DERIV_ON_MEASUREMENT", "1u" if fx["derivative_on_measurement"] else "0u",
              f"derivative on {cfg['pid']['derivative_on']}"),
    ]
    fw = cfg["firmware"]
    supervisor = [
        Macro("PB_WATCHDOG_PERIODS", f"{fw['watchdog_periods']}u", wire.safe_state_rule(doc)),
        Macro("PB_LINK_TIMEOUT_MS", f"{fw['link_timeout_ms']}u", "host port: wall-clock silence -> SAFE"),
        Macro("PB_ANGLE_RAW_LIMIT", f"({wire.angle_fault_limit(doc)})",
              f"|phi|, |psi| <= {cfg['ranges']['angle_rad']:g} rad, the design range (at most the word's top "
              "- 1: a saturated reading is beyond it); |raw| > limit -> FAULT OUT_OF_RANGE"),
        Macro("PB_STAMP_WINDOW", f"{wire.STAMP_WINDOW}u", "a STEP more than this many periods from the last "
              "accepted is rejected (GUARDS.FAR_STEP): pb_app.h, Stamps"),
        Macro("PB_STAMP_RESYNC", f"{wire.STAMP_RESYNC}u", "so many far STEPs in a row, each 1..PB_STAMP_WINDOW "
              "ahead of the one before, are adopted (GUARDS.RESYNCS)"),
    ]
    return {
        "generator": doc["generator"],
        "design_hash": doc["design_hash"],
        "design_hash32": short_hash(doc["design_hash"]),
        "source": comment_safe(doc["inputs"]["source"]),
        "lqr_method": doc["lqr"]["method"],
        "rate_hz": f"{rate:g}",
        "timing": timing, "formats": formats, "lqr": lqr, "pid": pid_m, "supervisor": supervisor,
        "messages": wire.messages(doc),
        "cycle_ms": cycle_times_ms(doc),
        **step_context(doc),  # the specialised step's C expressions (designer/step_codegen.py)
    }


def render(doc: dict[str, Any]) -> dict[str, str]:
    """All generated files as ``name -> text``."""
    env = environment()
    ctx = context(doc)
    return {name: env.get_template(tpl).render(**ctx) for name, tpl in OUTPUTS.items()}


def generate(doc: dict[str, Any], out_dir: str | Path) -> dict[Path, int]:
    """Write every generated file into ``out_dir``.

    Parameters
    ----------
    doc : dict
        A design.json document (checked by :func:`pipebot.designer.design_file.load_design`).
    out_dir : path
        Created if missing; each file is replaced atomically.

    Returns
    -------
    dict
        Each path written and its size in bytes.
    """
    out = Path(out_dir)
    written = {}
    for name, text in render(doc).items():
        path = out / name
        try:
            write_atomic(path, text)
        except OSError as exc:
            raise UserError(f"{path}: cannot write ({exc.strerror or exc.__class__.__name__})") from None
        written[path] = len(text.encode())
    try:
        generator_stamp.stamp(out)  # not in ``written``: the generator's mark, not a source
    except OSError as exc:
        raise UserError(f"{out / generator_stamp.STAMP}: cannot write ({exc.strerror or exc.__class__.__name__})") from None
    return written
