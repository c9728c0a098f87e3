"""One HIL run end to end: firmware, transport, lockstep run, results folder.

``pipebot hil`` and ``pipebot reproduce`` both go through :func:`run`. A sil run
in lockstep without faults goes through the batched C loop
(:mod:`pipebot.hil.runners.sil_fast`), which writes the Python loop's run folder;
``TransportOptions.sil_python_loop`` keeps it on the Python loop (the reference).
"""
from __future__ import annotations

import contextlib
import os
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from pipebot.common.errors import UserError
from pipebot.designer.firmware_build import Artifacts
from pipebot.hil.contract.transports import TRANSPORTS
from pipebot.hil.links import link_budget
from pipebot.hil.faults.firmware_faults import FarEnd
from pipebot.hil.links.firmware_proc import FirmwareProcess
from pipebot.hil.contract.run_errors import HashMismatch, HilError, LinkError
from pipebot.hil.contract.outcome import RunOutcome
from pipebot.hil.contract.port import Link
from pipebot.hil.contract.waits import ANSWER_TIMEOUT_S
from pipebot.hil.links.serial_link import SerialLink
from pipebot.hil.links.sil_link import SilLink
from pipebot.hil.runners.lockstep import run_lockstep
from pipebot.hil.contract import interrupt
from pipebot.hil.contract.interrupt import Interrupted
from pipebot.hil.results.metrics import Trajectory, compute, evaluate
from pipebot.hil.results.plots import FigureWorker, fig4
from pipebot.hil.runners.realtime import run_realtime
from pipebot.hil.runners.sil_fast import run_sil_batch
from pipebot.hil.results.recorder import Recorder
from pipebot.hil.results.run_folder import make_run_folder
from pipebot.hil.results.result_files import write_junit, write_metrics
from pipebot.hil.robot import plant_c
from pipebot.hil.robot.plant import PLANT_BACKEND_ENV
from pipebot.hil.robot.scenario import Scenario
from pipebot.hil.links.sil_library import SilApp, load_library
from pipebot.hil.links.wire_codec import Wire

CAN_READY_TIMEOUT_S = 2.0


@dataclass
class TransportOptions:
    """How to reach the firmware (the CLI's transport flags)."""

    transport: str = "sil"
    port: str | None = None             # serial: a port name or pyserial URL instead of the host program
    baud: int = 921600
    can_interface: str | None = None    # None: start a socketcand hub and the host program
    can_channel: str = "vcan0"
    can_bitrate: int = 1_000_000
    can_options: dict[str, str] = field(default_factory=dict)
    start_firmware: bool = True         # False: the firmware runs elsewhere (a board)
    mode: str = "lockstep"              # or "realtime": the firmware on its own clock
    core: str = "cortex-m3"             # pil: the emulated microcontroller (or cortex-m4)
    answer_timeout_s: float = ANSWER_TIMEOUT_S  # lockstep: wait for a step's answer before it counts as missed
    sil_python_loop: bool = False       # sil lockstep: the Python loop, not the C loop (the same run; the reference)


@dataclass
class RunResult:
    """A finished (or failed) run."""

    folder: Path
    transport: str
    outcome: RunOutcome
    metrics: dict[str, Any]
    checks: list
    budget: list[str]
    timing: dict[str, Any] = field(default_factory=dict)
    steps_planned: int = 0
    not_valid: str | None = None
    """Realtime: why the run's figures do not stand for the firmware (the host missed its own schedule)."""

    @property
    def passed(self) -> bool:
        """The run completed (and was valid) and no check fails it: each is PASS or KNOWN (hil/contract/checks.py)."""
        return self.outcome.error is None and self.not_valid is None and not any(c.fails for c in self.checks)


