"""The whole design: config -> model -> A, B -> K -> PID -> fixed point -> design.json.

:func:`make_design` runs every step and returns one JSON-ready dictionary
(with its hash); everything downstream (templates, firmware, HIL) reads that
dictionary and nothing else.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pipebot import __version__
from pipebot.designer.config import Config
from pipebot.designer.design_file import SCHEMA_VERSION, design_hash
from pipebot.designer.fixedpoint import FixedPointDesign, choose, quantization_report
from pipebot.designer.linearize import closed_form_ab, numerical_ab
from pipebot.common.errors import DesignError
from pipebot.designer.lqr import LqrResult, continuous_lqr, discrete_lqr
from pipebot.designer.model import RobotParams
from pipebot.designer.pid import PidCoefficients, discretize, velocity_loop_matrix
from pipebot.designer.sampled import lowest_stable_rate, lqr_loop, spectral_radius
from pipebot.designer.step_plan import plan as step_plan

# Floats in design.json carry 10 significant digits and anything below
# 1e-10 in magnitude is zero (every quantity here is a gain, pole or
# coefficient of order 1e-4 or more): enough for every result, and robust to
# last-bit differences between LAPACK and libm builds (a structural zero of K
# comes out as +-3e-15), so the same design hashes and renders the same on
# every machine.
_DIGITS = 10
_ZERO = 1e-10


@dataclass(frozen=True)
class Design:
    """A finished design: the JSON document and the objects behind it."""

    doc: dict[str, Any]
    params: RobotParams
    lqr: LqrResult
    pid: PidCoefficients
    fixed: FixedPointDesign

    @property
    def hash(self) -> str:
        return self.doc["design_hash"]


def _clean(obj: Any) -> Any:
    """Make ``obj`` JSON-ready: arrays to lists, floats to 12 digits, -0.0 to 0.0."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return 0.0 if abs(v) < _ZERO else float(f"{v:.{_DIGITS}g}")
    if isinstance(obj, complex):
        return [_clean(obj.real), _clean(obj.imag)]
    return obj


def _check_finite(obj: Any, where: str) -> None:
    """Refuse a design holding inf or NaN (json.dumps would write ``NaN``, which is not JSON, into design.json)."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            _check_finite(v, f"{where}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _check_finite(v, f"{where}[{i}]")
    elif isinstance(obj, float) and not np.isfinite(obj):
        raise DesignError(f"{where} came out {obj!r}: some config value is too extreme for the model")


def _radius(r: float) -> str:
    """A spectral radius for a message: 4 decimals, or 4 digits when it is huge (``pid.kp = 1e300``)."""
    return f"{r:.4f}" if abs(r) < 1e4 else f"{r:.4g}"


def _poles(values: np.ndarray) -> list[list[float]]:
    """Poles as sorted ``[re, im]`` pairs (JSON has no complex numbers)."""
    vals = sorted(np.asarray(values, dtype=complex), key=lambda z: (round(z.real, 9), round(z.imag, 9)))
    return [[z.real, z.imag] for z in vals]


def make_design(cfg: Config, discrete: bool = False) -> Design:
    """Run the designer on a validated config.

    Parameters
    ----------
    cfg : Config
    discrete : bool
        Design K with ``dlqr`` on the ZOH plant at the control rate instead of
        the continuous ``lqr`` of the paper.

    Raises
    ------
    DesignError
        When the loop sampled at the control rate is unstable, when (A, B) is
        not controllable, or when no fixed-point format fits.
    """
    params = RobotParams.from_config(cfg)
    rate = cfg["control"]["rate_hz"]
    ts = 1.0 / rate
    a_num, b_num = numerical_ab(params)
    a_cf, b_cf = closed_form_ab(params)
    lqr = discrete_lqr(a_num, b_num, cfg.Q, cfg.R, ts) if discrete else continuous_lqr(a_num, b_num, cfg.Q, cfg.R)
    K = lqr.K

    at_rate = lqr_loop(a_num, b_num, K, rate)
    lqr_min = lowest_stable_rate(lambda f: lqr_loop(a_num, b_num, K, f).spectral_radius)
    if not at_rate.stable:
        hint = f"it is stable from {lqr_min:.2f} Hz: raise --rate to at least that, or use --discrete" \
            if lqr_min else "it is unstable at every rate: change lqr.Q or lqr.R"
        raise DesignError(f"the sampled stabilizer loop is unstable at {rate:g} Hz "
                          f"(spectral radius {_radius(at_rate.spectral_radius)}); {hint}")

    pid = discretize(cfg)
    plant_gain = 3.0 / (params.mass_kg * params.wheel_radius_m)
    vel_radius = spectral_radius(velocity_loop_matrix(pid, plant_gain))
    vel_min = lowest_stable_rate(lambda f: spectral_radius(velocity_loop_matrix(discretize(cfg, f), plant_gain)))
    if vel_radius >= 1.0:
        hint = f"it is stable from {vel_min:.2f} Hz: raise --rate to at least that" if vel_min \
            else "it is unstable at every rate"
        raise DesignError(f"the sampled velocity loop is unstable at {rate:g} Hz (spectral radius "
                          f"{_radius(vel_radius)}); {hint}, or lower pid.kp, pid.ki, pid.kd")

    fixed = choose(cfg, K, pid)
    quant = quantization_report(fixed, K, pid, params.wheel_radius_m)

    doc = _clean({
        "schema_version": SCHEMA_VERSION,
        "generator": f"pipebot {__version__}",
        "inputs": {"config": cfg.values, "source": cfg.source, "discrete": discrete},
        "model": {
            "arm_angle_rad": params.arm_angle_rad,
            "contact_offset_m": params.contact_offset_m,
            "contact_points_body_m": params.contact_points_body(),
            "A_numerical": a_num, "B_numerical": b_num,
            "A_closed_form": a_cf, "B_closed_form": b_cf,
            "max_abs_difference": float(max(np.abs(a_num - a_cf).max(), np.abs(b_num - b_cf).max())),
        },
        "lqr": {
            "method": "dlqr (ZOH at control rate)" if discrete else "lqr (continuous)",
            "K": K, "P": lqr.P,
            "poles": _poles(lqr.poles),
            "poles_plane": "z" if discrete else "s",
        },
        "sampled": {
            "rate_hz": rate,
            "stabilizer": {"spectral_radius": at_rate.spectral_radius, "poles_z": _poles(at_rate.poles),
                           "lowest_stable_rate_hz": lqr_min},
            "velocity": {"spectral_radius": vel_radius, "plant_gain_mps2_per_Nm": plant_gain,
                         "lowest_stable_rate_hz": vel_min},
        },
        "pid": {
            "ts_s": pid.ts, "kp": pid.kp, "ki_ts": pid.ki_ts, "d_pole": pid.d_pole, "d_gain": pid.d_gain,
            "derivative_on": cfg["pid"]["derivative_on"], "integrator_limit_Nm": pid.integrator_limit,
            "torque_limit_Nm": cfg["control"]["torque_limit_Nm"],
            "formulas": pid.formulas(), "method": "backward Euler",
        },
        # the specialised step's widths and proofs (templates/pb_ctrl_step_design.c.j2)
        "fixed_point": {**fixed.as_dict(), "specialised_step": step_plan(fixed).as_dict()},
        "quantization": quant,
    })
    _check_finite(doc, "design")
    doc["design_hash"] = design_hash(doc)
    return Design(doc, params, lqr, pid, fixed)
