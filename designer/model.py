"""The robot's nonlinear model, eqs. (1)-(4), with the geometry made explicit.

docs/model.md derives every line here. In short: the three wheels touch the
pipe wall (radius D/2) at azimuths 0, -120 and +120 degrees from the y-axis,
a distance ``x_c`` behind the robot's centre. Each traction force
``F_i = tau_i / R`` (eq. 2) acts along the pipe axis x at its contact point,
whose position rotates with the body by psi about z and phi about y. The
moments are ``M = p x F``, so ``M_y = p_z F`` and ``M_z = -p_y F``, which is
the structure of eqs. (3)-(4): ``L cos(theta_3 - phi)`` is the z-coordinate of
contact 3 after the body turns by phi.

This function is the one source of the dynamics: the linearization, the
sampled-loop check and the HIL plant all call :func:`derivatives`.
"""
from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from designer.config import Config, ConfigError

# Azimuth of each wheel's contact, measured from +y towards +z (Fig. 1b: three
# arms at 120 degrees; wheel 1 in plane P1, wheels 2 and 3 seen in plane P2).
WHEEL_AZIMUTH_RAD = (0.0, -2.0 * math.pi / 3.0, 2.0 * math.pi / 3.0)

# Full plant state: x, v, phi, phidot, psi, psidot.
STATE_NAMES = ("x_m", "v_mps", "phi_rad", "phidot_radps", "psi_rad", "psidot_radps")


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of robot, pipe and flow (SI units).

    The fields are Table 1's, plus the drag terms of eq. (1) and the pipe.
    """

    mass_kg: float
    Iyy_kgm2: float
    Izz_kgm2: float
    arm_length_m: float
    wheel_radius_m: float
    diameter_m: float
    flow_velocity_mps: float
    water_density_kgpm3: float
    drag_coefficient: float
    frontal_area_m2: float

    @classmethod
    def from_config(cls, cfg: Config) -> "RobotParams":
        """Collect the model parameters of a validated config."""
        p = cls(**cfg["robot"], diameter_m=cfg["pipe"]["diameter_m"],
                flow_velocity_mps=cfg["pipe"]["flow_velocity_mps"], **cfg["drag"])
        reach = p.diameter_m / 2.0 - p.wheel_radius_m
        if not 0.0 < reach <= p.arm_length_m:
            raise ConfigError(
                f"pipe.diameter_m: an arm of {p.arm_length_m:g} m with wheels of radius "
                f"{p.wheel_radius_m:g} m fits pipes from {2 * p.wheel_radius_m:g} to "
                f"{2 * (p.arm_length_m + p.wheel_radius_m):g} m, got {p.diameter_m:g} m")
        return p

    @functools.cached_property
    def arm_angle_rad(self) -> float:
        """Arm angle from the radial direction when the wheel touches the wall.

        ``L_a cos(theta) + R = D/2``: the arm hinges on the robot's axis, the
        wheel hub sits at its end and the wheel touches the wall (Fig. 2).
        """
        return math.acos((self.diameter_m / 2.0 - self.wheel_radius_m) / self.arm_length_m)

    @functools.cached_property
    def contact_offset_m(self) -> float:
        """Axial distance ``x_c`` of each contact behind the centre, ``L_a sin(theta)``."""
        return self.arm_length_m * math.sin(self.arm_angle_rad)

    @functools.cached_property
    def contact_points(self) -> tuple[tuple[float, float, float], ...]:
        """Contact points in the body frame, one ``(x, y, z)`` per wheel, metres."""
        r = self.diameter_m / 2.0
        return tuple((-self.contact_offset_m, r * math.cos(a), r * math.sin(a)) for a in WHEEL_AZIMUTH_RAD)

    def contact_points_body(self) -> np.ndarray:
        """:attr:`contact_points` as a (3, 3) array."""
        return np.array(self.contact_points)


def rotation(phi: float, psi: float) -> np.ndarray:
    """Body-to-pipe rotation: psi about z, then phi about the body's y."""
    cf, sf, cp, sp = math.cos(phi), math.sin(phi), math.cos(psi), math.sin(psi)
    rz = np.array([[cp, -sp, 0.0], [sp, cp, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cf, 0.0, sf], [0.0, 1.0, 0.0], [-sf, 0.0, cf]])
    return rz @ ry


