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
sampled-loop check and the HIL plant all call :func:`derivatives` or the RK4
sub-step built on it. The equations are written once, over a backend that
supplies sin/cos (``_derivatives``): on floats with ``math`` they are
:func:`derivatives_tuple`; traced by hil/robot/model_trace.py they become the
C of the compiled plant (hil/robot/plant_c.py), operation for operation.
"""
from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from pipebot.designer.config import Config, ConfigError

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

    @functools.cached_property
    def model_constants(self) -> "ModelConstants":
        """The constants the equations read (:class:`ModelConstants`), computed once."""
        return ModelConstants.of(self)

    def contact_points_body(self) -> np.ndarray:
        """:attr:`contact_points` as a (3, 3) array."""
        return np.array(self.contact_points)


def rotation(phi: float, psi: float) -> np.ndarray:
    """Body-to-pipe rotation: psi about z, then phi about the body's y."""
    cf, sf, cp, sp = math.cos(phi), math.sin(phi), math.cos(psi), math.sin(psi)
    rz = np.array([[cp, -sp, 0.0], [sp, cp, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cf, 0.0, sf], [0.0, 1.0, 0.0], [-sf, 0.0, cf]])
    return rz @ ry


class ModelConstants(NamedTuple):
    """The plain constants eqs. (1)-(4) read, derived once from :class:`RobotParams`.

    The backend-generic equations below read only these (and the state and
    torques), so the same source runs on floats and is traced into C
    (hil/robot/plant_c.py passes them to the C as ``params[i]`` in this order).
    """

    mass_kg: float             #: m of eq. (2)
    wheel_radius_m: float      #: R of eq. (2)
    inv_wheel_radius_pm: float  #: 1 / R, so F_i = tau_i / R is one multiply (eqs. (3)-(4))
    contact_offset_m: float    #: x_c = L_a sin(theta), each contact's distance behind the centre
    contact1_y_m: float        #: body-frame (y, z) of contact 1 (azimuth 0), (D/2) cos/sin
    contact1_z_m: float
    contact2_y_m: float        #: contact 2 (azimuth -120 deg)
    contact2_z_m: float
    contact3_y_m: float        #: contact 3 (azimuth +120 deg)
    contact3_z_m: float
    Iyy_kgm2: float            #: I_yy of eq. (3)
    Izz_kgm2: float            #: I_zz of eq. (4)
    drag_gain_kgpm: float      #: rho C_d A / 2 of eq. (1), N per (m/s)^2
    flow_velocity_mps: float   #: V_f of eq. (1)

    @classmethod
    def of(cls, p: "RobotParams") -> "ModelConstants":
        """The constants of one robot, pipe and flow.

        ``drag_gain_kgpm`` is ``0.5 * rho * C_d * A`` left to right, the first
        factors of eq. (1) as :func:`drag_force` always multiplied them, so
        the drag keeps its bits.
        """
        (_, y1, z1), (_, y2, z2), (_, y3, z3) = p.contact_points
        return cls(p.mass_kg, p.wheel_radius_m, 1.0 / p.wheel_radius_m, p.contact_offset_m,
                   y1, z1, y2, z2, y3, z3, p.Iyy_kgm2, p.Izz_kgm2,
                   0.5 * p.water_density_kgpm3 * p.drag_coefficient * p.frontal_area_m2,
                   p.flow_velocity_mps)


# The equations, written once over a backend ``m`` (``math`` on floats; the
# tracer's TRACE_MATH on symbols, which turns them into C). Only + - * /,
# unary minus, abs and m.sin/m.cos: hil/robot/model_trace.py refuses branches
# on the values, so the C cannot drift from this source.

def _drag_force(P: ModelConstants, v: Any) -> Any:
    """Eq. (1) with the sign that opposes the relative motion (see :func:`drag_force`)."""
    rel = P.flow_velocity_mps - v
    return P.drag_gain_kgpm * rel * abs(rel)


def _tilt_moments(P: ModelConstants, phi: Any, psi: Any, tau: Sequence[Any], m: Any) -> tuple[Any, Any]:
    """Eqs. (3)-(4) with the rotation written out (see :func:`tilt_moments`)."""
    sf, cf, sp, cp = m.sin(phi), m.cos(phi), m.sin(psi), m.cos(psi)
    xc = P.contact_offset_m
    inv_r = P.inv_wheel_radius_pm
    m_y = m_z = 0.0
    contacts = ((P.contact1_y_m, P.contact1_z_m), (P.contact2_y_m, P.contact2_z_m),
                (P.contact3_y_m, P.contact3_z_m))
    for (py, pz), t in zip(contacts, tau):
        f = t * inv_r                      # F_i = tau_i / R (eq. 2)
        x_ry = -xc * cf + pz * sf          # after R_y(phi)
        z_ry = xc * sf + pz * cf
        m_y += z_ry * f                    # z is unchanged by R_z(psi)
        m_z -= (sp * x_ry + cp * py) * f   # y after R_z(psi)
    return m_y, m_z


