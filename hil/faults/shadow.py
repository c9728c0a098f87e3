"""The firmware's own compiled application as its model, twice over.

:class:`Shadow` holds two instances of the SIL library's app
(:class:`pipebot.hil.links.sil_library.SilApp`: the firmware's supervisor, codec and
controller, compiled from the same sources as the host program and the
Cortex-M image):

- ``mirror`` gets every message the firmware gets, corrupted ones included.
  Its answers are what the firmware will send this step, so the runner
  knows whether an answer to step k can come (and how many messages to
  read) without waiting on a link for one that cannot come; an answer of the
  firmware that differs from the mirror's is a *model mismatch* (for
  serial_ber on serial: the Python deframer's verdict differs from the
  firmware's).
- ``intact`` gets only the messages that arrived intact. Where the firmware's
  TORQUE answers of a step differ from its answers, the firmware acted on a
  corrupted frame: one *corrupt frame accepted*. ``intact`` then takes the
  mirror's memory, so that one accepted frame is counted once, not in every
  later step its effect lasts.
- ``nominal`` gets the messages as the harness made them, before any link
  fault: where the firmware's answers differ from its, the link faults
  changed what the firmware did (a duplicate dropped as it should be leaves
  them equal).
"""
from __future__ import annotations

import ctypes

from pipebot.hil.contract.port import Msg
from pipebot.hil.links.sil_library import SilApp


class Shadow:
    """The mirror and the intact-only model of one firmware instance (see the module docstring)."""

    def __init__(self, lib: ctypes.CDLL) -> None:
        self.mirror = SilApp(lib)
        self.intact = SilApp(lib)
        self.nominal = SilApp(lib)
        self._size = lib.pb_sil_app_size()
        self.predicted: list[Msg] = []
        self.intact_out: list[Msg] = []
        self.nominal_out: list[Msg] = []

    def begin_step(self) -> None:
        """Forget the previous step's answers."""
        self.predicted, self.intact_out, self.nominal_out = [], [], []

    def deliver_nominal(self, can_id: int, data: bytes) -> None:
        """A message as the harness made it (before the link faults)."""
        self.nominal_out += self.nominal.on_message(can_id, data)

    def deliver(self, can_id: int, data: bytes, intact: bool, nominal: bool = False) -> None:
        """A message the firmware gets (``intact``: exactly as the harness sent it; ``nominal``: also
        to the nominal model)."""
        if nominal:
            self.deliver_nominal(can_id, data)
        self.predicted += self.mirror.on_message(can_id, data)
        if intact:
            self.intact_out += self.intact.on_message(can_id, data)

    def resync(self) -> None:
        """The intact model takes the firmware's (the mirror's) state."""
        ctypes.memmove(self.intact._mem, self.mirror._mem, self._size)
