"""The simulated robot: the designer's nonlinear model, integrated with RK4.

:class:`Plant` integrates eqs. (1)-(4) of designer/model.py (the equations the
designer linearizes, never copied) with the classical fourth-order
Runge-Kutta method, ``designer.model.rk4_substep``: as C traced from that
function (hil/robot/plant_c.py) when gcc is there, else in Python; both do the
same double operations in the same order and give the same bits. One control
period ``dt`` is split into ``substeps`` equal RK4 steps, and the torque
command is held constant over the whole period (zero-order hold), as the
firmware's output is between two commands.

State ``[x, v, phi, phidot, psi, psidot]`` in m, m/s, rad, rad/s
(``designer.model.STATE_NAMES``). Wheel speeds follow the robot's velocity by
eq. (16), ``omega_i = v / R``, and the wheel angles are its integral,
``theta_i = x / R`` (the wheels roll without slip; the encoders read them).
"""
from __future__ import annotations

import ctypes
import math
import os
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from pipebot.designer import config as _config
from pipebot.designer import model as _model
from pipebot.designer.model import RobotParams
from pipebot.hil.robot import plant_c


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


# PIPEBOT_PLANT=python runs the Python equations even where the C plant
# builds (the same bits, about 10 times slower); =c requires the C plant.
PLANT_BACKEND_ENV = "PIPEBOT_PLANT"
_DOUBLE_P = ctypes.POINTER(ctypes.c_double)


class _CMath:
    """``sin``/``cos`` as C's: NaN for an infinite argument where ``math`` raises ValueError.

    glibc returns ``x / x`` there (the default NaN, the bits Python's ``inf / inf``
    gives), so a diverging robot has the same state in both paths, and
    hil.robot.sensors reports it (``PlantDiverged``) as before.
    """

    @staticmethod
    def sin(x: float) -> float:
        return math.sin(x) if not math.isinf(x) else x / x

    @staticmethod
    def cos(x: float) -> float:
        return math.cos(x) if not math.isinf(x) else x / x


