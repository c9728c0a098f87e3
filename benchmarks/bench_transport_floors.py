"""Single-run lockstep steps per second per transport, beside the floor of the same link.

Method: the ``paper`` preset's design and firmware (gcc -O2), scenario
paper-3 (2,000 steps at 1 kHz). For each transport, ``--repeat`` pairs, the
two runs of a pair back to back (so they share the machine's load):

- **harness**: ``pipebot hil --transport T`` in lockstep
  (:func:`pipebot.hil.runners.session.run`, no figure): steps / wall time of the run
  loop (``metrics.json``'s ``steps_per_s``: start-up and handshakes
  excluded). It includes everything a run does: plant, sensors, codec, the
  link, the firmware, the recorder.
- **floor**: the same link with nothing on either side, replaying the bytes
  or frames that harness run sent, a step at a time, and waiting for one
  answer frame a step (the harness waits for TORQUE; it also gets a STATUS
  every 10th step, 1.2 frames a step on average):

  - sil: the recorded frames into a fresh SIL library
    (:class:`pipebot.hil.links.sil_library.SilApp`, the firmware through ctypes): the
    firmware's own cost plus the ctypes calls, nothing of the harness; and,
    once hil/batch/engine.py exists, its C loop for this one robot
    (``run_batch`` with metrics off): the whole step in C, the floor of a
    sil run that goes through that loop.
  - serial: benchmarks/link_echo.c (``pty`` mode) opens a pseudo-terminal as
    the host firmware does and answers every 3 frames (IMU, WHEELS, SYNC)
    with one TORQUE frame; the harness side is the harness's own: pyserial
    on the pty, :func:`pipebot.hil.links.serial_link.write_all` of the step's bytes,
    :func:`~pipebot.hil.links.serial_link.read_available` until the answer's 0x00;
    and, to the same echo, the bare link: ``os.write``, ``select``,
    ``os.read`` on the pty (what pyserial's reads cost is the difference).
  - can: a :class:`pipebot.hil.links.can_hub.server.CanHub` in this process, as the harness
    starts it; link_echo.c (``socketcand`` mode) joins it as the firmware
    would (rawmode, TCP_NODELAY) and answers every 3 frames with a TORQUE
    frame; this side is python-can's ``socketcand`` bus with ``tcp_tune``,
    the harness's: three ``send``, one ``recv``. Two TCP hops each way.
  - pil: benchmarks/bench_pil_link.py's floor: a fresh QEMU with the same
    Cortex-M3 image, the harness's bytes over the same UART socket (so the
    "echo" is the real firmware in QEMU; QEMU is the floor there).

Figures: the median of each, the real-time factor (steps/s / 1,000), and
harness / floor as the median of the per-pair ratios. Load average printed
before and after each transport.

Run: ``python benchmarks/bench_transport_floors.py [--transports sil,serial,can,pil] [--repeat 5]``
(gcc; pil needs qemu-system-arm and arm-none-eabi-gcc).
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from cobs import cobs

from pipebot.designer import config
from pipebot.designer.design import make_design
from pipebot.common.errors import UserError
from pipebot.designer.firmware_build import Artifacts, build_firmware
from pipebot.hil.links.firmware_proc import FirmwareProcess
from pipebot.hil.links.serial_link import read_frame_log
from pipebot.hil.contract.transports import TRANSPORTS
from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.robot import scenario
from pipebot.hil.runners.session import TransportOptions, run

HERE = Path(__file__).resolve().parent
ANSWER_TIMEOUT_S = 1.0
COMPILE_TIMEOUT_S = 60.0
FRAMES_PER_STEP = 3  # IMU, WHEELS, SYNC (hil/runners/lockstep.py)


def _bench_pil_link() -> Any:
    """benchmarks/bench_pil_link.py as a module (its PIL floor is this one's)."""
    name = "pipebot_bench_pil_link"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, HERE / "bench_pil_link.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]


def build_echo(out_dir: Path) -> Path:
    """Compile benchmarks/link_echo.c with gcc -O2 into ``out_dir``."""
    exe = out_dir / "link_echo"
    cmd = ["gcc", "-O2", "-std=c11", "-Wall", "-Wextra", "-Werror", "-o", str(exe), str(HERE / "link_echo.c")]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=COMPILE_TIMEOUT_S)
    if res.returncode != 0:
        raise SystemExit(f"bench_transport_floors: link_echo.c does not build: {res.stderr.strip()}")
    return exe


