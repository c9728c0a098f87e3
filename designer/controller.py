"""The floating-point controller: the reference the bit-true model is held to.

It is the same algorithm as :mod:`pipebot.designer.bittrue` in real numbers: the
paper's combination (Section 4, "combined") of the LQR torque ``-K x_s`` and
each wheel's PID torque, summed per wheel and saturated.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipebot.designer.pid import PidCoefficients


@dataclass
class FloatWheelState:
    """One wheel's PID memory in SI units (N*m, rad/s, m/s)."""

    integ: float = 0.0
    deriv: float = 0.0
    omega_prev: float = 0.0
    v_ref_prev: float = 0.0
    sat_prev: int = 0


@dataclass
class FloatControllerState:
    """Three wheels; ``primed`` as in :class:`pipebot.designer.bittrue.ControllerState`."""

    wheels: list[FloatWheelState] = field(default_factory=lambda: [FloatWheelState() for _ in range(3)])
    primed: bool = False


def step(K: np.ndarray, c: PidCoefficients, radius_m: float, torque_limit: float,
         s: FloatControllerState, x: np.ndarray, omega: np.ndarray, v_ref: float) -> np.ndarray:
    """One control step in floating point; updates ``s`` and returns torques in N*m.

    Parameters
    ----------
    K : ndarray (3, 4)
        Stabilizer gain, ``u = -K x_s`` (eq. 6).
    c : PidCoefficients
    radius_m : float
        Wheel radius R of eq. (16).
    torque_limit : float
        Per-wheel saturation, N*m.
    s : FloatControllerState
    x : array of 4
        ``[phi, phidot, psi, psidot]``, rad and rad/s.
    omega : array of 3
        Wheel speeds, rad/s.
    v_ref : float
        Set-point, m/s.
    """
    u_lqr = -K @ np.asarray(x, dtype=float)
    out = np.empty(3)
    if not s.primed:
        for i, w in enumerate(s.wheels):
            w.omega_prev, w.v_ref_prev = float(omega[i]), v_ref
        s.primed = True
    for i, w in enumerate(s.wheels):
        e = v_ref - radius_m * omega[i]
        inc = c.ki_ts * e
        if not (w.sat_prev > 0 and inc > 0) and not (w.sat_prev < 0 and inc < 0):
            w.integ = min(c.integrator_limit, max(-c.integrator_limit, w.integ + inc))
        if c.on_measurement:
            delta = -radius_m * (omega[i] - w.omega_prev)
        else:
            delta = (v_ref - w.v_ref_prev) - radius_m * (omega[i] - w.omega_prev)
        w.deriv = c.d_pole * w.deriv + c.d_gain * delta
        total = u_lqr[i] + c.kp * e + w.integ + w.deriv
        w.sat_prev = 1 if total > torque_limit else -1 if total < -torque_limit else 0
        out[i] = min(torque_limit, max(-torque_limit, total))
        w.omega_prev, w.v_ref_prev = float(omega[i]), v_ref
    return out
