"""Linearization of the stabilizing dynamics at the equilibrium, eqs. (9)-(15)."""
from __future__ import annotations

import math

import numpy as np

from pipebot.designer.model import RobotParams, stabilizing_dynamics

# Central-difference step: the model is smooth (sines and cosines), so the
# truncation error is O(h^2) ~ 1e-12 relative and round-off O(eps/h) ~ 1e-10.
_STEP = 1e-6


def numerical_ab(p: RobotParams, step: float = _STEP) -> tuple[np.ndarray, np.ndarray]:
    """``A = dF/dx_s`` and ``B = dF/du`` at ``x_s = 0, u = 0`` (eqs. 12-13).

    Central differences of :func:`pipebot.designer.model.stabilizing_dynamics`.
    """
    x0, u0 = np.zeros(4), np.zeros(3)
    a = np.empty((4, 4))
    b = np.empty((4, 3))
    for j in range(4):
        d = np.zeros(4)
        d[j] = step
        a[:, j] = (stabilizing_dynamics(p, x0 + d, u0) - stabilizing_dynamics(p, x0 - d, u0)) / (2 * step)
    for j in range(3):
        d = np.zeros(3)
        d[j] = step
        b[:, j] = (stabilizing_dynamics(p, x0, u0 + d) - stabilizing_dynamics(p, x0, u0 - d)) / (2 * step)
    return a, b


def closed_form_ab(p: RobotParams) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. (14)-(15) in closed form, as this project reads them.

    Row 4 of (15) is printed with ``sqrt(3) D / (4 I_zz R)`` for wheels 2 and
    3; the published K needs ``D / (4 I_zz R)``, which is also what the
    geometry gives (docs/errata.md, E2).
    """
    d, r = p.diameter_m, p.wheel_radius_m
    a = np.zeros((4, 4))
    a[0, 1] = a[2, 3] = 1.0
    by = math.sqrt(3.0) * d / (4.0 * p.Iyy_kgm2 * r)
    bz = d / (4.0 * p.Izz_kgm2 * r)
    b = np.array([[0.0, 0.0, 0.0],
                  [0.0, -by, by],
                  [0.0, 0.0, 0.0],
                  [-2.0 * bz, bz, bz]])
    return a, b
