"""One HIL run end to end: firmware, transport, lockstep run, results folder.

``pipebot hil`` and ``pipebot reproduce`` both go through :func:`run`.
"""
from __future__ import annotations

import contextlib
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from designer.errors import UserError
from designer.firmware_build import Artifacts
from hil.links import link_budget
from hil.links.firmware_proc import FirmwareProcess
from hil.links.link import Link, LinkError
from hil.links.serial_link import SerialLink
from hil.links.sil_link import SilLink
from hil.runners.lockstep import HashMismatch, HilError, RunOutcome, run_lockstep
from hil.results.metrics import Trajectory, compute, evaluate
from hil.results.plots import FigureWorker, fig4
from hil.runners.realtime import run_realtime
from hil.results.recorder import Recorder
from hil.results.report import write_junit, write_metrics
from hil.robot.scenario import Scenario
from hil.links.sil_library import SilApp, load_library
from hil.links.wire_codec import Wire

TRANSPORTS = ("sil", "serial", "can", "pil")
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

    @property
    def passed(self) -> bool:
        return self.outcome.error is None and all(c.passed for c in self.checks)


@contextlib.contextmanager
def open_link(opts: TransportOptions, art: Artifacts, wire: Wire, folder: Path,
              extras: dict[str, Any] | None = None) -> Iterator[Link]:
    """The link to the firmware; starts (and always stops) whatever it needs.

    For pil, ``extras["qemu"]`` receives the :class:`hil.links.pil.QemuFirmware`
    (its instruction counts are read after the run).
    """
    with contextlib.ExitStack() as stack:
        if opts.transport == "pil":
            from hil.links.pil import QemuFirmware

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

            from hil.links.can_hub import CanHub
            from hil.links.can_link import CanLink

            if opts.can_interface is None:
                hub = CanHub("127.0.0.1", 0)
                hub.start()
                stack.callback(hub.stop)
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
                stack.enter_context(FirmwareProcess(art.host_program, fw_args, announce="CAN"))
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
    """The link budget of this transport, refused in one line when it does not fit."""
    if opts.transport == "can":
        return [link_budget.check(link_budget.can_budget(wire, rate, opts.can_bitrate)).line()]
    if opts.transport in ("serial", "pil"):
        b = link_budget.serial_budget(wire, rate, opts.baud)
        if opts.port is not None:  # a real UART paces by baud; a pseudo-terminal does not
            link_budget.check(b)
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
    wire = Wire(art.generated / "pipebot.dbc")
    rate = float(doc["sampled"]["rate_hz"])
    budget = budget_lines(opts, wire, rate)
    folder.mkdir(parents=True, exist_ok=True)
    if not plot:  # the folder holds this run's results only
        (folder / "fig4.png").unlink(missing_ok=True)
    recorder = Recorder(folder, opts.can_channel)
    outcome = RunOutcome()
    timing: dict[str, Any] = {}
    extras: dict[str, Any] = {}
    title = f"{scenario.name} over {opts.transport} (design {doc['design_hash'][:8]})"
    try:
        try:
            with open_link(opts, art, wire, folder, extras) as link:
                show = _progress(f"{scenario.name} over {opts.transport}") if progress else None
                if opts.mode == "realtime":
                    outcome, timing = run_realtime(doc, scenario, link, wire, recorder, allow_hash_mismatch, show)
                else:
                    outcome = run_lockstep(doc, scenario, link, wire, recorder, allow_hash_mismatch, show)
                if "qemu" in extras:
                    timing["instructions_per_step"] = instruction_stats(extras["qemu"].instructions(), opts.core)
        except HashMismatch:
            raise
        except (HilError, LinkError) as exc:
            outcome.error = str(exc)
        arrays = recorder.arrays()
        drawing = plot and figures is not None and len(arrays["t_s"]) > 1
        if drawing:  # the figure process draws while this one writes the other files
            figures.submit([(scenario.name, arrays)], arrays, folder / "fig4.png", title)
    finally:
        recorder.close()
    metrics: dict[str, Any] = {}
    checks = []
    if len(arrays["t_s"]) > 1:
        traj = Trajectory.from_arrays(arrays["t_s"], arrays["v_mps"], arrays["phi_rad"], arrays["phidot_radps"],
                                      arrays["psi_rad"], arrays["psidot_radps"], arrays["tau1_Nm"],
                                      arrays["tau2_Nm"], arrays["tau3_Nm"], arrays["v_ref_mps"])
        metrics = compute(traj, scenario.metric_options)
        checks = evaluate(scenario.checks, metrics)
    write_metrics(folder, {
        "scenario": scenario.name, "transport": opts.transport, "mode": opts.mode, "timing": timing,
        "design_hash": doc["design_hash"], "firmware_design_hash32": outcome.firmware_hash32,
        "steps": outcome.steps_done, "wall_s": outcome.wall_s,
        "steps_per_s": outcome.steps_done / outcome.wall_s if outcome.wall_s else None,
        "error": outcome.error, "metrics": metrics, "checks": [c.as_dict() for c in checks],
        "firmware_status": outcome.status, "firmware_counters": outcome.counters,
        "firmware_rejects": outcome.rejects, "firmware_states_seen": outcome.states_seen,
        "link_budget": budget,
    })
    write_junit(folder, f"{scenario.name}.{opts.transport}", checks, outcome.error, outcome.wall_s)
    if drawing:  # last: a figure that fails leaves the results written
        figures.result()
    elif plot and len(arrays["t_s"]) > 1:
        fig4([(scenario.name, arrays)], arrays, folder / "fig4.png", title)
    return RunResult(folder, opts.transport, outcome, metrics, checks, budget, timing)
