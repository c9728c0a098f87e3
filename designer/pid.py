"""Discretization of the wheel velocity PIDs (Section 4.1.3, Table 3).

Each wheel ``i`` tracks the set-point ``V_d`` with the error
``e = V_d - R omega_i`` in m/s (eq. 16; the paper's Fig. 4d needs this unit,
see docs/errata.md, E4). The continuous controller is

    u(s) = K_p e + K_i e / s + K_d s / (1 + T_f s) * d(s),    T_f = 1 / N,

with ``d = e`` or ``d = -R omega_i`` (derivative on the measurement: no kick
when the set-point steps).

Method: backward Euler (``s -> (1 - z^-1) / T_s``) for the integral and the
derivative filter. It maps the filter pole to ``z = T_f / (T_f + T_s)``, in
[0, 1) for every sample time, so the derivative never rings or goes unstable
whatever rate the user chooses; Tustin rings (negative pole) once
``T_s > 2 T_f`` and forward Euler is unstable there.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipebot.designer.config import Config


@dataclass(frozen=True)
class PidCoefficients:
    """Per-sample PID coefficients, the same for the three wheels.

    Attributes
    ----------
    ts : float
        Sample time ``T_s = 1 / f_s``, s.
    kp : float
        ``P_k = kp * e_k``, N*m per m/s.
    ki_ts : float
        ``I_k = I_{k-1} + ki_ts * e_k``; ``ki_ts = K_i T_s``, N*m per m/s.
    d_pole : float
        ``D_k = d_pole * D_{k-1} + d_gain * (d_k - d_{k-1})``;
        ``d_pole = T_f / (T_f + T_s)``, dimensionless.
    d_gain : float
        ``d_gain = K_d / (T_f + T_s)``, N*m per m/s.
    on_measurement : bool
        Differentiate ``-R omega`` instead of ``e``.
    integrator_limit : float
        ``|I_k| <= integrator_limit``, N*m.
    """

    ts: float
    kp: float
    ki_ts: float
    d_pole: float
    d_gain: float
    on_measurement: bool
    integrator_limit: float

    def formulas(self) -> dict[str, str]:
        """Each coefficient's formula with the sample time explicit."""
        return {
            "kp": "K_p",
            "ki_ts": "K_i * T_s",
            "d_pole": "T_f / (T_f + T_s), T_f = 1/N",
            "d_gain": "K_d / (T_f + T_s), T_f = 1/N",
        }


def discretize(cfg: Config, rate_hz: float | None = None) -> PidCoefficients:
    """Per-sample coefficients of the configured PID at ``rate_hz`` (default: the config's)."""
    pid = cfg["pid"]
    ts = 1.0 / (rate_hz or cfg["control"]["rate_hz"])
    tf = 1.0 / pid["derivative_filter_radps"]
    return PidCoefficients(
        ts=ts,
        kp=pid["kp"],
        ki_ts=pid["ki"] * ts,
        d_pole=tf / (tf + ts),
        d_gain=pid["kd"] / (tf + ts),
        on_measurement=pid["derivative_on"] == "measurement",
        integrator_limit=pid["integrator_limit_Nm"],
    )


def velocity_loop_matrix(c: PidCoefficients, plant_gain: float) -> np.ndarray:
    """Closed-loop transition matrix of one sampled velocity loop (set-point 0).

    The plant is the linear part of eq. (2) when the three wheels get the same
    torque: ``dV/dt = plant_gain * tau`` with ``plant_gain = 3 / (m R)`` (the
    drag of eq. (1) has zero slope at ``V = V_f``, the least damped case). With
    a zero-order hold, ``V_{k+1} = V_k + plant_gain T_s tau_k``.

    The state is ``[V_k, I_{k-1}, D_{k-1}, V_{k-1}]``; the integrator clamp and
    the torque limit are inactive (small-signal stability).
    """
    g = plant_gain * c.ts
    # Controller at step k with e_k = -V_k (d_k = -V_k in both derivative modes
    # when the set-point is zero).
    # I_k = I_{k-1} - ki_ts V_k ; D_k = d_pole D_{k-1} - d_gain (V_k - V_{k-1})
    # tau_k = -kp V_k + I_k + D_k
    i_row = np.array([-c.ki_ts, 1.0, 0.0, 0.0])
    d_row = np.array([-c.d_gain, 0.0, c.d_pole, c.d_gain])
    tau_row = np.array([-c.kp, 0.0, 0.0, 0.0]) + i_row + d_row
    v_row = np.array([1.0, 0.0, 0.0, 0.0]) + g * tau_row
    return np.vstack([v_row, i_row, d_row, [1.0, 0.0, 0.0, 0.0]])