def _derivatives(P: ModelConstants, y: Sequence[Any], u: Sequence[Any], m: Any) -> tuple[Any, ...]:
    """Eqs. (2)-(4): ``dy/dt`` of ``y = [x, v, phi, phidot, psi, psidot]`` under torques ``u``."""
    _, v, phi, phidot, psi, psidot = y
    m_y, m_z = _tilt_moments(P, phi, psi, u, m)
    vdot = ((u[0] + u[1] + u[2]) / P.wheel_radius_m + _drag_force(P, v)) / P.mass_kg  # eq. (2)
    return (v, vdot, phidot, m_y / P.Iyy_kgm2, psidot, m_z / P.Izz_kgm2)


def rk4_substep(P: ModelConstants, y: Sequence[Any], u: Sequence[Any], h: Any, m: Any = math) -> tuple[Any, ...]:
    """One classical Runge-Kutta step of ``h`` on eqs. (2)-(4), torques held.

    ``y + h (k1 + 2 k2 + 2 k3 + k4) / 6`` with ``k1 = f(y)``,
    ``k2 = f(y + h/2 k1)``, ``k3 = f(y + h/2 k2)``, ``k4 = f(y + h k3)``.
    This is the sub-step the HIL plant runs (hil/robot/plant.py), on floats or,
    traced, as the C ``pb_plant_substep`` (hil/robot/plant_c.py).

    Parameters
    ----------
    P : ModelConstants
        ``RobotParams.model_constants`` (or their traced symbols).
    y : sequence of 6
        ``[x, v, phi, phidot, psi, psidot]``, SI.
    u : sequence of 3
        Wheel torques, N*m.
    h : float
        Step, s.
    m : module-like
        ``sin``/``cos`` provider: ``math`` (default) or the tracer's.

    Returns
    -------
    tuple of 6
    """
    half, sixth = 0.5 * h, h / 6.0
    f = _derivatives
    k1 = f(P, y, u, m)
    k2 = f(P, tuple(a + half * b for a, b in zip(y, k1)), u, m)
    k3 = f(P, tuple(a + half * b for a, b in zip(y, k2)), u, m)
    k4 = f(P, tuple(a + h * b for a, b in zip(y, k3)), u, m)
    return tuple(a + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4))


def rk4_period(P: ModelConstants, y: Sequence[float], u: Sequence[float], dt: float,
               substeps: int, m: Any = math) -> tuple[float, ...]:
    """``substeps`` sub-steps of ``h = dt / substeps``: one control period, torques held.

    The C ``pb_plant_period`` is this loop, written out by hand in
    hil/robot/plant_c.py (``h = dt / (double)substeps``, the same division).
    """
    h = dt / substeps
    for _ in range(substeps):
        y = rk4_substep(P, y, u, h, m)
    return tuple(y)


def drag_force(p: RobotParams, v_mps: float) -> float:
    """Drag on the robot along +x, newtons.

    Eq. (1) as printed, ``F_d = rho C_d A (V_r - V_f)^2 / 2``, is never
    negative, so it would push the robot forward whichever way it moves
    relative to the water. The drag here has the same magnitude and opposes the
    relative motion: ``F_d = rho C_d A (V_f - V_r) |V_f - V_r| / 2``.
    """
    return _drag_force(p.model_constants, v_mps)


def tilt_moments(p: RobotParams, phi: float, psi: float, tau_Nm: Sequence[float]) -> tuple[float, float]:
    """Moments ``(M_y, M_z)`` of the traction forces about the centre, N*m.

    Eqs. (3)-(4): each ``F_i = tau_i / R`` acts along the pipe axis at the
    rotated contact point ``R(phi, psi) p_i``; ``M = p x (F_i, 0, 0)`` gives
    ``M_y = sum z_i F_i`` and ``M_z = -sum y_i F_i``. Written out with the
    rotation expanded (every contact has ``p_x = -x_c``), which is what the
    HIL plant evaluates 8 times per control period; tests/test_model.py
    checks it against the matrix form.
    """
    return _tilt_moments(p.model_constants, phi, psi, tau_Nm, math)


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

    :func:`derivatives` is this function with arrays around it; both are the
    backend-generic ``_derivatives`` on floats with ``math``, the source the
    compiled plant is traced from.
    """
    return _derivatives(p.model_constants, state, tau, math)


def stabilizing_dynamics(p: RobotParams, xs: np.ndarray, tau_Nm: np.ndarray) -> np.ndarray:
    """``F(x_s, u)`` of eq. (9): the derivative of ``x_s = [phi, phidot, psi, psidot]``."""
    full = np.array([0.0, 0.0, *xs])
    return derivatives(p, full, tau_Nm)[2:]


def wheel_speeds(p: RobotParams, v_mps: float) -> np.ndarray:
    """Wheel angular velocities from the robot velocity, eq. (16), rad/s."""
    return np.full(3, v_mps / p.wheel_radius_m)
