"""Running the comparison image in QEMU: every variant's step on the same inputs, timed with SysTick.

Each step is timed as the PIL link times the product (``-icount shift=7``:
instructions = round(ticks * 40 / 128)) and its torques returned, for the
three variants at once (cl_bench_main.c answers ``S tau*9 ticks*3``).
"""
from __future__ import annotations

import struct
import time
from dataclasses import dataclass

from cmsis_dsp import qemu_console
from cmsis_dsp.cl_tools import BenchError

STEP_TIMEOUT_S = 10.0
STEP_BYTES = 16          # a step of `B`: 8 int16 (cl_bench_main.c)
VARIANTS = ("cmsis", "generic", "design")
LABELS = {"cmsis": "CMSIS-style (mat-vec + 3 PIDs)", "generic": "pipebot generic pb_ctrl_step_q",
          "design": "pipebot specialised pb_ctrl_step_design_q"}


@dataclass
class Trace:
    """Per variant: each step's three torques, and its SysTick ticks."""

    tau: dict[str, list[list[int]]]   # variant -> per step
    ticks: dict[str, list[int]]


def run_inputs(q, x, omega, v_ref, prime: bool, chunk: int | None = None) -> Trace:
    """Reset (primed or not), then the steps in binary (``B n``), ``chunk`` at a time; the answers.

    ``chunk`` defaults to what the image's RX ring holds with room to spare
    (qemu_console.max_steps_in_flight): each chunk is answered before the
    next is sent, so no byte can find the ring full.
    """
    chunk = chunk or qemu_console.max_steps_in_flight(len(b"B 99\n"), STEP_BYTES)
    if q.ask(f"Z {int(prime)}", STEP_TIMEOUT_S) != "Z":
        raise BenchError("the comparison image did not take Z")
    steps = [struct.pack("<8h", *xi, *wi, vi) for xi, wi, vi in zip(x, omega, v_ref)]
    answers: list[str] = []
    for k in range(0, len(steps), chunk):
        part = steps[k:k + chunk]
        q.send_bytes(f"B {len(part)}\n".encode() + b"".join(part))
        try:
            answers += [q.readline(STEP_TIMEOUT_S) for _ in part]
        except qemu_console.ConsoleError as exc:
            raise type(exc)(f"{exc}; at step {len(answers)} of {len(steps)}: {diagnose_silence(q, chunk)}") from exc
    tr = Trace({v: [] for v in VARIANTS}, {v: [] for v in VARIANTS})
    for ans in answers:
        f = ans.split()
        if f[0] != "S" or len(f) != 13:
            raise BenchError(f"the comparison image answered {ans!r}")
        n = [int(a) for a in f[1:]]
        for k, v in enumerate(VARIANTS):
            tr.tau[v].append(n[3 * k:3 * k + 3])
            tr.ticks[v].append(n[9 + k])
    return tr


def diagnose_silence(q, chunk: int) -> str:
    """After a timeout: complete any half-read ``B`` with zero bytes, then ask ``D``; what it says."""
    try:
        q.send_bytes(bytes(STEP_BYTES * chunk) + b"\nD\n")
        deadline = time.monotonic() + 2.0
        while (left := deadline - time.monotonic()) > 0:
            line = q.readline(left)
            if line.startswith("D "):
                dropped = int(line.split()[1])
                return (f"the image's RX ring dropped {dropped} bytes" if dropped
                        else "the image lost no byte and answers again: the wait was on QEMU or the host")
    except (qemu_console.ConsoleError, ValueError) as exc:
        return f"the image does not answer D either ({exc})"
    return "the image does not answer D within 2 s"


def instructions(ticks: list[int]) -> list[int]:
    from pipebot.hil.links.pil.frames import ticks_to_instructions

    return [ticks_to_instructions(t) for t in ticks]