def drag_force(p: RobotParams, v_mps: float) -> float:
    """Drag on the robot along +x, newtons.

    Eq. (1) as printed, ``F_d = rho C_d A (V_r - V_f)^2 / 2``, is never
    negative, so it would push the robot forward whichever way it moves
    relative to the water. The drag here has the same magnitude and opposes the
    relative motion: ``F_d = rho C_d A (V_f - V_r) |V_f - V_r| / 2``.
    """
    rel = p.flow_velocity_mps - v_mps
    return 0.5 * p.water_density_kgpm3 * p.drag_coefficient * p.frontal_area_m2 * rel * abs(rel)


def tilt_moments(p: RobotParams, phi: float, psi: float, tau_Nm: Sequence[float]) -> tuple[float, float]:
    """Moments ``(M_y, M_z)`` of the traction forces about the centre, N*m.

    Eqs. (3)-(4): each ``F_i = tau_i / R`` acts along the pipe axis at the
    rotated contact point ``R(phi, psi) p_i``; ``M = p x (F_i, 0, 0)`` gives
    ``M_y = sum z_i F_i`` and ``M_z = -sum y_i F_i``. Written out with the
    rotation expanded (every contact has ``p_x = -x_c``), which is what the
    HIL plant evaluates 40 times per control period; tests/test_model.py
    checks it against the matrix form.
    """
    sf, cf, sp, cp = math.sin(phi), math.cos(phi), math.sin(psi), math.cos(psi)
    xc = p.contact_offset_m
    inv_r = 1.0 / p.wheel_radius_m
    m_y = m_z = 0.0
    for (_, py, pz), tau in zip(p.contact_points, tau_Nm):
        f = tau * inv_r
        x_ry = -xc * cf + pz * sf          # after R_y(phi)
        z_ry = xc * sf + pz * cf
        m_y += z_ry * f                    # z is unchanged by R_z(psi)
        m_z -= (sp * x_ry + cp * py) * f   # y after R_z(psi)
    return m_y, m_z


def derivatives(p: RobotParams, state: np.ndarray, tau_Nm: np.ndarray) -> np.ndarray:
    """Time derivative of the full state, eqs. (2)-(4).

    Parameters
    ----------
    p : RobotParams
    state : array of 6
        ``[x, v, phi, phidot, psi, psidot]`` in m, m/s, rad, rad/s.
    tau_Nm : array of 3
        Wheel torques ``[tau_1, tau_2, tau_3]``, N*m.

    Returns
    -------
    ndarray of 6
    """
    return np.array(derivatives_tuple(p, tuple(state), tuple(float(t) for t in tau_Nm)))


def derivatives_tuple(p: RobotParams, state: tuple[float, ...], tau: tuple[float, float, float]) -> tuple[float, ...]:
    """:func:`derivatives` on plain floats: the same equations without array overhead.

    :func:`derivatives` is this function with arrays around it; the HIL plant
    calls this one 40 times per control period.
    """
    _, v, phi, phidot, psi, psidot = state
    m_y, m_z = tilt_moments(p, phi, psi, tau)
    vdot = ((tau[0] + tau[1] + tau[2]) / p.wheel_radius_m + drag_force(p, v)) / p.mass_kg  # eq. (2)
    return (v, vdot, phidot, m_y / p.Iyy_kgm2, psidot, m_z / p.Izz_kgm2)


def stabilizing_dynamics(p: RobotParams, xs: np.ndarray, tau_Nm: np.ndarray) -> np.ndarray:
    """``F(x_s, u)`` of eq. (9): the derivative of ``x_s = [phi, phidot, psi, psidot]``."""
    full = np.array([0.0, 0.0, *xs])
    return derivatives(p, full, tau_Nm)[2:]


def wheel_speeds(p: RobotParams, v_mps: float) -> np.ndarray:
    """Wheel angular velocities from the robot velocity, eq. (16), rad/s."""
    return np.full(3, v_mps / p.wheel_radius_m)