def can_log_steps(path: Path, wire: Wire) -> tuple[list[list[tuple[int, bytes]]], tuple[int, bytes]]:
    """A run's ``can.log``: the frames it sent, step by step (IMU to SYNC), and its first TORQUE frame."""
    imu, sync, torque = (wire.by_name[n].can_id for n in ("IMU", "SYNC", "TORQUE"))
    steps: list[list[tuple[int, bytes]]] = []
    current: list[tuple[int, bytes]] = []
    answer = None
    for line in path.read_text().splitlines():
        _, _, frame, direction = line.split()
        ident, data = frame.split("#")
        can_id, payload = int(ident, 16), bytes.fromhex(data)
        if direction == "R":
            answer = answer or ((can_id, payload) if can_id == torque else None)
            continue
        if not current and can_id != imu:
            continue  # the SETPOINT before the first step
        current.append((can_id, payload))
        if can_id == sync:
            steps.append(current)
            current = []
    if answer is None or not steps:
        raise SystemExit(f"{path}: no steps or no TORQUE frame in the run's CAN log")
    return steps, answer


def serial_answer(path: Path, wire: Wire) -> bytes:
    """The first TORQUE frame (COBS, with its 0x00) the firmware sent in a serial run."""
    torque = wire.by_name["TORQUE"].can_id & 0xFF
    for _, direction, frame in read_frame_log(path):
        if direction == "rx" and cobs.decode(frame[:-1])[0] == torque:
            return frame
    raise SystemExit(f"{path}: no TORQUE frame received")


def sil_floor(art: Artifacts, steps: list[list[tuple[int, bytes]]]) -> float:
    """Steps/s of the recorded frames fed to a fresh SIL library (ctypes, the firmware's C)."""
    from pipebot.hil.links.sil_library import SilApp, load_library

    app = SilApp(load_library(art.sil_library))
    torque_seen = 0
    t0 = time.perf_counter()
    for frames in steps:
        for can_id, data in frames:
            torque_seen += len(app.on_message(can_id, data))
    wall = time.perf_counter() - t0
    if torque_seen < len(steps):
        raise SystemExit(f"sil floor: {torque_seen} answers to {len(steps)} steps")
    return len(steps) / wall


def batch_floor(doc: dict, sc: scenario.Scenario, art: Artifacts) -> float | None:
    """Steps/s of the batched engine's C loop for this one robot (metrics off), or None before it landed.

    The whole lockstep step in C (plant, sensors, wire, firmware): what a
    sil run through that loop could reach if its Python around it cost
    nothing. The first call (which may build the library) is not timed.
    """
    if importlib.util.find_spec("pipebot.hil.batch") is None or importlib.util.find_spec("pipebot.hil.batch.engine") is None:
        return None
    from pipebot.hil.batch.engine import run_batch

    run_batch(doc, [sc], art, metrics=False, keep_arrays=False)
    t0 = time.perf_counter()
    runs = run_batch(doc, [sc], art, metrics=False, keep_arrays=False)
    wall = time.perf_counter() - t0
    return int(runs[0].steps) / wall


def _check_steps(steps: list[bytes]) -> None:
    bad = [k for k, s in enumerate(steps) if s.count(0) != FRAMES_PER_STEP]
    if bad:
        raise SystemExit(f"serial floor: step {bad[0]} sent {steps[bad[0]].count(0)} frames, not {FRAMES_PER_STEP}")


