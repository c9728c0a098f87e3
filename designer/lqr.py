"""LQR gains for the stabilizer, eqs. (5)-(8), continuous and sampled."""
from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Iterator

import control
import numpy as np
import scipy.signal

from pipebot.common.errors import DesignError


@dataclass(frozen=True)
class LqrResult:
    """A gain and what it does.

    Attributes
    ----------
    K : ndarray (3, 4)
        ``u = -K x_s`` (eq. 6).
    P : ndarray (4, 4)
        Riccati solution (eq. 8, or its discrete form).
    poles : ndarray
        Closed-loop poles: s-plane for ``lqr``, z-plane for ``dlqr``.
    discrete : bool
    """

    K: np.ndarray
    P: np.ndarray
    poles: np.ndarray
    discrete: bool


@contextlib.contextmanager
def _riccati(what: str) -> Iterator[None]:
    """Tell a Riccati solver's failure as a :class:`DesignError` that names the weights.

    scipy's solvers raise LinAlgError when the weights are so far apart that the Hamiltonian pencil has
    eigenvalues on (or, in floating point, too near) the imaginary axis or the solution is not finite:
    ``lqr.R = 1e-300``, ``lqr.Q = 1e308``. Their floating-point warnings are silenced: the failure is the message.
    """
    try:
        with np.errstate(all="ignore"):
            yield
    except (np.linalg.LinAlgError, ValueError, ArithmeticError) as exc:
        raise DesignError(f"{what} has no finite solution for these weights ({' '.join(str(exc).split())}); "
                          "bring the entries of lqr.Q and lqr.R closer to each other") from None


def _finite_gain(k: np.ndarray, what: str) -> np.ndarray:
    if not np.all(np.isfinite(k)):
        raise DesignError(f"{what} gave a gain K that is not finite; bring the entries of lqr.Q and lqr.R "
                          "closer to each other")
    return np.asarray(k)


def check_controllable(a: np.ndarray, b: np.ndarray) -> None:
    """Raise :class:`DesignError` if ``(A, B)`` is not controllable."""
    rank = np.linalg.matrix_rank(control.ctrb(a, b))
    if rank < a.shape[0]:
        raise DesignError(
            f"(A, B) is not controllable (controllability rank {rank} of {a.shape[0]}); "
            "check robot.Iyy_kgm2, robot.Izz_kgm2, pipe.diameter_m and robot.wheel_radius_m")


def continuous_lqr(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> LqrResult:
    """Minimize ``J = int_0^inf x^T Q x + u^T R u dt`` (eq. 5) with python-control's ``lqr``."""
    check_controllable(a, b)
    with _riccati("the continuous Riccati equation (eq. 8)"):
        k, p, e = control.lqr(a, b, q, r)
    return LqrResult(_finite_gain(k, "lqr"), np.asarray(p), np.asarray(e), False)


def zoh(a: np.ndarray, b: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization ``(A_d, B_d)`` at sample time ``ts`` seconds."""
    ad, bd, *_ = scipy.signal.cont2discrete((a, b, np.eye(a.shape[0]), np.zeros_like(b)), ts, method="zoh")
    return ad, bd


def discrete_lqr(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray, ts: float) -> LqrResult:
    """Minimize ``sum_k x_k^T Q x_k + u_k^T R u_k`` on the ZOH plant with ``dlqr``.

    The weights are the continuous Q and R applied per sample, as MATLAB's
    ``dlqr`` takes them. The sum approximates the continuous cost divided by
    ``ts``; scaling both weights leaves K unchanged, so K tends to the
    continuous gain as ``ts -> 0`` and the two are directly comparable.
    """
    check_controllable(a, b)
    ad, bd = zoh(a, b, ts)
    with _riccati(f"the discrete Riccati equation at {1.0 / ts:g} Hz"):
        k, p, e = control.dlqr(ad, bd, q, r)
    return LqrResult(_finite_gain(k, "dlqr"), np.asarray(p), np.asarray(e), True)
