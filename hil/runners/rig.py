"""What the lockstep and the real-time runner both set up before a run (:class:`Rig`, made by :func:`rig`)."""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Callable

from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.robot.plant import HIL_SUBSTEPS, Plant, params_from_design
from pipebot.hil.robot.scenario import Scenario
from pipebot.hil.robot.sensors import Channel, Sensors


@dataclass
class Rig:
    """The simulated robot of one run, and the numbers its loop needs."""

    ts: float
    """The control period, s (1 / ``sampled.rate_hz``)."""
    plant: Plant
    sensors: Sensors
    tau_lsb: float
    """N m per raw LSB of TORQUE's TAU1..3."""
    n_steps: int
    """The scenario's length in control periods."""
    setpoint_raw: Callable[[float], int]
    """SETPOINT.V_REF's raw value of a set-point in m/s (the wire's own scaling and clamps)."""


def rig(doc: dict[str, Any], scenario: Scenario, wire: Wire, build_dir: str | os.PathLike | None = None) -> Rig:
    """The run's period, plant, sensors, torque LSB, step count and set-point encoder.

    ``build_dir``: the run's build folder, where the compiled plant is cached (None: a folder of this
    process's own; never the working folder).
    """
    ts = 1.0 / float(doc["sampled"]["rate_hz"])
    plant = Plant(scenario.params(params_from_design(doc)), scenario.initial_state(), HIL_SUBSTEPS,
                  build_dir=build_dir)
    setpoint_raw = Channel.of(doc, "SETPOINT", "V_REF", "v_ref").to_raw  # built once: it reads the wire schema
    return Rig(ts, plant, Sensors(doc, scenario.sensors), wire.scale("TORQUE", "TAU1"), scenario.periods(ts),
               setpoint_raw)