def serial_floor(echo: Path, steps: list[bytes], answer: bytes, baud: int) -> float:
    """Steps/s over a pty to link_echo, read as the harness reads: pyserial, ``read_available``."""
    import serial

    from pipebot.hil.links.serial_link import read_available, write_all

    _check_steps(steps)
    with FirmwareProcess(echo, ["pty", str(FRAMES_PER_STEP), answer.hex()], announce="PTY") as fw:
        port = serial.serial_for_url(fw.announced, baudrate=baud, timeout=0.1, write_timeout=1.0)
        try:
            t0 = time.perf_counter()
            for data in steps:
                write_all(port, data)
                got = 0
                deadline = time.monotonic() + ANSWER_TIMEOUT_S
                while got < 1:
                    chunk = read_available(port, max(0.0, deadline - time.monotonic()))
                    if not chunk:
                        raise SystemExit("serial floor: no answer from link_echo in time")
                    got += chunk.count(0)
            wall = time.perf_counter() - t0
        finally:
            port.close()
    return len(steps) / wall


def pty_floor(echo: Path, steps: list[bytes], answer: bytes) -> float:
    """Steps/s over a pty to link_echo with bare system calls: ``os.write``, ``select``, ``os.read``."""
    import select
    import termios
    import tty

    _check_steps(steps)
    with FirmwareProcess(echo, ["pty", str(FRAMES_PER_STEP), answer.hex()], announce="PTY") as fw:
        fd = os.open(fw.announced, os.O_RDWR | os.O_NOCTTY)
        try:
            tty.setraw(fd, termios.TCSANOW)
            t0 = time.perf_counter()
            for data in steps:
                os.write(fd, data)
                got = 0
                while got < 1:
                    if not select.select([fd], [], [], ANSWER_TIMEOUT_S)[0]:
                        raise SystemExit("pty floor: no answer from link_echo in time")
                    got += os.read(fd, 4096).count(0)
            wall = time.perf_counter() - t0
        finally:
            os.close(fd)
    return len(steps) / wall


def can_floor(echo: Path, steps: list[list[tuple[int, bytes]]], answer: tuple[int, bytes], channel: str) -> float:
    """Steps/s through the socketcand hub: python-can sends a step's frames, link_echo answers one."""
    import can

    from pipebot.hil.links.can_hub.server import CanHub

    can_id, data = answer
    reply = f"< send {can_id:03X} {len(data)} " + "".join(f"{b:02X} " for b in data) + ">"
    hub = CanHub("127.0.0.1", 0)
    hub.start()
    try:
        args = ["socketcand", "127.0.0.1", str(hub.port), channel, str(FRAMES_PER_STEP), reply.encode().hex()]
        with FirmwareProcess(echo, args, announce="CAN"):
            bus = can.Bus(interface="socketcand", host="127.0.0.1", port=hub.port, channel=channel, tcp_tune=True)
            try:
                if not hub.wait_for_listeners(channel, 2, timeout=2.0):
                    raise SystemExit("can floor: link_echo did not join the hub within 2 s")
                msgs = [[can.Message(arbitration_id=i, data=d, is_extended_id=False) for i, d in frames]
                        for frames in steps]
                t0 = time.perf_counter()
                for frames in msgs:
                    for m in frames:
                        bus.send(m, timeout=1.0)
                    got = bus.recv(timeout=ANSWER_TIMEOUT_S)
                    if got is None:
                        raise SystemExit("can floor: no answer from link_echo in time")
                    if got.arbitration_id != can_id:  # not our own frame back: the echo's answer
                        raise SystemExit(f"can floor: got frame {got.arbitration_id:#x}, not the answer {can_id:#x}")
                wall = time.perf_counter() - t0
            finally:
                bus.shutdown()
    finally:
        hub.stop()
    return len(steps) / wall


