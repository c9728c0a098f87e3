"""The fault layer: the port (hil/contract/port.py) a fault scenario's lockstep run steps through.

Per step k (:meth:`Injector.exchange`), from the step's raw set-point and sensor readings:

1. the step's messages are built (:func:`pipebot.hil.contract.step_messages.step_messages`), and the
   sensor faults change or remove its IMU and WHEELS (:mod:`pipebot.hil.faults.sensor_faults`);
2. a ``kill`` or ``restart`` whose time has come stops or starts the firmware
   (:mod:`pipebot.hil.faults.firmware_faults`; a restarted firmware is primed by
   the same handshake as at the start of the run);
3. the to_firmware link faults decide which frames go, when, and with which
   bits (:mod:`pipebot.hil.faults.link_faults`); each frame that goes is sent on the
   link and given to the firmware's model (:mod:`pipebot.hil.faults.shadow`);
4. the model says what the firmware answers; the runner reads exactly that
   (bounded), so a step whose clock frame was lost costs no wait;
5. the from_firmware faults act on what came back, and the runner gets the rest;

and after the runner acted on the step (:meth:`Injector.book`), what the wheels got is booked for
the fault metrics (:mod:`pipebot.hil.faults.fault_metrics`).

Everything is decided from the faults' seeds per step and frame: the torques
are the same bit for bit on sil, serial, can and pil.
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from pipebot.designer.wire import REASONS, STATES
from pipebot.hil.contract.run_errors import HilError
from pipebot.hil.contract.outcome import RunOutcome
from pipebot.hil.contract.port import Link, MessageLog, Msg
from pipebot.hil.contract.step_messages import clock_message, setpoint_message, step_messages
from pipebot.hil.contract.waits import ANSWER_TIMEOUT_S
from pipebot.hil.faults.fault_metrics import Book
from pipebot.hil.faults.hostile_faults import hostile_stages
from pipebot.hil.faults.link_faults import ByteStreamModel, Frame, Pipeline
from pipebot.hil.faults.sensor_faults import SensorFaults
from pipebot.hil.faults.shadow import Shadow
from pipebot.hil.links.step_frames import collect


class Injector:
    """Faults of one lockstep run (see the module docstring).

    Parameters
    ----------
    doc : dict
        The design (watchdog periods, ranges).
    scenario : Scenario
        Its ``faults`` are applied.
    wire : Wire
        The messages.
    link : Link
        The link the run opened.
    recorder : MessageLog
        Every frame sent and received is recorded as it goes on or comes off the link (the Recorder).
    far_end : FarEnd
        Kills and restarts the firmware; loads the firmware's model.
    period_s, n_steps : float, int
        The run's period and length.
    v_raw : int
        The set-point of the handshake (the models are primed with it).
    rehandshake : callable
        ``rehandshake(link) -> STATUS``: the handshake, for a restarted firmware.
    """

    def __init__(self, doc: dict[str, Any], scenario: Any, wire: Any, link: Link, recorder: MessageLog, far_end: Any,
                 period_s: float, n_steps: int, v_raw: int, rehandshake: Callable[[Link], dict[str, int]]) -> None:
        if far_end is None:
            raise HilError("a fault scenario needs the run's far end (run it through hil.runners.session.run)")
        plan = scenario.faults
        self.doc, self.wire, self.link, self.recorder, self.far_end = doc, wire, link, recorder, far_end
        self.ts, self.n_steps, self.rehandshake = period_s, n_steps, rehandshake
        for f in plan.faults:
            for name in f.messages or ():
                if name not in wire.by_name:
                    raise HilError(f"{f.label}.messages: {name!r} is not a message of this design "
                                   f"({', '.join(sorted(wire.by_name))})")
        cfg = doc["inputs"]["config"]
        self.sensors = SensorFaults(plan.faults, wire, period_s, n_steps, float(cfg["ranges"]["angle_rad"]))
        hostile = hostile_stages(wire.scale("TORQUE", "TAU1"))
        self.to_fw = Pipeline(plan.faults, "to_firmware", period_s, n_steps, hostile)
        self.from_fw = Pipeline(plan.faults, "from_firmware", period_s, n_steps, hostile)
        self.hostile_rx: list[Msg] = []  # this step's hostile answers handed to the runner (book: acted on?)
        self.ids = {m.can_id & 0xFF: m.can_id for m in wire.by_name.values()}
        self.tx_bytes = ByteStreamModel(self.ids, self.to_fw.stats, self.to_fw.draws)
        self.rx_bytes = ByteStreamModel(self.ids, self.from_fw.stats, self.from_fw.draws)
        self.tx_bytes.seq = 1  # the handshake's SETPOINT had sequence number 0 (hil/links/serial_link.py)
        self.torque_id = wire.by_name["TORQUE"].can_id
        self.torque_signals = wire.by_name["TORQUE"].signals
        self.clock_id = wire.by_name[clock_message(wire)].can_id
        self.setpoint = wire.encode(*setpoint_message(v_raw))
        self.firmware = [(f, *f.steps(period_s, n_steps)) for f in plan.faults if f.kind in ("kill", "restart")]
        if self.firmware:
            far_end.check_killable()
        self.lib = far_end.library()
        self.shadow: Shadow | None = self._new_shadow()
        self.book_ = Book(doc, plan, period_s, n_steps, wire.scale("TORQUE", "TAU1"),
                                 scenario.metric_options.angle_tol_deg)
        self.down = False
        self.stats_down = 0

    def _new_shadow(self) -> Shadow:
        s = Shadow(self.lib)
        s.deliver(*self.setpoint, True, nominal=True)  # primed as the firmware was, by the handshake's set-point
        return s

    # --- the firmware's life -------------------------------------------------
    def _firmware_events(self, k: int, t: float) -> None:
        for f, k0, _k1 in self.firmware:
            if k == k0 and not self.down:
                self.far_end.kill(self.link)
                self.down, self.shadow = True, None
                self.book_.note_kill(k)
            if f.kind == "restart" and k == k0 + f.periods and self.down:
                self.link = self.far_end.restart(self.link)
                self.down = False
                self.tx_bytes = ByteStreamModel(self.ids, self.to_fw.stats, self.to_fw.draws)
                self.rx_bytes = ByteStreamModel(self.ids, self.from_fw.stats, self.from_fw.draws)
                status = self.rehandshake(self.link)
                self.tx_bytes.seq = 1
                self.shadow = self._new_shadow()
                self.book_.note_restart(k, status)

    # --- one step --------------------------------------------------------------
    def exchange(self, k: int, t: float, setpoint: int | None, imu: tuple[int, ...],
                 omega: tuple[int, ...]) -> tuple[list[Msg], bool]:
        """Step k through the faults; returns what the runner gets and whether a missing answer is unexplained.

        ``setpoint`` is the raw V_REF when it changed this step (else None), ``imu`` and ``omega`` the
        sensors' raw readings (hil/contract/port.py).
        """
        msgs = [] if setpoint is None else [setpoint_message(setpoint)]
        msgs = self.sensors.apply(k, msgs + step_messages(self.wire, k, imu, omega))
        frames = [Frame(name, *self.wire.encode(name, raw), step=k) for name, raw in msgs]
        self._firmware_events(k, t)
        if self.shadow is not None:
            self.shadow.begin_step()
            for fr in frames:
                self.shadow.deliver_nominal(fr.can_id, fr.data)
        frames = self.to_fw.process(k, frames)
        if self.down or self.shadow is None:
            self.stats_down += len(frames)
            got: list[Msg] = []
            self.book_.step_io(k, None, [], [])
            return self._from_firmware(k, got), False
        for j, fr in enumerate(frames):
            self._deliver(k, t, j, fr)
        predicted = self.shadow.predicted
        step = (k & 0xFFFF).to_bytes(2, "little")
        answer = any(c == self.torque_id and d[6:8] == step for c, d in predicted)
        # the model says these will come: wait for them as long as for a live firmware (a slow step under
        # load must not become a missed one and make the run depend on the machine's load)
        got = collect(self.link, self.recorder, t, k, self.torque_id, answer, len(predicted), ANSWER_TIMEOUT_S)
        fw_torques = [d for c, d in got if c == self.torque_id]
        model = [d for c, d in predicted if c == self.torque_id]
        intact = [d for c, d in self.shadow.intact_out if c == self.torque_id]
        nominal = [d for c, d in self.shadow.nominal_out if c == self.torque_id]
        if fw_torques != intact:  # the firmware acted on a frame that did not arrive intact
            self.shadow.resync()
        self.book_.step_io(k, fw_torques, model, intact, nominal)
        got_answer = any(c == self.torque_id and d[6:8] == step for c, d in got)
        return self._from_firmware(k, got), answer and not got_answer

    def _deliver(self, k: int, t: float, j: int, fr: Frame) -> None:
        """Send one frame to the firmware (through the byte-stream model where serial_ber acts)."""
        assert self.shadow is not None
        if fr.ber is None and self.tx_bytes.idle:
            self._send(t, fr.can_id, fr.data)
            self.shadow.deliver(fr.can_id, fr.data, fr.intact)
            self.tx_bytes.seq = (self.tx_bytes.seq + 1) & 0xFF
            return
        hook_capable = hasattr(self.link, "tx_frame_hook")
        if hook_capable:  # serial, pil: the bytes actually written are corrupted; the model predicts the deframer
            accepted: list[Frame] = []

            def hook(frame_bytes: bytes) -> bytes:
                out = self.tx_bytes.corrupt(frame_bytes, fr, k, j)
                accepted.extend(self.tx_bytes.feed(out, fr, clean=out == frame_bytes))
                return out
            self.link.tx_frame_hook = hook  # type: ignore[attr-defined]
            try:
                self._send(t, fr.can_id, fr.data)
            finally:
                self.link.tx_frame_hook = None  # type: ignore[attr-defined]
            self.tx_bytes.seq = (self.tx_bytes.seq + 1) & 0xFF
        else:  # sil, can: no byte stream; the same bytes, flipped the same way, through one persistent deframer
            accepted = self.tx_bytes.frame(fr, k, j)
            for a in accepted:
                self._send(t, a.can_id, a.data)
        for a in accepted:
            self.shadow.deliver(a.can_id, a.data, a.intact)

    def _send(self, t: float, can_id: int, data: bytes) -> None:
        self.recorder.message(can_id, data, tx=True, t=t)
        self.link.send(can_id, data)

    def _from_firmware(self, k: int, got: list[Msg]) -> list[Msg]:
        frames = [Frame(self.wire.by_id[c].name if c in self.wire.by_id else "?", c, d, step=k) for c, d in got]
        frames = self.from_fw.process(k, frames)
        out: list[Msg] = []
        self.hostile_rx = []
        for j, fr in enumerate(frames):
            if fr.ber is not None or not self.rx_bytes.idle:  # the harness's own deframer, on every transport
                accepted = self.rx_bytes.frame(fr, k, j)
                out += [(a.can_id, a.data) for a in accepted]
                self.hostile_rx += [(a.can_id, a.data) for a in accepted if a.hostile]
            else:
                self.rx_bytes.seq = (self.rx_bytes.seq + 1) & 0xFF
                out.append((fr.can_id, fr.data))
                if fr.hostile:
                    self.hostile_rx.append((fr.can_id, fr.data))
        self.book_.delivered(k, out, self.wire)
        return out

    # --- results -------------------------------------------------------------------
    def book(self, k: int, torque: tuple[int, ...] | None, tau: np.ndarray, status: dict[str, int],
             x: Any = None) -> None:
        """After the runner acted on step k: the TORQUE that answered it (raw, in the wire's signal order),
        what the wheels got and the firmware's reported state."""
        answer = None if torque is None else dict(zip(self.torque_signals, torque))
        for can_id, data in self.hostile_rx:  # did the runner act on a stranger's answer? (it must refuse them)
            c = self.wire.by_id[can_id]
            raw = c.unpack(data)
            if (c.name == "TORQUE" and torque is not None and tuple(torque) == raw) or \
                    (c.name == "STATUS" and status == dict(zip(c.signals, raw))):
                self.book_.hostile_accepted += 1
        self.hostile_rx = []
        self.book_.step_result(k, answer, tau, STATES[status.get("STATE", 0)] if status else "INIT",
                               REASONS[status.get("REASON", 0)] if status else "NONE", x)

    def close(self) -> None:
        """Stop what the restarts started."""
        self.far_end.close()

    def metrics(self, out: RunOutcome) -> dict[str, float | None]:
        """The fault metrics of the run (hil/faults/fault_metrics.py)."""
        return self.book_.metrics(out, self.to_fw.stats, self.from_fw.stats, self.stats_down)

