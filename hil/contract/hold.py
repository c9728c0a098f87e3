"""The actuators' hold rule: what the wheels get in a step whose answer did not come."""
from __future__ import annotations

import numpy as np


class Hold:
    """The motor drivers' command timeout: without a new command, the last one for ``periods``, then zero."""

    def __init__(self, periods: int) -> None:
        self.periods = periods
        self.last = np.zeros(3)
        self.missed = 0

    def apply(self, tau: np.ndarray | None) -> np.ndarray:
        """The torque the wheels get this period: ``tau`` when it came, else the held or zero command."""
        if tau is not None:
            self.last, self.missed = tau, 0
            return tau
        self.missed += 1
        return self.last if self.missed <= self.periods else np.zeros(3)
