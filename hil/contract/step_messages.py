"""The messages of one lockstep step, named once: SETPOINT when it changes, IMU, WHEELS(STEP = k), the clock.

For each control step k the harness sends the sensor frames (IMU, then WHEELS stamped with STEP = k), then
the clock message that runs the firmware's period for step k, and waits for the TORQUE whose STEP is k.
The plain port (hil/runners/plain_port.py) packs the same messages with precompiled encoders; the fault
layer (hil/faults/injector.py) builds them here, as dicts it can rewrite.
"""
from __future__ import annotations

from typing import Any, Mapping, Protocol

Message = tuple[str, dict[str, int]]
"""A message by name with its raw signal values, before encoding."""


class MessageSet(Protocol):
    """What these functions need of the wire (hil.links.wire_codec.Wire): its messages by name."""

    by_name: Mapping[str, Any]


def clock_message(wire: MessageSet) -> str:
    """The message that runs the firmware's period for step k: SYNC where the wire has it, else WHEELS.

    The one place that names it: the fault layer (hil/faults) asks it whether an answer to step k can come.
    """
    return "SYNC" if "SYNC" in wire.by_name else "WHEELS"


def setpoint_message(v_ref_raw: int) -> Message:
    """The SETPOINT the harness sends: at the handshake, and in a step whose raw set-point changed."""
    return "SETPOINT", {"V_REF": v_ref_raw, "MODE": 0}


def step_messages(wire: MessageSet, k: int, imu: tuple[int, ...], omega: tuple[int, ...],
                  clock: bool = True) -> list[Message]:
    """The sensor messages of step k in the order they are sent: IMU, WHEELS, then the clock SYNC(k).

    Parameters
    ----------
    wire : Wire
        The message set (SYNC is sent where it has one).
    k : int
        The step; its low 16 bits are the STEP stamp.
    imu, omega : tuple of int
        The raw IMU readings (PHI, PHIDOT, PSI, PSIDOT) and wheel speeds (OMEGA1..3) of step k.
    clock : bool
        Send the clock SYNC(k) where the wire has it; False in real time, where the firmware keeps its own.
    """
    msgs = [("IMU", dict(zip(("PHI", "PHIDOT", "PSI", "PSIDOT"), imu))),
            ("WHEELS", {"OMEGA1": omega[0], "OMEGA2": omega[1], "OMEGA3": omega[2], "STEP": k & 0xFFFF})]
    if clock and "SYNC" in wire.by_name:
        msgs.append(("SYNC", {"STEP": k & 0xFFFF}))  # the clock: runs step k's period
    return msgs
