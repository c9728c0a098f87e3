"""PIL link: the harness's lockstep steps per second over QEMU beside a minimal loop on the same link.

Method: design the ``paper`` preset and build the Cortex-M3 image, then,
``--repeat`` times (default 5), alternately:

- **harness**: scenario paper-3 (2,000 steps) in lockstep over ``pil``, as
  ``pipebot hil --transport pil`` runs it (:func:`pipebot.hil.runners.session.open_link`,
  :func:`pipebot.hil.runners.lockstep.run_lockstep`: plant, sensors, wire codec,
  SerialLink, the CyclePort tap, the recorder); steps / wall time of the run
  loop (QEMU's boot and the handshakes excluded, as ``metrics.json``'s
  ``steps_per_s``), the port's reads per step, and the instruction count of
  every step;
- **floor**: a fresh QEMU with the same image, the same PIL_HELLO and the
  same TCP socket (pyserial's, TCP_NODELAY), then the very bytes the harness
  sent (its ``serial_frames.log``), one step at a time: write the step's
  frames in one call, ``recv`` until the TORQUE frame has arrived, split on
  0x00 and COBS-decode only to find PIL_CYCLES and TORQUE (no CRC check, no
  plant, no recorder). What the harness could reach if the harness cost
  nothing.

Then the medians, the floor/harness ratio (of the medians, and the median
of the per-pair ratios: a pair shares the machine's load), and the floor's
instruction counts against the harness's, step for step: the same steps,
and equal but for about one step in 2,000 that differs by one instruction
between any two runs (QEMU's ``-icount`` clock gains 2-3 ticks inside such
a step; see hil/links/pil/frames.py).

Run: ``python benchmarks/bench_pil_link.py [--repeat 5] [--core cortex-m3]``
(needs qemu-system-arm and arm-none-eabi-gcc).
"""
from __future__ import annotations

import argparse
import os
import platform
import select
import socket
import statistics
import struct
import tempfile
import time
from pathlib import Path

from cobs import cobs

from pipebot.designer import config
from pipebot.designer.design import make_design
from pipebot.common.errors import UserError
from pipebot.designer.firmware_build import Artifacts, build_firmware
from pipebot.hil.links.pil import frames, qemu
from pipebot.hil.links.serial_link import read_frame_log
from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.results.recorder import Recorder
from pipebot.hil.robot import scenario
from pipebot.hil.runners.lockstep import run_lockstep
from pipebot.hil.runners.session import TransportOptions, open_link

ANSWER_TIMEOUT_S = 1.0


def harness_run(doc: dict, sc: scenario.Scenario, art: Artifacts, wire: Wire, folder: Path, core: str) -> dict:
    """One lockstep run over pil; steps/s, reads per step, ``[(STEP, instructions)]``."""
    folder.mkdir(parents=True, exist_ok=True)
    extras: dict = {}
    recorder = Recorder(folder)
    try:
        with open_link(TransportOptions("pil", core=core), art, wire, folder, extras) as link:
            port = extras["qemu"].port
            reads0 = getattr(port, "reads", None)
            out = run_lockstep(doc, sc, link, wire, recorder)
            reads = getattr(port, "reads", None)
            counts = extras["qemu"].instructions()
    finally:
        recorder.close()
    if out.error:
        raise SystemExit(f"harness: {out.error}")
    per_step = (reads - reads0) / out.steps_done if reads is not None and reads0 is not None else None
    return {"steps_per_s": out.steps_done / out.wall_s, "reads_per_step": per_step, "counts": counts,
            "log": folder / "serial_frames.log"}


def step_groups(log: Path, wire: Wire) -> tuple[bytes, list[bytes]]:
    """The bytes the harness sent: (before the first IMU, [each step's frames up to its SYNC])."""
    imu, wheels = (wire.by_name[n].can_id & 0xFF for n in ("IMU", "SYNC"))
    handshake, steps, current = b"", [], b""
    for _, direction, frame in read_frame_log(log):
        if direction != "tx":
            continue
        msg_id = cobs.decode(frame[:-1])[0]
        if not steps and not current and msg_id != imu:
            handshake += frame  # the SETPOINT (or SETPOINTs, if the handshake retried) before step 0
            continue
        current += frame
        if msg_id == wheels:
            steps.append(current)
            current = b""
    return handshake, steps


def _frames(sock: socket.socket, buf: bytearray, deadline: float) -> list[bytes]:
    """Wait (bounded) for bytes and take all there are (one ``recv``); the payloads of the frames they end."""
    left = deadline - time.monotonic()
    if left <= 0 or not select.select([sock], [], [], left)[0]:
        raise SystemExit("floor: no answer from the firmware in time")
    chunk = sock.recv(1 << 16)
    if not chunk:
        raise SystemExit("floor: QEMU closed the connection")
    buf += chunk
    *done, rest = bytes(buf).split(b"\x00")
    buf[:] = rest
    return [cobs.decode(f) for f in done if f]


