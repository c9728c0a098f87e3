"""Designs beside the paper preset that drive the specialised step down its other paths.

Each changes a few config keys of the ``paper`` preset (designer/config.py);
the comment says which path of templates/pb_ctrl_step_design.c.j2 it takes.
Shared by tests/test_step_plan.py and tests/test_bitexact.py (import it as
``variants``: pytest puts ``tests/`` on ``sys.path``).
"""
from __future__ import annotations

from functools import lru_cache

from pipebot.designer import config
from pipebot.designer.design import Design, make_design

VARIANTS: dict[str, dict[str, dict[str, object]]] = {
    # the preset: nearest rounding, derivative on the measurement, 64-bit LQR and output sums
    "paper": {},
    # floor rounding and the derivative on the error: DV != 0, a v_ref difference in the drive
    "floor_error": {"fixed_point": {"rounding": "floor"}, "pid": {"derivative_on": "error"}},
    # 8-bit words (the step saturates its int16 arguments), everything int32, out_shift 0
    "narrow": {"fixed_point": {"signal_bits": 8, "coeff_bits": 8, "accumulator_bits": 32},
               "control": {"torque_limit_Nm": 0.9}, "pid": {"integrator_limit_Nm": 0.9}},
    # IV = IW = DV = DW = 0 after quantization (no integrator update, no drive), out_shift 0, 64-bit A*D
    "zero_pid": {"fixed_point": {"signal_bits": 8, "coeff_bits": 32, "accumulator_bits": 40},
                 "control": {"torque_limit_Nm": 4.0}, "pid": {"integrator_limit_Nm": 4.0}},
    # 12-bit words, int32 LQR and output sums with a 64-bit filter product, floor rounding
    "mid": {"fixed_point": {"signal_bits": 12, "coeff_bits": 24, "accumulator_bits": 48, "rounding": "floor"}},
    # wheel 3 weighted apart: no zero LQR gain, no wheel mirroring another (each row its own products)
    "asymmetric": {"lqr": {"R": [1.0, 1.0, 2.0]}},
}


@lru_cache(maxsize=None)
def design(name: str) -> Design:
    """The design of variant ``name`` (computed once per test session)."""
    base = config.load(preset="paper")
    raw = {s: dict(v) for s, v in base.values.items()}
    for section, keys in VARIANTS[name].items():
        raw[section].update(keys)
    return make_design(config.validate(raw, f"variant {name}"))
