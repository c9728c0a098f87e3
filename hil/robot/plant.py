"""The simulated robot: the designer's nonlinear model, integrated with RK4.

:class:`Plant` integrates ``designer.model.derivatives`` (eqs. (1)-(4), the
very function the designer linearizes, looked up on the module at every call,
never copied) with the classical fourth-order Runge-Kutta method. One control
period ``dt`` is split into ``substeps`` equal RK4 steps, and the torque
command is held constant over the whole period (zero-order hold), as the
firmware's output is between two commands.

State ``[x, v, phi, phidot, psi, psidot]`` in m, m/s, rad, rad/s
(``designer.model.STATE_NAMES``). Wheel speeds follow the robot's velocity by
eq. (16), ``omega_i = v / R``, and the wheel angles are its integral,
``theta_i = x / R`` (the wheels roll without slip; the encoders read them).
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from designer import config as _config
from designer import model as _model
from designer.model import RobotParams


# Sub-steps the HIL runners use. RK4 with 2 sub-steps per 1 ms period (h = 0.5
# ms, h * 1666 rad/s = 0.83 for the fastest closed-loop pole) follows the
# 40-sub-step solution of paper-3 in closed loop to 3e-11 rad, 5e-9 rad/s and
# 6e-8 N*m: over 10^4 times below the state signals' LSBs on the wire (angle
# 3.1e-5 rad, rate 9.8e-4 rad/s) and 8,000 times below the torque LSB
# (4.9e-4 N*m), at a fifth of the cost of 10
# (tests/test_plant.py::test_hil_substeps_follow_a_fine_solution).
HIL_SUBSTEPS = 2


def params_from_design(doc: dict[str, Any], flow_velocity_mps: float | None = None) -> RobotParams:
    """The robot, pipe and flow parameters a design was made for.

    Parameters
    ----------
    doc : dict
        ``design.json`` as a dict; its ``inputs.config`` is validated again.
    flow_velocity_mps : float, optional
        Replaces the design's ``pipe.flow_velocity_mps`` (``V_f`` of eq. (1)).

    Returns
    -------
    RobotParams
    """
    cfg = _config.validate(doc["inputs"]["config"], str(doc["inputs"].get("source", "design.json")))
    p = RobotParams.from_config(cfg)
    return p if flow_velocity_mps is None else replace(p, flow_velocity_mps=float(flow_velocity_mps))


class Plant:
    """The robot in the pipe, stepped one control period at a time.

    Parameters
    ----------
    params : RobotParams
        Robot, pipe, flow and drag (``RobotParams.from_config``; another flow
        velocity with ``dataclasses.replace(params, flow_velocity_mps=...)``).
    state : array of 6, optional
        Initial ``[x, v, phi, phidot, psi, psidot]`` (SI); zeros by default.
    substeps : int
        RK4 steps per call of :meth:`step` (default 10).
    """

    def __init__(self, params: RobotParams, state: ArrayLike | None = None, substeps: int = 10) -> None:
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        self.params = params
        self.substeps = int(substeps)
        self._state = np.zeros(6) if state is None else _vector(state, 6, "state")
        self._tau = np.zeros(3)
        self._t = 0.0

    @property
    def state(self) -> np.ndarray:
        """``[x, v, phi, phidot, psi, psidot]`` now (a copy), SI units."""
        return self._state.copy()

    @property
    def t_s(self) -> float:
        """Simulated time, the sum of the ``dt`` stepped so far, s."""
        return self._t

    @property
    def torque_Nm(self) -> np.ndarray:
        """The torques held during the last step (a copy), N*m."""
        return self._tau.copy()

    @property
    def x_m(self) -> float:
        return float(self._state[0])

    @property
    def v_mps(self) -> float:
        """Robot velocity along the pipe, ``V_r = dx/dt``, m/s."""
        return float(self._state[1])

    @property
    def phi_rad(self) -> float:
        return float(self._state[2])

    @property
    def phidot_radps(self) -> float:
        return float(self._state[3])

    @property
    def psi_rad(self) -> float:
        return float(self._state[4])

    @property
    def psidot_radps(self) -> float:
        return float(self._state[5])

    @property
    def wheel_speeds_radps(self) -> np.ndarray:
        """Wheel angular velocities by eq. (16), ``omega_i = v / R``, rad/s."""
        return _model.wheel_speeds(self.params, self.v_mps)

    @property
    def wheel_angles_rad(self) -> np.ndarray:
        """Wheel angles, the integral of eq. (16): ``theta_i = x / R``, rad."""
        return np.full(3, self.x_m / self.params.wheel_radius_m)

    def step(self, tau_Nm: ArrayLike, dt: float) -> None:
        """Advance by ``dt`` with the torques held constant (zero-order hold).

        ``substeps`` classical RK4 steps of ``h = dt / substeps`` on
        ``dy/dt = f(y, tau)``, ``f = designer.model.derivatives`` (eqs. (2)-(4)):
        ``y += h (k1 + 2 k2 + 2 k3 + k4) / 6``.

        Parameters
        ----------
        tau_Nm : array of 3
            Wheel torques ``[tau_1, tau_2, tau_3]``, N*m.
        dt : float
            Control period, s (> 0).
        """
        tau = _vector(tau_Nm, 3, "tau_Nm")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a finite time > 0, got {dt!r}")
        h = dt / self.substeps
        half, sixth = 0.5 * h, h / 6.0
        y = tuple(float(v) for v in self._state)
        p = self.params
        u = (float(tau[0]), float(tau[1]), float(tau[2]))
        f = _model.derivatives_tuple  # the same equations as derivatives(), on plain floats (speed)
        for _ in range(self.substeps):
            k1 = f(p, y, u)
            k2 = f(p, tuple(a + half * b for a, b in zip(y, k1)), u)
            k3 = f(p, tuple(a + half * b for a, b in zip(y, k2)), u)
            k4 = f(p, tuple(a + h * b for a, b in zip(y, k3)), u)
            y = tuple(a + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4))
        self._state = np.array(y)
        self._tau = tau
        self._t += dt


def _vector(value: ArrayLike, n: int, what: str) -> np.ndarray:
    arr = np.array(value, dtype=float).reshape(-1)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be {n} finite numbers, got {value!r}")
    return arr
