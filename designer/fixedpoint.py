"""Choice of every number format of the firmware's control step, with proofs of range.

The step (designer/bittrue.py is its exact integer model) computes, for each
wheel i, in one accumulator format ``Q(acc_bits, f_a)``:

    L_i  = sum_j G[i][j] * x_j                      LQR, eq. (6): u = -K x_s
    P_i  = GPV * v_d - GPW * w_i                     K_p e,  e = V_d - R w_i
    I_i  = clamp(I_i + GIV * v_d - GIW * w_i)        K_i T_s e (backward Euler)
    D_i  = clamp((GA * D_i >> f_g) + GDV * dv_d - GDW * dw_i)   derivative, filtered
    tau_i = sat((L_i + P_i + I_i + D_i) >> (f_a - f_tau))

where every input is a raw signal word and every G.. is a coefficient word
``round(real * 2**(f_a - f_input))``: each product lands directly in the
accumulator's format, so the sum needs no alignment shifts.

``f_a`` is the largest value for which every coefficient fits its word and no
intermediate can leave the accumulator for *any* raw inputs (the whole signal
word, not only the design range) and any reachable state. That is a worst-case
proof, not a sampled one: :func:`worst_case` lists each bound.

The two states ``I_i`` and ``D_i`` are stored in 32-bit words, so their clamps
``i_limit`` and ``d_limit`` must be below 2**31. ``d_limit`` is the proven
bound of the filter state, so its clamp never acts on a designed controller;
it is there so that the C core has no overflow for *any* coefficients of its
declared types (a 32-bit coefficient times a 32-bit state is below 2**62).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipebot.designer.config import Config
from pipebot.common.errors import DesignError
from pipebot.designer.pid import PidCoefficients
from pipebot.designer.qformat import QFormat, format_for_range

STATE_INPUTS = ("phi", "phidot", "psi", "psidot")
STATE_WORD_MAX = (1 << 31) - 1  # I_i and D_i are int32 in the core


@dataclass(frozen=True)
class FixedPointDesign:
    """Every integer the firmware's control step uses, and the formats behind them.

    Attributes
    ----------
    formats : dict of QFormat
        ``phi, phidot, psi, psidot, omega, v_ref, tau, acc``.
    lqr : list of list of int
        ``G[i][j] = round(-K[i][j] * 2**(f_a - f_xj))``.
    pid : dict of int
        ``pv, pw, iv, iw, dv, dw, a`` (``a`` in ``Q(coeff_bits, f_g)``),
        ``i_limit`` (accumulator), ``tau_limit`` (raw torque).
    a_frac_bits : int
        ``f_g``, the fraction bits of the filter pole ``a``.
    rounding : str
    derivative_on_measurement : bool
    """

    formats: dict[str, QFormat]
    lqr: list[list[int]]
    pid: dict[str, int]
    a_frac_bits: int
    rounding: str
    derivative_on_measurement: bool
    coeff_bits: int
    bounds: dict[str, int] = field(default_factory=dict)

    @property
    def acc_frac(self) -> int:
        return self.formats["acc"].frac_bits

    @property
    def out_shift(self) -> int:
        return self.acc_frac - self.formats["tau"].frac_bits

    def as_dict(self) -> dict[str, object]:
        return {
            "formats": {k: v.as_dict() for k, v in sorted(self.formats.items())},
            "lqr_coefficients": self.lqr,
            "pid_coefficients": dict(sorted(self.pid.items())),
            "a_frac_bits": self.a_frac_bits,
            "rounding": self.rounding,
            "derivative_on_measurement": self.derivative_on_measurement,
            "coeff_bits": self.coeff_bits,
            "out_shift": self.out_shift,
            "worst_case_abs": dict(sorted(self.bounds.items())),
        }


def signal_formats(cfg: Config) -> dict[str, QFormat]:
    """Formats of the inputs and the output, from the declared ranges."""
    bits = cfg["fixed_point"]["signal_bits"]
    rng = cfg["ranges"]
    want = {
        "phi": ("ranges.angle_rad", rng["angle_rad"]),
        "psi": ("ranges.angle_rad", rng["angle_rad"]),
        "phidot": ("ranges.rate_radps", rng["rate_radps"]),
        "psidot": ("ranges.rate_radps", rng["rate_radps"]),
        "omega": ("ranges.wheel_speed_radps", rng["wheel_speed_radps"]),
        "v_ref": ("ranges.velocity_mps", rng["velocity_mps"]),
        "tau": ("control.torque_limit_Nm", cfg["control"]["torque_limit_Nm"]),
    }
    out = {}
    for name, (key, value) in want.items():
        try:
            out[name] = format_for_range(value, bits)
        except ValueError:
            raise DesignError(f"{key}: {value:g} does not fit a {bits}-bit signal; "
                              "lower it or raise fixed_point.signal_bits") from None
    return out


def _real_coefficients(K: np.ndarray, c: PidCoefficients, radius_m: float) -> dict[str, float]:
    """The real value of each PID coefficient per unit of its input (before scaling)."""
    return {
        "pv": c.kp, "pw": c.kp * radius_m,
        "iv": c.ki_ts, "iw": c.ki_ts * radius_m,
        "dv": 0.0 if c.on_measurement else c.d_gain, "dw": c.d_gain * radius_m,
    }


_PID_INPUT = {"pv": "v_ref", "pw": "omega", "iv": "v_ref", "iw": "omega", "dv": "v_ref", "dw": "omega"}


def _build(cfg: Config, K: np.ndarray, c: PidCoefficients, sig: dict[str, QFormat], f_a: int) -> FixedPointDesign | None:
    fp = cfg["fixed_point"]
    wc, wa, ws = fp["coeff_bits"], fp["accumulator_bits"], fp["signal_bits"]
    cmax = (1 << (wc - 1)) - 1
    acc = QFormat(wa, f_a)
    if f_a < sig["tau"].frac_bits:
        return None

    def coeff(real: float, f_in: int) -> int | None:
        raw = round(real * 2.0 ** (f_a - f_in))
        return raw if abs(raw) <= cmax else None

    lqr = [[coeff(-K[i, j], sig[STATE_INPUTS[j]].frac_bits) for j in range(4)] for i in range(3)]
    real = _real_coefficients(K, c, cfg["robot"]["wheel_radius_m"])
    pid = {k: coeff(v, sig[_PID_INPUT[k]].frac_bits) for k, v in real.items()}
    f_g = wc - 1
    a = round(c.d_pole * 2.0 ** f_g)
    a = min(a, cmax)
    i_limit = round(c.integrator_limit * 2.0 ** f_a)
    tau_limit = min(sig["tau"].to_raw(cfg["control"]["torque_limit_Nm"]), sig["tau"].raw_max)
    if any(v is None for row in lqr for v in row) or any(v is None for v in pid.values()):
        return None
    pid.update(a=a, i_limit=i_limit, tau_limit=tau_limit)
    design = FixedPointDesign({**sig, "acc": acc}, lqr, pid, f_g, fp["rounding"],
                              c.on_measurement, wc)
    bounds = worst_case(design, ws)
    if max(bounds.values()) > acc.raw_max or max(i_limit, bounds["derivative_state"]) > STATE_WORD_MAX:
        return None
    pid["d_limit"] = bounds["derivative_state"]
    return FixedPointDesign(design.formats, lqr, pid, f_g, fp["rounding"], c.on_measurement, wc, bounds)


def worst_case(d: FixedPointDesign, signal_bits: int) -> dict[str, int]:
    """Largest magnitude each intermediate can take, in accumulator LSBs.

    Every raw input may be anywhere in its word (``|x| <= 2**(ws-1)``), and
    a difference of two inputs anywhere in ``2**ws - 1``. The integrator is
    clamped, so ``|I| <= i_limit``; the filter state obeys
    ``|D_k| <= a |D_{k-1}| + 1 + |drive|``, whose fixed point bounds it for
    every k when it starts inside (it starts at 0).
    """
    x = 1 << (signal_bits - 1)
    dx = (1 << signal_bits) - 1
    p = d.pid
    lqr = max(sum(abs(g) * x for g in row) for row in d.lqr)
    prop = (abs(p["pv"]) + abs(p["pw"])) * x
    inc = (abs(p["iv"]) + abs(p["iw"])) * x
    drive = (abs(p["dv"]) + abs(p["dw"])) * dx
    one = 1 << d.a_frac_bits
    # |D| <= (drive + 1) / (1 - a / 2**f_g), rounded up.
    d_state = -(-(drive + 1) * one // max(1, one - p["a"]))
    half = 1 << (d.out_shift - 1) if d.out_shift > 0 else 0
    return {
        "lqr_sum": lqr,
        "proportional": prop,
        "integrator_before_clamp": p["i_limit"] + inc,
        "derivative_state": d_state,
        "derivative_product": p["a"] * d_state + (1 << (d.a_frac_bits - 1)),
        "derivative_sum": ((p["a"] * d_state) >> d.a_frac_bits) + 1 + drive,
        "output_sum": lqr + prop + p["i_limit"] + d_state + half,
    }


def choose(cfg: Config, K: np.ndarray, c: PidCoefficients) -> FixedPointDesign:
    """The design with the most accumulator fraction bits that provably cannot overflow.

    Raises
    ------
    DesignError
        If no accumulator format works; the message names the word lengths.
    """
    sig = signal_formats(cfg)
    wa = cfg["fixed_point"]["accumulator_bits"]
    for f_a in range(wa - 2, -1, -1):
        design = _build(cfg, K, c, sig, f_a)
        if design is not None:
            return design
    raise DesignError(
        "no accumulator format holds every intermediate: raise fixed_point.accumulator_bits "
        "or fixed_point.coeff_bits, or narrow the [ranges]")


def quantization_report(d: FixedPointDesign, K: np.ndarray, c: PidCoefficients,
                        radius_m: float) -> dict[str, object]:
    """Each coefficient's quantization error and the torque error bound it gives.

    The bound is for one control step against the floating-point controller
    fed with the same inputs and state (designer/controller.py), per wheel, N*m:

    * each coefficient error times the largest input it multiplies (the
      whole signal word), summed over the products of that wheel;
    * the filter pole's error times the largest derivative state, plus half an
      accumulator LSB for its rounding;
    * the integrator clamp's rounding (half an accumulator LSB);
    * the output rounding: half a torque LSB (``nearest``) or one (``floor``),
      and the torque limit's rounding, half a torque LSB.

    Saturation and clamping are 1-Lipschitz and add nothing. A conditional
    integration decided differently moves the sum by at most the increment's
    own error, which the sum already counts.
    """
    f = d.formats
    f_a = d.acc_frac
    real = _real_coefficients(K, c, radius_m)
    gains = {}
    per_wheel = np.zeros(3)
    for i in range(3):
        for j, name in enumerate(STATE_INPUTS):
            q = d.lqr[i][j] * 2.0 ** (f[name].frac_bits - f_a)
            err = abs(q - (-K[i, j]))
            gains[f"K[{i}][{j}]"] = {"real": float(-K[i, j]), "quantized": q, "abs_error": err}
            per_wheel[i] += err * f[name].raw_max * f[name].lsb
    pid_err = 0.0
    for name, value in real.items():
        fin = f[_PID_INPUT[name]]
        q = d.pid[name] * 2.0 ** (fin.frac_bits - f_a)
        err = abs(q - value)
        gains[f"pid.{name}"] = {"real": value, "quantized": q, "abs_error": err}
        # derivative inputs are differences: twice the range
        scale = 2.0 if name.startswith("d") else 1.0
        pid_err += err * scale * (fin.raw_max + 1) * fin.lsb
    a_q = d.pid["a"] * 2.0 ** -d.a_frac_bits
    gains["pid.a"] = {"real": c.d_pole, "quantized": a_q, "abs_error": abs(a_q - c.d_pole)}
    acc_lsb = 2.0 ** -f_a
    d_state_max = d.bounds["derivative_state"] * acc_lsb
    pid_err += abs(a_q - c.d_pole) * d_state_max + 0.5 * acc_lsb  # filter
    pid_err += 0.5 * acc_lsb  # integrator clamp rounding
    tau_lsb = f["tau"].lsb
    out_err = (0.5 if d.rounding == "nearest" else 1.0) * tau_lsb + 0.5 * tau_lsb
    bound = per_wheel + pid_err + out_err
    # LQR terms used the raw max; the most negative raw is one LSB larger.
    for i in range(3):
        bound[i] += sum(gains[f"K[{i}][{j}]"]["abs_error"] * f[n].lsb for j, n in enumerate(STATE_INPUTS))
    # An error is the difference of two numbers of order 1-10 and carries
    # about six good digits; printing ten made design.json (and its hash)
    # differ between LAPACK builds in the last digit. Four digits for the
    # errors and six for the bounds are all that is real.
    for g in gains.values():
        g["abs_error"] = _significant(g["abs_error"], 4)
    return {
        "coefficients": gains,
        "torque_error_bound_Nm": [_significant(float(b), 6) for b in bound],
        "output_rounding_Nm": out_err,
    }


def _significant(x: float, digits: int) -> float:
    """``x`` rounded to ``digits`` significant digits."""
    return float(f"{x:.{digits - 1}e}")
