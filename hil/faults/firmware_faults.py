"""The far end of a run: the firmware that the ``kill`` and ``restart`` faults stop and start again.

Per transport:

- ``sil``: the SilApp instance is dropped; a restart makes a new one;
- ``serial``: the host program gets SIGKILL (its pseudo-terminal closes); a
  restart starts a new one and opens its new pty;
- ``can``: the host program gets SIGKILL (it leaves the hub); a restart
  starts a new one, which joins the same hub: the harness keeps its bus;
- ``pil``: QEMU is stopped; a restart boots a new QEMU.

A firmware that pipebot did not start (``--port``, ``--external-firmware``,
a CAN interface of the user's) cannot be killed from here: those faults are
refused in one line.
"""
from __future__ import annotations

import contextlib
import ctypes
from pathlib import Path
from typing import Any

from pipebot.common.errors import UserError
from pipebot.hil.links.firmware_proc import FirmwareProcess
from pipebot.hil.contract.port import Link
from pipebot.hil.links.sil_library import SilApp, load_library

KILL_WAIT_S = 2.0


class FarEnd:
    """Kill and restart the firmware behind a run's link (see the module docstring).

    Parameters
    ----------
    opts : hil.runners.session.TransportOptions
        How the run reaches the firmware.
    art : designer.firmware_build.Artifacts
        The built firmware (host program, SIL library, image).
    wire : Wire
        The message set (serial ids).
    folder : Path
        The run folder (frame logs of restarted firmware).
    extras : dict
        What :func:`pipebot.hil.runners.session.open_link` started: ``firmware``
        (a FirmwareProcess), ``hub``, ``qemu``.
    """

    def __init__(self, opts: Any, art: Any, wire: Any, folder: Path, extras: dict[str, Any]) -> None:
        self.opts, self.art, self.wire, self.folder, self.extras = opts, art, wire, Path(folder), extras
        self._lib: ctypes.CDLL | None = None
        self._stack = contextlib.ExitStack()
        self.restarts = 0

    @property
    def transport(self) -> str:
        return self.opts.transport

    def library(self) -> ctypes.CDLL:
        """The SIL library (the firmware's app as a model), loaded once."""
        if self._lib is None:
            if self.art.sil_library is None or not Path(self.art.sil_library).is_file():
                raise UserError("fault scenarios need the SIL library (the firmware's model): run `pipebot build`")
            self._lib = load_library(self.art.sil_library)
        return self._lib

    def check_killable(self) -> None:
        """Refuse, in one line, kill/restart of a firmware this run did not start."""
        t = self.transport
        ok = (t == "sil" or (t == "serial" and "firmware" in self.extras)
              or (t == "can" and "firmware" in self.extras and "hub" in self.extras) or (t == "pil" and "qemu" in self.extras))
        if not ok:
            raise UserError(f"kill/restart faults over {t}: only a firmware that pipebot starts itself can be killed "
                            "(not with --port, --external-firmware or a CAN interface of your own)")

    def kill(self, link: Link | None) -> None:
        """SIGKILL the firmware (sil: drop the instance); the link to it is closed where it dies with it."""
        t = self.transport
        if t in ("serial", "can"):
            fw: FirmwareProcess = self.extras["firmware"]
            if fw.proc.poll() is None:
                fw.proc.kill()
                fw.proc.wait(KILL_WAIT_S)
        elif t == "pil":
            self.extras["qemu"].stop()
        if link is not None and t != "can":  # can: the harness's bus stays on the hub
            with contextlib.suppress(Exception):
                link.close()

    def restart(self, link: Link | None) -> Link:
        """Start a new firmware (primed by the caller's handshake); returns the link to it."""
        self.restarts += 1
        t = self.transport
        ids = {m.can_id & 0xFF: m.can_id for m in self.wire.by_name.values()}
        if t == "sil":
            from pipebot.hil.links.sil_link import SilLink

            return SilLink(SilApp(self.library()))
        if t == "serial":
            import serial

            from pipebot.hil.links.serial_link import SerialLink

            fw = self._stack.enter_context(FirmwareProcess(self.art.host_program, ["--mode", self.opts.mode],
                                                           announce="PTY"))
            self.extras["firmware"] = fw
            port = serial.serial_for_url(fw.announced, baudrate=self.opts.baud, timeout=0.1, write_timeout=1.0)
            new = SerialLink(port, ids, self.folder / f"serial_frames.restart{self.restarts}.log")
            self._stack.callback(new.close)
            return new
        if t == "can":
            hub = self.extras["hub"]
            args = ["--mode", self.opts.mode, "--can-socketcand", f"127.0.0.1:{hub.port}",
                    "--can-channel", self.opts.can_channel]
            fw = self._stack.enter_context(FirmwareProcess(self.art.host_program, args, announce="CAN"))
            self.extras["firmware"] = fw
            if not hub.wait_for_listeners(self.opts.can_channel, 2, timeout=KILL_WAIT_S):
                raise UserError("the restarted firmware did not join the CAN hub within 2 s")
            assert link is not None
            return link
        if t == "pil":
            from pipebot.hil.links.pil.qemu import QemuFirmware
            from pipebot.hil.links.serial_link import SerialLink

            qemu = self._stack.enter_context(QemuFirmware(self.art.elf, self.opts.core, mode=self.opts.mode,
                                                          wire=self.wire))
            self.extras["qemu"] = qemu
            new = SerialLink(qemu.port, ids, self.folder / f"serial_frames.restart{self.restarts}.log")
            self._stack.callback(new.close)
            return new
        raise UserError(f"restart over {t}: not supported")

    def close(self) -> None:
        """Stop whatever the restarts started (every stop is bounded)."""
        self._stack.close()
