"""pipebot's controller as a CMSIS-DSP user would build it: its numbers, and a bit-true model.

The C is cl_ctrl.c with cl_mat_vec_mult_q31.c and cl_pid_q31.h (this
folder): re-implementations, from CMSIS-DSP's documented algorithms, of
``arm_mat_vec_mult_q31`` and ``arm_pid_q31`` (CMSIS-DSP, commit ec1bb75:
Include/dsp/controller_functions.h, Source/MatrixFunctions/arm_mat_vec_mult_q31.c;
https://arm-software.github.io/CMSIS_5/DSP/html/group__PID.html and
group__MatrixVectMult.html). This module

- chooses the q31 scales from the design (:func:`scales`) and renders them
  as ``cl_design.h`` (:func:`render_header`, written to a build folder);
- models the C step bit for bit (:class:`CmsisLikeController`), and splits
  each torque into the terms it is made of, beside pipebot's own
  (:func:`breakdown`), so that a difference in torque can be traced to
  where it comes from.

Scales. Every input word becomes a q31 fraction of its format's full scale
(``x * 2^16``). The stabilizer's output u and the PIDs' output y are q31
fractions of the same torque full scale ``2^su`` N*m, su the smallest for
which no row of ``M x`` can leave [-1, 1) for any input words (CMSIS's
advice: scale so the 2.62 accumulator cannot overflow); the velocity error
is a q31 fraction of ``2^se`` m/s, se the smallest for which
``|V_d| + R |w|`` fits. M holds pipebot's quantized gains exactly
(``M = G * 2^(46 - f_a - su)``), and Kp and Ki are pipebot's quantized
``K_p`` and ``K_i T_s`` exactly, so that a torque difference comes from
the algorithm and its arithmetic, not from other coefficients. Kd is the
unfiltered ``K_d / T_s`` that ``arm_pid_q31``'s form needs (it has no
filter), R the wheel radius of the config.
"""
from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from typing import Any

Q31_MIN, Q31_MAX = -(1 << 31), (1 << 31) - 1
Q63_MIN, Q63_MAX = -(1 << 63), (1 << 63) - 1
INPUTS = ("phi", "phidot", "psi", "psidot")