def floor_run(elf: Path, core: str, wire: Wire, handshake: bytes, steps: list[bytes]) -> dict:
    """The minimal loop: the harness's bytes, one step at a time, to a fresh QEMU."""
    torque, status = (wire.by_name[n].can_id & 0xFF for n in ("TORQUE", "STATUS"))
    counts: list[tuple[int, int]] = []
    buf = bytearray()
    with qemu.QemuFirmware(elf, core) as q:
        sock = q.raw_port._socket  # noqa: SLF001 - the floor talks to pyserial's own socket, nothing on top
        sock.sendall(handshake)
        seen = False
        deadline = time.monotonic() + qemu.HELLO_TIMEOUT_S
        while not seen:
            seen = any(p[0] == status for p in _frames(sock, buf, deadline))
        reads = 0
        t0 = time.perf_counter()
        for k, data in enumerate(steps):
            sock.sendall(data)
            deadline = time.monotonic() + ANSWER_TIMEOUT_S
            ticks, answered = None, False
            while not answered:
                reads += 1
                for p in _frames(sock, buf, deadline):  # payload = msg_id | seq | data | crc
                    if p[0] == frames.PIL_CYCLES_ID:
                        ticks = struct.unpack_from("<I", p, 2)[0]
                    answered = answered or p[0] == torque
            if ticks is not None:
                counts.append((k, frames.ticks_to_instructions(ticks)))
        wall = time.perf_counter() - t0
    return {"steps_per_s": len(steps) / wall, "reads_per_step": reads / len(steps), "counts": counts}


def compare_counts(a: list[tuple[int, int]], b: list[tuple[int, int]]) -> tuple[int, int]:
    """Steps whose instruction counts agree, and the largest difference; exits if the steps do not align."""
    if [k for k, _ in a] != [k for k, _ in b]:
        raise SystemExit(f"the instruction counts are not for the same steps ({len(a)} and {len(b)} counts)")
    diffs = [abs(x - y) for (_, x), (_, y) in zip(a, b)]
    return sum(d == 0 for d in diffs), max(diffs, default=0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--core", default="cortex-m3", choices=sorted(qemu.MACHINES))
    ap.add_argument("--scenario", default="paper-3")
    args = ap.parse_args()
    design = make_design(config.load(preset="paper"))
    sc = scenario.load(args.scenario)
    with tempfile.TemporaryDirectory() as tmp:
        try:
            art = build_firmware(design.doc, Path(tmp) / "build", target=args.core)
        except UserError as exc:
            raise SystemExit(f"bench_pil_link: {exc}") from None
        wire = Wire(art.generated / "pipebot.dbc")
        print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
              f"Python {platform.python_version()}, load {os.getloadavg()[0]:.2f}")
        h_rates, f_rates, h_reads, f_reads = [], [], [], []
        for i in range(args.repeat):
            h = harness_run(design.doc, sc, art, wire, Path(tmp) / f"run{i}", args.core)
            handshake, steps = step_groups(h["log"], wire)
            f = floor_run(art.elf, args.core, wire, handshake, steps)
            same, worst = compare_counts(h["counts"], f["counts"])
            h_rates.append(h["steps_per_s"])
            f_rates.append(f["steps_per_s"])
            h_reads.append(h["reads_per_step"])
            f_reads.append(f["reads_per_step"])
            print(f"run {i}: harness {h['steps_per_s']:,.0f} steps/s, floor {f['steps_per_s']:,.0f} steps/s, "
                  f"ratio {f['steps_per_s'] / h['steps_per_s']:.2f}; reads per step: harness "
                  + (f"{h['reads_per_step']:.2f}" if h["reads_per_step"] is not None else "n/a")
                  + f", floor {f['reads_per_step']:.2f}; instruction counts: {same} of {len(h['counts'])} equal"
                  + (f", the others within {worst}" if same < len(h["counts"]) else ""))
        hm, fm = statistics.median(h_rates), statistics.median(f_rates)
        paired = statistics.median(f / h for f, h in zip(f_rates, h_rates))
        print(f"| {args.scenario} {args.core} | harness {hm:,.0f} steps/s | floor {fm:,.0f} steps/s | "
              f"floor/harness {fm / hm:.2f} of the medians, {paired:.2f} median of the {args.repeat} pairs |")
        print("harness runs: " + ", ".join(f"{x:,.0f}" for x in h_rates))
        print("floor runs:   " + ", ".join(f"{x:,.0f}" for x in f_rates))
        print("reads per step, harness: " + ", ".join("n/a" if x is None else f"{x:.2f}" for x in h_reads)
              + "; floor: " + ", ".join(f"{x:.2f}" for x in f_reads))


if __name__ == "__main__":
    main()