@contextlib.contextmanager
def open_link(opts: TransportOptions, art: Artifacts, wire: Wire, folder: Path,
              extras: dict[str, Any] | None = None) -> Iterator[Link]:
    """The link to the firmware; starts (and always stops) whatever it needs.

    For pil, ``extras["qemu"]`` receives the :class:`pipebot.hil.links.pil.qemu.QemuFirmware`
    (its instruction counts are read after the run).
    """
    with contextlib.ExitStack() as stack:
        if opts.transport == "pil":
            from pipebot.hil.links.pil.qemu import QemuFirmware

            if art.elf is None:
                raise UserError(f"--transport pil: no {opts.core} image; build it with `pipebot build --target {opts.core}`")
            qemu = stack.enter_context(QemuFirmware(art.elf, opts.core, mode=opts.mode, wire=wire))
            if extras is not None:
                extras["qemu"] = qemu
            ids = {m.can_id & 0xFF: m.can_id for m in wire.by_name.values()}
            link = SerialLink(qemu.port, ids, folder / "serial_frames.log")
            stack.callback(link.close)
            yield link
            return
        if opts.transport == "sil":
            yield SilLink(SilApp(load_library(art.sil_library)))
            return
        if opts.transport == "serial":
            import serial  # each transport imports its own machinery: sil needs neither pyserial nor the hub

            path = opts.port
            if path is None:
                fw = stack.enter_context(FirmwareProcess(art.host_program, ["--mode", opts.mode], announce="PTY"))
                path = fw.announced
                if extras is not None:  # hil/faults: kill and restart it
                    extras["firmware"] = fw
            try:
                port = serial.serial_for_url(path, baudrate=opts.baud, timeout=0.1, write_timeout=1.0)
            except (serial.SerialException, ValueError) as exc:
                raise UserError(f"--port {path}: cannot open ({exc})") from None
            ids = {m.can_id & 0xFF: m.can_id for m in wire.by_name.values()}
            link = SerialLink(port, ids, folder / "serial_frames.log")
            stack.callback(link.close)
            yield link
            return
        if opts.transport == "can":
            import can

            from pipebot.hil.links.can_hub.server import CanHub
            from pipebot.hil.links.can_link import CanLink

            if opts.can_interface is None:
                hub = CanHub("127.0.0.1", 0)
                hub.start()
                stack.callback(hub.stop)
                if extras is not None:  # hil/faults: a restarted firmware joins it
                    extras["hub"] = hub
                # tcp_tune: TCP_NODELAY and TCP_QUICKACK on python-can's side; without them
                # Nagle's algorithm holds WHEELS behind IMU until a delayed ACK (~40 ms a step).
                bus_kwargs = {"interface": "socketcand", "host": "127.0.0.1", "port": hub.port,
                              "channel": opts.can_channel, "tcp_tune": True}
                fw_args = ["--mode", opts.mode, "--can-socketcand", f"127.0.0.1:{hub.port}",
                           "--can-channel", opts.can_channel]
            else:
                hub = None
                bus_kwargs = {"interface": opts.can_interface, "channel": opts.can_channel, **opts.can_options}
                if opts.can_interface == "socketcand":  # an existing hub or socketcand daemon
                    bus_kwargs["port"] = int(bus_kwargs.get("port", 29536))
                    bus_kwargs.setdefault("host", "127.0.0.1")
                    bus_kwargs.setdefault("tcp_tune", True)
                    fw_args = ["--mode", opts.mode, "--can-socketcand", f"{bus_kwargs['host']}:{bus_kwargs['port']}",
                               "--can-channel", opts.can_channel]
                else:
                    if opts.can_interface != "virtual":
                        bus_kwargs.setdefault("bitrate", opts.can_bitrate)
                    fw_args = ["--mode", opts.mode, "--can-socketcan", opts.can_channel]
            try:
                bus = can.Bus(**bus_kwargs)
            except (can.CanError, OSError, ValueError, ImportError) as exc:
                raise UserError(f"--can-interface {bus_kwargs['interface']}: cannot open the bus ({exc})") from None
            link = CanLink(bus)
            stack.callback(link.close)
            if opts.start_firmware and (hub is not None or opts.can_interface in ("socketcan", "socketcand")):
                fw = stack.enter_context(FirmwareProcess(art.host_program, fw_args, announce="CAN"))
                if extras is not None:
                    extras["firmware"] = fw
                if hub is not None and not hub.wait_for_listeners(opts.can_channel, 2, timeout=CAN_READY_TIMEOUT_S):
                    raise HilError("the firmware did not join the CAN hub within 2 s")
            yield link
            return
        raise UserError(f"--transport {opts.transport}: choose one of {', '.join(TRANSPORTS)}")


def instruction_stats(counts: list[tuple[int, int]], core: str) -> dict[str, Any]:
    """Min, median and max instructions per control step (PIL, QEMU -icount)."""
    values = [n for _, n in counts]
    if not values:
        return {"core": core, "steps": 0, "min": None, "median": None, "max": None}
    return {"core": core, "steps": len(values), "min": min(values), "median": statistics.median(values),
            "max": max(values)}