def wrap32(v: int) -> int:
    """The low 32 bits as a signed number: CMSIS's ``(q31_t)`` cast."""
    return ((v + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)


def clip31(v: int) -> int:
    """CMSIS's clip_q63_to_q31."""
    return max(Q31_MIN, min(Q31_MAX, v))


def _pow2_exp(x: Fraction) -> int:
    """Smallest integer n with x < 2^n (x > 0)."""
    n = 0
    while Fraction(2) ** n <= x:
        n += 1
    while n > -64 and Fraction(2) ** (n - 1) > x:
        n -= 1
    return n


def _times_pow2(v: int, e: int) -> int:
    """v * 2^e, rounded to nearest when e < 0 (then not exact)."""
    return v << e if e >= 0 else int((Fraction(v, 1 << -e) + Fraction(1, 2)) // 1)


@dataclass(frozen=True)
class Scales:
    """The numbers of cl_design.h, with the exponents they come from."""

    su: int                   # u, y: q31 of 2^su N*m
    se: int                   # e: q31 of 2^se m/s
    m: list[list[int]]        # 3 x 4, q31
    m_exact: bool             # M is pipebot's quantized gains exactly
    kp: int
    ki: int
    kd: int
    r_q31: int
    v_scale: int              # v_ref word -> q31 of 2^se m/s
    out_shift: int            # q31 of 2^su N*m -> raw torque
    tau_limit: int
    f_a: int
    p_out_shift: int          # pipebot's f_a - f_tau

    @property
    def a(self) -> tuple[int, int, int]:
        """arm_pid_init_q31's A0, A1, A2 (saturating)."""
        return (clip31(clip31(self.kp + self.ki) + self.kd), -clip31(clip31(self.kd + self.kd) + self.kp), self.kd)


def scales(doc: dict[str, Any]) -> Scales:
    """The CMSIS-style scales and coefficients for a design document (design.json).

    Raises
    ------
    ValueError
        When a coefficient does not fit q31 at the chosen scales (another
        design could need a post-shift, which the CMSIS functions do not have).
    """
    fp = doc["fixed_point"]
    cfg = doc["inputs"]["config"]
    fmt = fp["formats"]
    f_a = fmt["acc"]["frac_bits"]
    f_v, f_w, f_tau = fmt["v_ref"]["frac_bits"], fmt["omega"]["frac_bits"], fmt["tau"]["frac_bits"]
    word = {n: fmt[n]["word_bits"] for n in (*INPUTS, "omega", "v_ref")}
    if set(word.values()) != {16}:
        raise ValueError("the CMSIS-style step takes 16-bit input words")
    g = fp["lqr_coefficients"]
    pid = fp["pid_coefficients"]
    # real full scale of each input word: 2^(15 - f)
    rows = [sum(Fraction(abs(g[i][j]), 1 << (f_a - fmt[n]["frac_bits"])) * Fraction(2) ** (15 - fmt[n]["frac_bits"])
                for j, n in enumerate(INPUTS)) for i in range(3)]
    su = _pow2_exp(max(rows))
    radius = Fraction(cfg["robot"]["wheel_radius_m"]).limit_denominator(1 << 40)
    e_max = Fraction(2) ** (15 - f_v) + radius * Fraction(2) ** (15 - f_w)
    se = _pow2_exp(e_max)
    e_m = 46 - f_a - su
    m = [[_times_pow2(v, e_m) for v in row] for row in g]
    e_pid = 31 + se - su - (f_a - f_v)  # pipebot's pv, iv are per v_ref LSB in Q(f_a)
    kp, ki = _times_pow2(pid["pv"], e_pid), _times_pow2(pid["iv"], e_pid)
    kd_real = Fraction(cfg["pid"]["kd"]).limit_denominator(1 << 40) / Fraction(doc["pid"]["ts_s"]).limit_denominator(1 << 40)
    kd = int(kd_real * Fraction(2) ** (31 + se - su) + Fraction(1, 2))
    r_q31 = int(radius * Fraction(2) ** (15 - f_w - se + 31) + Fraction(1, 2))
    v_exp = 31 - f_v - se
    out_shift = 31 - su - f_tau
    if v_exp < 0 or out_shift < 0:
        raise ValueError(f"scales out of reach: v_ref shift {v_exp}, output shift {out_shift}")
    s = Scales(su, se, m, e_m >= 0, kp, ki, kd, r_q31, 1 << v_exp, out_shift, pid["tau_limit"], f_a,
               fp["out_shift"])
    for name, v in [("M", max(abs(c) for row in m for c in row)), ("Kp", kp), ("Ki", ki), ("Kd", kd),
                    ("R", r_q31), ("A0", abs(s.a[0])), ("A1", abs(s.a[1]))]:
        if not v <= Q31_MAX:
            raise ValueError(f"{name} = {v} does not fit q31 at u full scale 2^{su} N*m, e full scale 2^{se} m/s")
    # the PID's 64-bit sum of three products must not overflow int64 for any error (C: undefined)
    e_q31 = int(e_max / Fraction(2) ** se * (1 << 31)) + 1
    if sum(abs(a) for a in s.a) * e_q31 > Q63_MAX:
        raise ValueError(f"the PID accumulator could overflow 64 bits at e full scale 2^{se} m/s")
    return s


def render_header(doc: dict[str, Any]) -> str:
    """cl_design.h for cl_ctrl.c: the q31 numbers of :func:`scales`, with what made them."""
    s = scales(doc)
    m = ", ".join(str(v) for row in s.m for v in row)
    return f"""/*
 * cl_design.h - the CMSIS-style controller's numbers (benchmarks/cmsis_dsp/cl_ctrl.h).
 *
 * Generated by benchmarks/cmsis_dsp/cmsis_like.py from design {doc['design_hash'][:16]}; do not edit.
 * u and y: q31 of 2^{s.su} N*m; e: q31 of 2^{s.se} m/s; inputs: q31 of their word's full scale.
 */
#ifndef CL_DESIGN_H
#define CL_DESIGN_H

#define CL_U_FULL_SCALE_NM {1 << s.su if s.su >= 0 else 0}
#define CL_E_FULL_SCALE_MPS {1 << s.se if s.se >= 0 else 0}
/* -K, row-major, q31: pipebot's G * 2^{46 - s.f_a - s.su}{' (exact)' if s.m_exact else ' (rounded)'} */
#define CL_LQR_M {{ {m} }}
#define CL_KP ({s.kp}) /* pipebot's K_p, q31 */
#define CL_KI ({s.ki}) /* pipebot's K_i T_s, q31 */
#define CL_KD ({s.kd}) /* K_d / T_s, unfiltered, q31 */
#define CL_R_Q31 ({s.r_q31}) /* R: omega's q31 -> R omega in q31 of e */
#define CL_V_SCALE ({s.v_scale}) /* v_ref word -> q31 of e */
#define CL_OUT_SHIFT {s.out_shift}u /* q31 of 2^{s.su} N*m -> raw torque */
#define CL_TAU_LIMIT ({s.tau_limit})

#endif /* CL_DESIGN_H */
"""


@dataclass
class PidState:
    """arm_pid_q31's state: x[n-1], x[n-2], y[n-1], and, for the breakdown, the sum of the errors."""

    x1: int = 0
    x2: int = 0
    y1: int = 0
    e_sum: int = 0


class CmsisLikeController:
    """Bit-true model of cl_ctrl.c: three PIDs' state, stepped as the C steps them."""

    def __init__(self, s: Scales) -> None:
        self.s = s
        self.pid = [PidState() for _ in range(3)]

    def error(self, omega: int, v_ref: int) -> int:
        return v_ref * self.s.v_scale - wrap32((self.s.r_q31 * (omega * 65536)) >> 31)

    def prime(self, omega: list[int], v_ref: int) -> None:
        """cl_ctrl_prime: bumpless start."""
        for i, p in enumerate(self.pid):
            e = self.error(omega[i], v_ref)
            p.x1 = p.x2 = e
            p.y1 = wrap32((self.s.kp * e) >> 31)

    def lqr(self, x: list[int]) -> list[int]:
        """cl_mat_vec_mult_q31 on the inputs' q31: u per wheel."""
        out = []
        for row in self.s.m:
            acc = sum(mij * (xj * 65536) for mij, xj in zip(row, x))
            assert Q63_MIN <= acc <= Q63_MAX
            out.append(wrap32(acc >> 31))
        return out

    def step(self, x: list[int], omega: list[int], v_ref: int) -> tuple[list[int], list[dict[str, int]]]:
        """One step: the raw torques, and per wheel its terms (u, y, e; q31)."""
        a0, a1, a2 = self.s.a
        u = self.lqr(x)
        taus, terms = [], []
        for i, p in enumerate(self.pid):
            e = self.error(omega[i], v_ref)
            acc = a0 * e + a1 * p.x1 + a2 * p.x2
            assert Q63_MIN <= acc <= Q63_MAX
            y = wrap32(wrap32(acc >> 31) + p.y1)
            e_prev = p.x1
            p.x2, p.x1, p.y1 = p.x1, e, y
            p.e_sum += e
            t = (u[i] + y) >> self.s.out_shift
            taus.append(max(-self.s.tau_limit, min(self.s.tau_limit, t)))
            terms.append({"u": u[i], "y": y, "e": e, "e_prev": e_prev, "e_sum": p.e_sum})
        return taus, terms


def breakdown(s: Scales, c_tau: int, c_terms: dict[str, int], p_tau: int, p_terms: dict[str, int]) -> dict[str, float]:
    """One wheel's torque difference (CMSIS-style - pipebot), in torque LSB, split into its sources.

    CMSIS-style terms, from the incremental form telescoped (state from zero
    or primed): y = Kp e[n] + Ki sum(e) + Kd (e[n] - e[n-1]) + what the
    truncations of every step left behind; pipebot's: its LQR sum, P, I and
    D terms (Q(f_a)). ``rounding`` is each side's final shift (and clamp).
    The values add up to the torque difference exactly.
    """
    q31_lsb = Fraction(1, 1 << s.out_shift)  # one q31 unit of u, y in torque LSB
    acc_lsb = Fraction(1, 1 << s.p_out_shift)  # one Q(f_a) unit of pipebot's terms in torque LSB
    c_p = Fraction(s.kp * c_terms["e"], 1 << 31) * q31_lsb
    c_i = Fraction(s.ki * c_terms["e_sum"], 1 << 31) * q31_lsb
    c_d = Fraction(s.kd * (c_terms["e"] - c_terms["e_prev"]), 1 << 31) * q31_lsb
    c_y = c_terms["y"] * q31_lsb
    c_u = c_terms["u"] * q31_lsb
    p_l, p_p, p_i, p_d = (p_terms[k] * acc_lsb for k in ("lqr", "prop", "integ", "deriv"))
    parts = {
        "lqr": c_u - p_l,
        "P": c_p - p_p,
        "I": c_i - p_i,
        "D": c_d - p_d,
        "truncation drift": c_y - (c_p + c_i + c_d),
        "rounding": (c_tau - (c_u + c_y)) - (p_tau - (p_l + p_p + p_i + p_d)),
    }
    assert sum(parts.values()) == c_tau - p_tau
    return {k: float(v) for k, v in parts.items()}
