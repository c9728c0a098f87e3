"""The reference run: the plant in closed loop with the floating-point controller.

No firmware, no wire, no quantization: true states in, real torques out
(designer/controller.py). ``pipebot reproduce`` puts it beside the firmware's
runs, so a difference between them is the firmware's.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pipebot.designer import controller
from pipebot.designer.design import Design
from pipebot.hil.robot.plant import HIL_SUBSTEPS, Plant
from pipebot.hil.results.recorder import NUMERIC_COLUMNS
from pipebot.hil.robot.scenario import Scenario


def run(sc: Scenario, design: Design, substeps: int = HIL_SUBSTEPS, build_dir: str | Path | None = None,
        ) -> dict[str, np.ndarray]:
    """The trajectory as arrays named like trajectories.csv's columns (the runners' sub-steps by default).

    ``build_dir``: where the compiled plant is cached (None: a folder of this process's own).
    """
    ts = design.pid.ts
    limit = design.doc["pid"]["torque_limit_Nm"]
    plant = Plant(sc.params(design.params), sc.initial_state(), substeps, build_dir=build_dir)
    state = controller.FloatControllerState()
    rows = []
    for k in range(sc.periods(ts)):
        x, vd = plant.state, sc.setpoint(k * ts)
        tau = controller.step(design.lqr.K, design.pid, design.params.wheel_radius_m, limit,
                              state, x[2:], plant.wheel_speeds_radps, vd)
        rows.append([k * ts, *x[1:], *tau, vd])
        plant.step(tau, ts)
    cols = np.array(rows).T
    return dict(zip(NUMERIC_COLUMNS, cols))