def budget_lines(opts: TransportOptions, wire: Wire, rate: float) -> list[str]:
    """The link budget of this transport, refused in one line when it does not fit.

    Refused on a pseudo-terminal and on QEMU's UART too, which do not pace by
    baud: the run stands for a UART of ``--baud``, which could not carry it.
    """
    if opts.transport == "can":
        if opts.can_bitrate <= 0:
            raise UserError(f"--can-bitrate {opts.can_bitrate}: must be a positive bit rate")
        return [link_budget.check(link_budget.can_budget(wire, rate, opts.can_bitrate, opts.mode)).line()]
    if opts.transport in ("serial", "pil"):
        if opts.baud <= 0:
            raise UserError(f"--baud {opts.baud}: must be a positive baud rate")
        b = link_budget.check(link_budget.serial_budget(wire, rate, opts.baud, opts.mode))
        paced = opts.port is not None and opts.transport == "serial"
        note = "" if paced else (" (QEMU's UART: not paced)" if opts.transport == "pil" else " (pseudo-terminal: not paced)")
        return [b.line() + note]
    return []


def _progress(label: str):
    if not sys.stderr.isatty():
        return None
    last = [0.0]

    def show(k: int, n: int) -> None:
        now = time.monotonic()
        if now - last[0] > 0.1 or k == n:
            last[0] = now
            sys.stderr.write(f"\r{label}: step {k}/{n}")
            if k == n:
                sys.stderr.write("\n")
            sys.stderr.flush()
    return show