def pair(transport: str, doc: dict, sc: scenario.Scenario, art: Artifacts, wire: Wire, echo: Path,
         folder: Path) -> tuple[float, dict[str, float]]:
    """One harness run and its floors, back to back: (harness steps/s, {floor name: steps/s})."""
    if transport == "pil":
        pil = _bench_pil_link()
        h = pil.harness_run(doc, sc, art, wire, folder, "cortex-m3")
        handshake, steps = pil.step_groups(h["log"], wire)
        floor = pil.floor_run(art.elf, "cortex-m3", wire, handshake, steps)["steps_per_s"]
        return h["steps_per_s"], {"QEMU UART, the PIL image answers (bench_pil_link.py)": floor}
    opts = TransportOptions(transport)
    r = run(doc, sc, art, opts, folder, plot=False, progress=False)
    if r.outcome.error:
        raise SystemExit(f"{transport}: {r.outcome.error}")
    harness = r.outcome.steps_done / r.outcome.wall_s
    can_steps, can_answer = can_log_steps(folder / "can.log", wire)
    if transport == "sil":
        floors = {"SIL library alone (recorded frames, ctypes)": sil_floor(art, can_steps)}
        batch = batch_floor(doc, sc, art)
        if batch is not None:
            floors["batched engine's C loop, N = 1 (run_batch, metrics off)"] = batch
        return harness, floors
    if transport == "serial":
        _, steps = _bench_pil_link().step_groups(folder / "serial_frames.log", wire)
        answer = serial_answer(folder / "serial_frames.log", wire)
        return harness, {"pty echo, read as the harness reads (pyserial, read_available)":
                         serial_floor(echo, steps, answer, opts.baud),
                         "pty echo, bare os.write / select / os.read": pty_floor(echo, steps, answer)}
    if transport == "can":
        return harness, {"hub echo, python-can socketcand client (tcp_tune)":
                         can_floor(echo, can_steps, can_answer, opts.can_channel)}
    raise SystemExit(f"--transports: unknown transport {transport!r} ({', '.join(TRANSPORTS)})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--transports", default=",".join(TRANSPORTS))
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    transports = args.transports.split(",")
    unknown = [t for t in transports if t not in TRANSPORTS]
    if unknown or args.repeat < 1:
        raise SystemExit(f"bench_transport_floors: --transports takes {','.join(TRANSPORTS)}, got {unknown[0]!r}"
                         if unknown else "bench_transport_floors: --repeat must be at least 1")
    if "pil" in transports and not (shutil.which("qemu-system-arm") and shutil.which("arm-none-eabi-gcc")):
        print("pil: qemu-system-arm or arm-none-eabi-gcc missing: skipped")
        transports.remove("pil")
    design = make_design(config.load(preset="paper"))
    sc = scenario.load("paper-3")
    with tempfile.TemporaryDirectory(prefix="bench-floors-") as tmp:
        try:
            art = build_firmware(design.doc, Path(tmp) / "build", "gcc")
            if "pil" in transports:
                art = replace(art, elf=build_firmware(design.doc, Path(tmp) / "build", target="cortex-m3").elf)
        except UserError as exc:
            raise SystemExit(f"bench_transport_floors: {exc}") from None
        wire = Wire(art.generated / "pipebot.dbc")
        echo = build_echo(Path(tmp))
        print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
              f"Python {platform.python_version()}; {sc.name}, lockstep, {args.repeat} pairs per transport")
        table = []
        for t in transports:
            load0 = os.getloadavg()[0]
            hs: list[float] = []
            fs: dict[str, list[float]] = {}
            for i in range(args.repeat):
                h, floors = pair(t, design.doc, sc, art, wire, echo, Path(tmp) / f"{t}{i}")
                hs.append(h)
                for name, f in floors.items():
                    fs.setdefault(name, []).append(f)
                print(f"  {t} pair {i}: harness {h:,.0f} steps/s, floors "
                      + ", ".join(f"{f:,.0f}" for f in floors.values()), file=sys.stderr, flush=True)
            table.append((t, hs, fs, load0, os.getloadavg()[0]))
        print("| transport | harness steps/s (median) | x real time | floor | floor steps/s (median) "
              "| floor x real time | harness / floor (median of pairs) | harness runs | floor runs | load before, after |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for t, hs, fs, l0, l1 in table:
            h = statistics.median(hs)
            for name, runs in fs.items():
                f = statistics.median(runs)
                ratio = statistics.median(a / b for a, b in zip(hs, runs))
                print(f"| {t} | {h:,.0f} | {h / 1000:.1f} | {name} | {f:,.0f} | {f / 1000:.1f} | {ratio:.2f} | "
                      + ", ".join(f"{x:,.0f}" for x in hs) + " | " + ", ".join(f"{x:,.0f}" for x in runs)
                      + f" | {l0:.2f}, {l1:.2f} |")

if __name__ == "__main__":
    main()
