"""What the lockstep loop talks to (:class:`Port`), and what every link to the firmware is (:class:`Link`).

Every link moves the same wire messages, ``(can_id, data)``; only the path
differs (DESIGN.md, "Transports"):

- :class:`pipebot.hil.links.sil_link.SilLink`: the SIL library in this process, no link at all;
- :class:`pipebot.hil.links.serial_link.SerialLink`: pyserial on any port name or URL, with the
  COBS/CRC framing of firmware/codec/pb_serial_frame.h (hil/links/framing.py);
- :class:`pipebot.hil.links.can_link.CanLink`: any python-can bus (the socketcand hub,
  SocketCAN, a real adapter);
- the Cortex-M image in QEMU (:class:`pipebot.hil.links.pil.qemu.QemuFirmware`): a SerialLink on its UART's port.

``recv`` waits at most ``timeout`` seconds and returns None when nothing came:
no wait anywhere is unbounded.

A port sits between the lockstep loop (hil/runners/lockstep.py) and a link: the plain port
(hil/runners/plain_port.py) sends each step's messages as they are; the fault layer
(hil/faults/injector.py) is a port too, which changes, drops, delays or corrupts them on the way.
"""
from __future__ import annotations

from typing import Any, Protocol, Sequence

import numpy as np

from pipebot.hil.contract.outcome import RunOutcome

Msg = tuple[int, bytes]


class Link(Protocol):
    """What the runner needs of a transport."""

    name: str

    def send(self, can_id: int, data: bytes) -> None: ...

    def recv(self, timeout: float) -> Msg | None: ...

    def close(self) -> None: ...


class MessageLog(Protocol):
    """Where the frames of a run are booked as they go on or come off the link (hil.results.recorder.Recorder)."""

    def message(self, can_id: int, data: bytes, tx: bool, t: float) -> None: ...


class Port(Protocol):
    """One lockstep run's way to the firmware, step by step (see the module docstring)."""

    def exchange(self, k: int, t: float, setpoint: int | None, imu: tuple[int, ...],
                 omega: tuple[int, ...]) -> tuple[list[Msg], bool]:
        """Step k at simulated time ``t``: send its messages, return what came back.

        The messages are SETPOINT(V_REF = ``setpoint``) when it is not None, then IMU(``imu``),
        WHEELS(``omega``, STEP = k) and the clock (hil/contract/step_messages.py). Returns the frames
        received, in order, and whether the TORQUE answering step k was expected: a missing answer that
        was expected counts toward the silence that ends the run, one that could not come does not.
        """
        ...

    def book(self, k: int, torque: tuple[int, ...] | None, tau: np.ndarray, status: dict[str, int],
             x: Sequence[float]) -> None:
        """After the loop acted on step k: the TORQUE that answered it (raw, in the wire's signal order)
        or None, the torque the wheels got, the firmware's last STATUS, the plant's state."""
        ...

    def close(self) -> None:
        """Stop what the port started (a restarted firmware)."""
        ...

    def metrics(self, out: RunOutcome) -> dict[str, Any]:
        """The port's own figures of the run (the fault metrics, hil/faults/fault_metrics.py), also after an
        early end."""
        ...