def run(doc: dict[str, Any], scenario: Scenario, art: Artifacts, opts: TransportOptions, folder: Path,
        allow_hash_mismatch: bool = False, plot: bool = True, figures: FigureWorker | None = None,
        progress: bool = True) -> RunResult:
    """Run one scenario over one transport in lockstep and write the run folder.

    A failure after the run started (no answer, link broken) is kept in the
    result (``outcome.error``) with everything recorded so far on disk.

    Parameters
    ----------
    plot : bool
        Draw the run's ``fig4.png``; without it, a ``fig4.png`` that an
        earlier run left in ``folder`` is removed.
    figures : FigureWorker, optional
        Draw it there (matplotlib already imported, in parallel with the run)
        instead of in this process.
    progress : bool
        Show the step count on standard error when it is a terminal (runs in
        parallel turn it off: their counts would overwrite each other).
    """
    if opts.mode == "realtime" and opts.transport == "sil":
        raise UserError("--mode realtime needs a firmware with its own clock: use --transport serial or can")
    if opts.mode == "realtime" and scenario.faults:
        raise UserError(f"{scenario.name}: [[faults]] run in lockstep only (their decisions are per step): "
                        "drop --mode realtime")
    wire = Wire(art.generated / "pipebot.dbc")
    rate = float(doc["sampled"]["rate_hz"])
    budget = budget_lines(opts, wire, rate)
    # the compiled plant is cached in the run's build folder (the one the firmware was built in), never in the
    # working folder; a library there that is not the plant's is refused now, in one line
    plant_dir = art.generated.parent
    if os.environ.get(PLANT_BACKEND_ENV, "").strip().lower() != "python":
        plant_c.compiled_plant(plant_dir)
    make_run_folder(folder)  # a folder that cannot be written is one line (exit 2), before the firmware starts
    if not plot:  # the folder holds this run's results only
        (folder / "fig4.png").unlink(missing_ok=True)
    recorder = Recorder(folder, opts.can_channel)
    outcome = RunOutcome()
    timing: dict[str, Any] = {}
    extras: dict[str, Any] = {}
    stopped: Interrupted | None = None
    n_steps = scenario.periods(1.0 / rate)
    title = f"{scenario.name} over {opts.transport} (design {doc['design_hash'][:8]})"
    # A stop signal during the run raises at once; while the firmware starts or stops, and while the
    # results are written, it waits (interrupt.py): nothing is left running or half-written
    with interrupt.deferred():
        try:
            try:
                with open_link(opts, art, wire, folder, extras) as link, interrupt.allowed():
                    show = _progress(f"{scenario.name} over {opts.transport}") if progress else None
                    if opts.mode == "realtime":
                        run_realtime(doc, scenario, link, wire, recorder, allow_hash_mismatch, show,
                                     out=outcome, timing=timing, build_dir=plant_dir)
                    elif (opts.transport == "sil" and not opts.sil_python_loop
                          and run_sil_batch(doc, scenario, art, wire, recorder, outcome)):
                        if show:
                            show(outcome.steps_done, n_steps)
                    else:
                        run_lockstep(doc, scenario, link, wire, recorder, allow_hash_mismatch, show, out=outcome,
                                     far_end=FarEnd(opts, art, wire, folder, extras) if scenario.faults else None,
                                     answer_timeout_s=opts.answer_timeout_s, build_dir=plant_dir)
                    if "qemu" in extras:
                        timing["instructions_per_step"] = instruction_stats(extras["qemu"].instructions(), opts.core)
            except HashMismatch:
                raise
            except (HilError, LinkError, OSError, UserError) as exc:
                # OSError: the far end failed while being stopped; UserError: it died before it announced its
                # port, or the port could not be opened. Either way a run folder that says so.
                outcome.error = outcome.error or str(exc)
            except Interrupted as exc:
                stopped = exc
            # the rows recorded are the steps done (a signal may fall between a row and the runner's count)
            outcome.steps_done = recorder.steps
            if stopped is not None:
                outcome.error = f"{stopped} at step {outcome.steps_done} of {n_steps}"
            arrays = recorder.arrays()
            drawing = plot and figures is not None and len(arrays["t_s"]) > 1
            if drawing:  # the figure process draws while this one writes the other files
                figures.submit([(scenario.name, arrays)], arrays, folder / "fig4.png", title, scenario.checks)
        finally:
            recorder.close()
        not_valid = timing.get("not_valid") if opts.mode == "realtime" else None
        metrics: dict[str, Any] = {}
        checks = []
        if len(arrays["t_s"]) > 1:
            traj = Trajectory.from_arrays(arrays["t_s"], arrays["v_mps"], arrays["phi_rad"], arrays["phidot_radps"],
                                          arrays["psi_rad"], arrays["psidot_radps"], arrays["tau1_Nm"],
                                          arrays["tau2_Nm"], arrays["tau3_Nm"], arrays["v_ref_mps"])
            metrics = compute(traj, scenario.metric_options)
            metrics.update(outcome.fault_metrics)  # a fault scenario's (hil/faults/fault_metrics.py)
            checks = evaluate(scenario.checks, metrics)
        write_metrics(folder, {
            "scenario": scenario.name, "transport": opts.transport, "mode": opts.mode, "timing": timing,
            "design_hash": doc["design_hash"], "firmware_design_hash32": outcome.firmware_hash32,
            "steps": outcome.steps_done, "steps_planned": n_steps, "wall_s": outcome.wall_s,
            "steps_per_s": outcome.steps_done / outcome.wall_s if outcome.wall_s else None,
            "error": outcome.error, "interrupted_by": stopped.name if stopped else None,
            "realtime_not_valid": not_valid, "metrics": metrics, "checks": [c.as_dict() for c in checks],
            "firmware_status": outcome.status, "firmware_counters": outcome.counters,
            "firmware_rejects": outcome.rejects, "firmware_sequence": outcome.sequence,
            "firmware_states_seen": outcome.states_seen,
            "foreign_frames": outcome.foreign_frames,  # frames on the bus that were no answer (shared SocketCAN)
            "missed_steps": outcome.missed_steps, "late_answers": outcome.late_answers,  # no answer / another step's
            "answer_wait": outcome.answer_wait,  # lockstep without faults: the adaptive wait (contract/waits.py)
            "refused_answers": outcome.refused_answers,  # answers the design refused, by reason (contract/answers.py)
            "firmware_other_messages": outcome.other_messages,  # the last of each other firmware message, by name
            "link_budget": budget,
        })
        write_junit(folder, f"{scenario.name}.{opts.transport}", checks, outcome.error, outcome.wall_s,
                    not_valid=not_valid)
        if drawing:  # last: a figure that fails leaves the results written
            try:
                figures.result()
            except RuntimeError:  # the figure's process died (a stop signal to the whole group): draw it here
                drawing = False
        if plot and not drawing and len(arrays["t_s"]) > 1:
            fig4([(scenario.name, arrays)], arrays, folder / "fig4.png", title, scenario.checks)
        result = RunResult(folder, opts.transport, outcome, metrics, checks, budget, timing, n_steps, not_valid)
    if stopped is not None:
        stopped.result = result
        raise stopped
    return result
