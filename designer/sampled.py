"""The sampled loop: what happens when the firmware applies a gain at a finite rate.

The stabilizer gain is applied through a zero-order hold at ``f_s``:
``x_{k+1} = (A_d - B_d K) x_k`` with ``(A_d, B_d)`` the ZOH plant (no
computation delay: in lockstep the torque for sample k is applied at sample
k). The loop is stable when the spectral radius of that matrix is below 1.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from pipebot.designer.lqr import zoh

# The search for the lowest stable rate covers this band; a loop that is still
# unstable at the top is reported as such.
SEARCH_LOW_HZ = 0.1
SEARCH_HIGH_HZ = 1e7
RESOLUTION_HZ = 0.01


@dataclass(frozen=True)
class SampledLoop:
    """One sampled loop at one rate."""

    rate_hz: float
    poles: np.ndarray
    spectral_radius: float

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0


def spectral_radius(m: np.ndarray) -> float:
    """Largest eigenvalue magnitude of ``m``."""
    return float(np.max(np.abs(np.linalg.eigvals(m))))


def lqr_loop(a: np.ndarray, b: np.ndarray, k: np.ndarray, rate_hz: float) -> SampledLoop:
    """The stabilizer loop ``A_d - B_d K`` at ``rate_hz``."""
    ad, bd = zoh(a, b, 1.0 / rate_hz)
    poles = np.linalg.eigvals(ad - bd @ k)
    return SampledLoop(rate_hz, poles, float(np.max(np.abs(poles))))


def lowest_stable_rate(radius_at: Callable[[float], float]) -> float | None:
    """Lowest rate above which the loop is stable everywhere in the search band.

    Parameters
    ----------
    radius_at : callable
        Spectral radius of the sampled loop at a rate in Hz.

    Returns
    -------
    float or None
        The rate in Hz, to :data:`RESOLUTION_HZ`; ``SEARCH_LOW_HZ`` when the
        loop is stable over the whole band; None when it is unstable at the top.

    Notes
    -----
    A geometric scan (64 points per decade) from the top finds the highest
    unstable rate; bisection between it and the stable point above refines the
    edge. A stability island narrower than one scan step could be missed; the
    loops here lose stability once, as the rate falls.
    """
    if radius_at(SEARCH_HIGH_HZ) >= 1.0:
        return None
    decades = math.log10(SEARCH_HIGH_HZ / SEARCH_LOW_HZ)
    rates = np.logspace(math.log10(SEARCH_HIGH_HZ), math.log10(SEARCH_LOW_HZ), int(64 * decades) + 1)
    stable_above = rates[0]
    for f in rates[1:]:
        if radius_at(float(f)) >= 1.0:
            lo, hi = float(f), float(stable_above)
            while hi - lo > RESOLUTION_HZ:
                mid = 0.5 * (lo + hi)
                if radius_at(mid) >= 1.0:
                    lo = mid
                else:
                    hi = mid
            return hi
        stable_above = f
    return SEARCH_LOW_HZ