_C_MATH = _CMath()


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
    compiled : bool, optional
        Whether :meth:`step` runs the C traced from the model
        (hil/robot/plant_c.py) or the Python sub-step
        (``designer.model.rk4_substep``): the same operations, the same bits.
        None (default): the C when it builds, unless ``PIPEBOT_PLANT=python``;
        True: the C or ``RuntimeError`` saying why not; False: Python.
    build_dir : path, optional
        Where the C is compiled and cached (``build_dir/plant/``: the run's build folder); None:
        a folder of this process's own (``plant_c.private_build_dir``), never the working folder.
    """

    def __init__(self, params: RobotParams, state: ArrayLike | None = None, substeps: int = 10,
                 compiled: bool | None = None, build_dir: str | os.PathLike | None = None) -> None:
        self.substeps = substeps
        self._build_dir = build_dir
        self._y = np.zeros(6) if state is None else _vector(state, 6, "state")
        self._u = (0.0, 0.0, 0.0)
        self._t = 0.0
        self._period = _c_period(compiled, build_dir)
        # The state lives in one float64 buffer that the C updates in place; the
        # ctypes arguments are made once, so a period is one unchecked ctypes call.
        self._yp = self._y.ctypes.data_as(_DOUBLE_P)
        self._mv = memoryview(self._y)  # its items are Python floats: the cheapest read of one state
        self._tau_buf = (ctypes.c_double * 3)()
        self._taup = ctypes.cast(self._tau_buf, _DOUBLE_P)
        self._dt_c = ctypes.c_double(0.0)
        self._n_c = ctypes.c_uint(0)
        self.params = params

    def __reduce__(self) -> tuple:
        # ctypes pointers do not pickle: rebuild them (a Plant may go to a worker process).
        return (_restore, (self._params, self._y.copy(), self._substeps, self._period is not None, self._u, self._t,
                           self._build_dir))

    @property
    def substeps(self) -> int:
        """RK4 steps per :meth:`step` (a positive integer below 2**32, the C's ``unsigned``)."""
        return self._substeps

    @substeps.setter
    def substeps(self, n: int) -> None:
        if isinstance(n, bool) or not isinstance(n, (int, float, np.integer, np.floating)) \
                or int(n) != n or not 1 <= n < 2**32:
            raise ValueError(f"substeps must be a positive integer, got {n!r}")
        self._substeps = int(n)

    @property
    def params(self) -> RobotParams:
        """The robot, pipe and flow being simulated (setting it re-derives the model's constants)."""
        return self._params

    @params.setter
    def params(self, p: RobotParams) -> None:
        self._params = p
        self._P = p.model_constants
        self._pbuf = plant_c.plant_params(p)
        self._pp = self._pbuf.ctypes.data_as(_DOUBLE_P)

    @property
    def backend(self) -> str:
        """``"c"`` (the compiled plant) or ``"python"``: who runs :meth:`step`."""
        return "python" if self._period is None else "c"

    @property
    def state(self) -> np.ndarray:
        """``[x, v, phi, phidot, psi, psidot]`` now (a copy), SI units."""
        return self._y.copy()

    @property
    def t_s(self) -> float:
        """Simulated time, the sum of the ``dt`` stepped so far, s."""
        return self._t

    @property
    def torque_Nm(self) -> np.ndarray:
        """The torques held during the last step (a copy), N*m."""
        return np.array(self._u)

    @property
    def x_m(self) -> float:
        return self._mv[0]

    @property
    def v_mps(self) -> float:
        """Robot velocity along the pipe, ``V_r = dx/dt``, m/s."""
        return self._mv[1]

    @property
    def phi_rad(self) -> float:
        return self._mv[2]

    @property
    def phidot_radps(self) -> float:
        return self._mv[3]

    @property
    def psi_rad(self) -> float:
        return self._mv[4]

    @property
    def psidot_radps(self) -> float:
        return self._mv[5]

    @property
    def wheel_speeds_radps(self) -> np.ndarray:
        """Wheel angular velocities by eq. (16), ``omega_i = v / R``, rad/s."""
        return _model.wheel_speeds(self._params, self._mv[1])

    @property
    def wheel_angles_rad(self) -> np.ndarray:
        """Wheel angles, the integral of eq. (16): ``theta_i = x / R``, rad."""
        return np.full(3, self._mv[0] / self._params.wheel_radius_m)

    def step(self, tau_Nm: ArrayLike, dt: float) -> None:
        """Advance by ``dt`` with the torques held constant (zero-order hold).

        ``substeps`` classical RK4 steps of ``h = dt / substeps`` on
        ``dy/dt = f(y, tau)``, ``f`` = eqs. (2)-(4) of designer/model.py:
        ``y += h (k1 + 2 k2 + 2 k3 + k4) / 6`` (``designer.model.rk4_substep``,
        run in Python or as the C traced from it).

        Parameters
        ----------
        tau_Nm : array of 3
            Wheel torques ``[tau_1, tau_2, tau_3]``, N*m.
        dt : float
            Control period, s (> 0).

        Raises
        ------
        ValueError
            Torques not 3 finite numbers, ``dt`` not a finite time > 0. A state
            that becomes infinite or NaN is not refused here: the sensors
            report it (``hil.robot.sensors.PlantDiverged``).
        """
        u = _torques(tau_Nm)
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a finite time > 0, got {dt!r}")
        if self._period is not None:
            buf = self._tau_buf
            buf[0], buf[1], buf[2] = u
            if self._dt_c.value != dt:
                self._dt_c.value = dt
            if self._n_c.value != self._substeps:
                self._n_c.value = self._substeps
            self._period(self._pp, self._yp, self._taup, self._dt_c, self._n_c)
        else:
            y = self._y.tolist()
            try:
                self._y[:] = _model.rk4_period(self._P, y, u, dt, self._substeps)
            except ValueError:  # math.sin(inf) raises where C's sin returns NaN: go on as the C does
                self._y[:] = _model.rk4_period(self._P, y, u, dt, self._substeps, _C_MATH)
        self._u = u
        self._t += dt


def _restore(params: RobotParams, y: np.ndarray, substeps: int, compiled: bool,
             u: tuple[float, float, float], t: float, build_dir: str | os.PathLike | None = None) -> Plant:
    plant = Plant(params, y, substeps, compiled=compiled or None, build_dir=build_dir)
    plant._u, plant._t = u, t
    return plant


def _c_period(compiled: bool | None, build_dir: str | os.PathLike | None = None) -> Any:
    """The C period function, or None for the Python sub-step (see Plant's ``compiled``)."""
    if compiled is None:
        choice = os.environ.get(PLANT_BACKEND_ENV, "").strip().lower()
        if choice not in ("", "auto", "c", "python"):
            raise ValueError(f"{PLANT_BACKEND_ENV} must be c, python or auto, got {choice!r}")
        if choice == "python":
            return None
        compiled = True if choice == "c" else None
    if compiled is False:
        return None
    lib = plant_c.compiled_plant(build_dir)
    if lib is None and compiled:
        raise RuntimeError(f"the compiled plant is not available: {plant_c.why_no_compiled_plant(build_dir)}")
    return None if lib is None else lib.period_unchecked


def _torques(value: ArrayLike) -> tuple[float, float, float]:
    """Three finite torques as floats; the common shapes without numpy's overhead."""
    if type(value) is np.ndarray and value.shape == (3,):
        value = value.tolist()
    if type(value) in (tuple, list) and len(value) == 3:
        try:
            u = (float(value[0]), float(value[1]), float(value[2]))
        except (TypeError, ValueError):
            u = None
        if u is not None and math.isfinite(u[0]) and math.isfinite(u[1]) and math.isfinite(u[2]):
            return u
    return tuple(_vector(value, 3, "tau_Nm").tolist())  # type: ignore[return-value]


def _vector(value: ArrayLike, n: int, what: str) -> np.ndarray:
    arr = np.array(value, dtype=float).reshape(-1)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be {n} finite numbers, got {value!r}")
    return arr
