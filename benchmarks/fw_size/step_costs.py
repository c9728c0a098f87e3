"""The cost of one control step on each core: instructions over PIL, the step's flash and stack.

pipebot's two steps (specialised and generic) are timed over processor-in-the-loop
on the paper-3 inputs (paper-3 recorded over sil, its raw inputs replayed in
lockstep to the image in QEMU with ``-icount shift=7``: hil/links/pil/,
PIL_CYCLES; every torque must equal the recording's); the CMSIS-DSP-style step
of benchmarks/bench_cmsis_compare.py (cmsis_dsp/) on the same inputs, and with
a CMSIS-DSP checkout on the library itself.
"""
from __future__ import annotations

import os
import statistics
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cmsis_dsp import cl_image, cl_inputs, cl_run, qemu_console
from fw_size.image_sizes import NM, REPO, STEP_FUNCTION, TARGETS, TOOL_TIMEOUT_S, TargetSize, run_tool

REPLY_TIMEOUT_S = 5.0


def symbol_size(elf: Path, name: str) -> int:
    """Bytes of a function in the image (``arm-none-eabi-nm -S``); 0 if the linker dropped it."""
    for line in run_tool([NM, "-S", str(elf)]).splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[3] == name:
            return int(parts[1], 16)
    return 0


def step_stack(target: str, gen: Path) -> dict[str, int]:
    """Static stack of each step function: its source compiled alone with the image's flags and -fstack-usage."""
    fw = REPO / "firmware"
    env = {k: v for k, v in os.environ.items() if k not in ("CFLAGS", "CPPFLAGS", "CM_CFLAGS")}
    flags = subprocess.run(["make", "-s", "-C", str(fw), f"{target}-flags"], capture_output=True, text=True,
                           check=True, timeout=TOOL_TIMEOUT_S, env=env).stdout.split()
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for ctrl, src in (("generic", fw / "core" / "pb_control.c"), ("design", gen / "pb_ctrl_step_design.c")):
            obj = Path(tmp) / f"{ctrl}.o"
            run_tool(["arm-none-eabi-gcc", f"-I{fw / 'core'}", f"-I{gen}", *flags, "-fstack-usage", "-c", "-o",
                  str(obj), str(src)])
            for line in obj.with_suffix(".su").read_text().splitlines():
                loc, nbytes, _kind = line.rsplit(None, 2)
                if loc.rsplit(":", 1)[-1] == STEP_FUNCTION[ctrl]:
                    out[ctrl] = int(nbytes)
    return out


@dataclass
class StepCost:
    target: str
    step: str                      # "design", "generic", "cmsis", "cmsis-dsp"
    instructions: tuple[int, float, int] | None  # min / median / max; None with --no-run
    flash: int
    stack: int
    image_stack: int | None = None  # the image's stack high-water mark after the run (PIL_HELLO)
    steps: int = 0
    bit_identical: bool | None = None  # the torques equal the recording's


def pil_paper3(elf: Path, target: str, wire, rec) -> tuple[list[int], int, bool]:
    """Replay the recorded inputs to the image in lockstep over PIL: instructions per step, stack, torques equal."""
    from pipebot.hil.links.pil import qemu
    from pipebot.hil.links.serial_link import SerialLink

    def recv(link, deadline):
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise RuntimeError(f"{elf.name}: no answer from the firmware in QEMU within {REPLY_TIMEOUT_S:g} s")
            got = link.recv(left)
            if got is not None:
                return wire.decode(*got)

    equal, v_ref = True, None
    with qemu.QemuFirmware(elf, target, wire=wire) as q:
        link = SerialLink(q.port, {m.can_id & 0xFF: m.can_id for m in wire.by_name.values()})
        for k, (x, w, v) in enumerate(zip(rec.x, rec.omega, rec.v_ref)):
            if v != v_ref:
                link.send(*wire.encode("SETPOINT", {"V_REF": v, "MODE": 0}))
                name, _ = recv(link, time.monotonic() + REPLY_TIMEOUT_S)
                assert name == "STATUS", name
                v_ref = v
            link.send(*wire.encode("IMU", {"PHI": x[0], "PHIDOT": x[1], "PSI": x[2], "PSIDOT": x[3]}))
            link.send(*wire.encode("WHEELS", {"OMEGA1": w[0], "OMEGA2": w[1], "OMEGA3": w[2], "STEP": k}))
            link.send(*wire.encode("SYNC", {"STEP": k}))
            deadline = time.monotonic() + REPLY_TIMEOUT_S
            name, raw = recv(link, deadline)
            while name != "TORQUE":
                name, raw = recv(link, deadline)
            equal = equal and [raw["TAU1"], raw["TAU2"], raw["TAU3"]] == rec.tau[k] and raw["STEP"] == k
        counts = [n for _, n in q.instructions()]
        stack = q.query().stack_used
    return counts, stack, equal


def _summary(counts: list[int]) -> tuple[int, float, int]:
    return min(counts), statistics.median(counts), max(counts)


def step_costs(doc: dict[str, Any], sizes: list[TargetSize], build_dir: Path, run: bool,
               cmsis_dsp: Path | None = None) -> list[StepCost]:
    """Both pipebot steps and the CMSIS-style step, per target, on the paper-3 inputs."""
    from pipebot.hil.links.wire_codec import Wire

    gen = build_dir.resolve() / "generated"
    rec = wire = None
    if run:
        rec_dir = build_dir.resolve() / "size_report" / "paper-3"
        if not (rec_dir / "can.log").is_file():
            cl_inputs.record_paper3(doc, build_dir.resolve(), rec_dir)
        rec = cl_inputs.read_recording(rec_dir, gen / "pipebot.dbc")
        wire = Wire(gen / "pipebot.dbc")
    out = []
    for target in TARGETS:
        stack = step_stack(target, gen)
        for s in (s for s in sizes if s.target == target):
            cost = StepCost(target, s.ctrl, None, symbol_size(s.elf, STEP_FUNCTION[s.ctrl]), stack[s.ctrl])
            if run:
                counts, cost.image_stack, cost.bit_identical = pil_paper3(s.elf, target, wire, rec)
                if not cost.bit_identical:
                    raise RuntimeError(f"{s.label}: the torques over PIL differ from the sil recording's")
                cost.instructions, cost.steps = _summary(counts), len(counts)
            out.append(cost)
        images = [("cmsis", cl_image.build(doc, build_dir.resolve(), target))]
        if cmsis_dsp is not None:
            images.append(("cmsis-dsp", cl_image.build(doc, build_dir.resolve(), target, cmsis_dsp.resolve())))
        for step, img in images:
            cost = StepCost(target, step, None, img.flash["cmsis"], img.stack["cmsis"])
            if run:
                with qemu_console.QemuConsole(img.elf, target) as q:
                    tr = cl_run.run_inputs(q, rec.x, rec.omega, rec.v_ref, prime=False)
                counts = cl_run.instructions(tr.ticks["cmsis"])
                cost.instructions, cost.steps = _summary(counts), len(counts)
                cost.bit_identical = tr.tau["cmsis"] == rec.tau
            out.append(cost)
    return out
