"""What one robot's run in a batch gives: :class:`BatchRun`, and the raw limits its headroom is measured against."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipebot.designer.wire import by_name
from pipebot.hil.results.metrics import CheckResult
from pipebot.hil.robot.scenario import Scenario

RAW_NAMES = ("PHI", "PHIDOT", "PSI", "PSIDOT", "OMEGA1", "OMEGA2", "OMEGA3", "V_REF", "TAU1", "TAU2", "TAU3",
             "INTEG1", "INTEG2", "INTEG3", "DERIV1", "DERIV2", "DERIV3")
"""Keys of :attr:`BatchRun.max_abs_raw` (pb_sil_batch.h PB_BATCH_ABS_*): the input signals as sent, the answered
torques, and each wheel's integrator I and derivative state D (Q(f_a), after each period)."""


@dataclass
class BatchRun:
    """One scenario's run in a batch (common.md, section 2).

    Attributes
    ----------
    arrays : dict of str to ndarray, or None
        The recorder's numeric columns (``NUMERIC_COLUMNS``), one value per step
        recorded; None when run with ``keep_arrays=False``. Views into the
        batch's arrays (no copy): keeping one run keeps its group's memory.
    firmware_state, firmware_reason : ndarray of uint8
        Per step, the last STATUS's STATE and REASON (designer/wire.py STATES, REASONS).
    tau_raw : ndarray (steps, 3) of int16
        The raw torques of each step's TORQUE answer (0 where none came).
    states_seen : list of str
        The firmware's states in the order they were reported (each differs from the one before).
    sat_steps : int
        Steps whose answered torque reached the limit (``tau_limit``) on some wheel.
    max_abs_raw : dict of str to int
        Largest ``|raw|`` of each :data:`RAW_NAMES` signal over the run.
    steps : int
        Rows recorded (fewer than ``steps_planned`` when the run stopped: ``error`` says why).
    frames : ndarray of FRAME_DTYPE, or None
        The captured robot's frames (``capture=``), in the order they crossed.
    """

    scenario: Scenario
    steps: int
    steps_planned: int
    arrays: dict[str, np.ndarray] | None
    firmware_state: np.ndarray | None
    firmware_reason: np.ndarray | None
    tau_raw: np.ndarray | None
    states_seen: list[str]
    sat_steps: int
    max_abs_raw: dict[str, int]
    missed_steps: int = 0
    late_answers: int = 0
    error: str | None = None
    final_state: np.ndarray = field(default_factory=lambda: np.zeros(6))
    metrics: dict[str, Any] = field(default_factory=dict)
    checks: list[CheckResult] = field(default_factory=list)
    frames: np.ndarray | None = None

    @property
    def seed(self) -> int:
        """The seed of the run's sensor noise (``[sensors] seed``)."""
        return self.scenario.sensors.seed

    @property
    def passed(self) -> bool:
        """No error and no check fails the run: PASS or KNOWN (as ``RunResult.passed`` of a lockstep run)."""
        return self.error is None and not any(c.fails for c in self.checks)

    @property
    def stayed_in_run(self) -> bool:
        """The firmware reached RUN and never left it, and the run went to its end."""
        seen = self.states_seen
        return self.error is None and "RUN" in seen and seen[seen.index("RUN"):] == ["RUN"]


def raw_limits(doc: dict[str, Any]) -> dict[str, int]:
    """The largest ``|raw|`` each :data:`RAW_NAMES` signal may take: the headroom's denominator.

    The input signals: their wire range (designer/wire.py); the torques: ``tau_limit``; the integrators:
    ``i_limit``; the derivative states: ``d_limit`` (design.json ``fixed_point.pid_coefficients``).
    """
    msgs = by_name(doc)
    sig = {(m, s.name): max(abs(s.raw_min), abs(s.raw_max)) for m in ("IMU", "WHEELS", "SETPOINT")
           for s in msgs[m].signals}
    pid = doc["fixed_point"]["pid_coefficients"]
    out = {n: sig[("IMU", n)] for n in RAW_NAMES[:4]}
    out.update({n: sig[("WHEELS", n)] for n in RAW_NAMES[4:7]})
    out["V_REF"] = sig[("SETPOINT", "V_REF")]
    out.update({n: int(pid["tau_limit"]) for n in RAW_NAMES[8:11]})
    out.update({n: int(pid["i_limit"]) for n in RAW_NAMES[11:14]})
    out.update({n: int(pid["d_limit"]) for n in RAW_NAMES[14:]})
    return out
