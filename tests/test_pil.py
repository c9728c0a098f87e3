"""Processor in the loop: the Cortex-M images running in QEMU (hil/links/pil/).

The M3 image boots on mps2-an385, answers SETPOINT with STATUS carrying the
design hash, and runs 300 lockstep steps whose torques are those of the
bit-true model (designer.bittrue), every step with its instruction count
(PIL_CYCLES); the M4 image does the same once, shorter, on mps2-an386. The
instruction counts are checked against an instruction trace of QEMU; the
realtime mode, the fault report and the start-up errors are checked too, and
the reading of the socket: one read takes every byte that has arrived, and
each count stays paired with its step however the bytes arrive (a real TCP
server on loopback in QEMU's place).
Frames are hil/links/framing.py's and messages hil/wire_codec.Wire's, through
hil.links.SerialLink, as the harness runs them.

Skipped, saying why, without qemu-system-arm or arm-none-eabi-gcc (except
the tests of the decoding helpers, which need neither). Every wait has a
deadline and QEMU is always stopped (context managers).
"""
from __future__ import annotations

import math
import random
import re
import shutil
import socket
import statistics
import struct
import subprocess
import threading
import time
from fractions import Fraction
from pathlib import Path

import pytest

import ctools
import hostfw
from pipebot.designer import bittrue, config
from pipebot.designer.design import make_design
from pipebot.common.errors import UserError
from pipebot.hil.contract.run_errors import LinkError
from pipebot.hil.links.pil import cpu_claim, cycle_port, frames, qemu
from pipebot.hil.links.framing import Frame, encode_frame
from pipebot.hil.links.serial_link import SerialLink, read_frame_log
from pipebot.hil.links.wire_codec import Wire

pytest.importorskip("serial", reason="pyserial is needed for the socket:// port")

REPLY_TIMEOUT_S = 5.0
STEPS_M3 = 300
STEPS_M4 = 100
TRACE_STEPS = 3
TRACE_MAX_BYTES = 200 << 20
FIRMWARE = ctools.REPO / "firmware"
STEP_INSTRUCTIONS = (100, 3000)
"""Open bounds on one control step's count: ~29 multiplies of work, generic (~580) or specialised step."""


def _need(tool: str, hint: str) -> None:
    if shutil.which(tool) is None:
        pytest.skip(f"{tool} is not installed ({hint})")


def _need_all() -> None:
    _need("qemu-system-arm", "apt-get install --no-install-recommends qemu-system-arm")
    _need("arm-none-eabi-gcc", "apt-get install --no-install-recommends gcc-arm-none-eabi libnewlib-arm-none-eabi")
    _need("make", "apt-get install make")


@pytest.fixture(scope="module")
def design():
    return make_design(config.load(preset="paper"))


@pytest.fixture(scope="module")
def built(design, tmp_path_factory):
    """(target -> ELF, Wire, build root) for both cores."""
    _need_all()
    from pipebot.designer.firmware_build import build_firmware

    root = tmp_path_factory.mktemp("pil")
    elfs = {}
    for t in qemu.MACHINES:
        try:
            elfs[t] = build_firmware(design.doc, root, target=t).elf
        except UserError as exc:
            raise AssertionError(f"the {t} build failed: {exc}") from None
    return elfs, Wire(root / "generated" / "pipebot.dbc"), root


# ---- the harness side -------------------------------------------------------

def _serial_link(q: qemu.QemuFirmware, wire: Wire) -> SerialLink:
    return SerialLink(q.port, {c.can_id & 0xFF: c.can_id for c in wire.by_name.values()})


def _recv(link: SerialLink, wire: Wire, deadline: float) -> tuple[str, dict[str, int]]:
    while True:
        left = deadline - time.monotonic()
        assert left > 0, "no answer from the firmware in QEMU in time"
        got = link.recv(left)
        if got is not None:
            return wire.decode(*got)


def _until_torque(link: SerialLink, wire: Wire) -> list[tuple[str, dict[str, int]]]:
    deadline = time.monotonic() + REPLY_TIMEOUT_S
    answer = [_recv(link, wire, deadline)]
    while answer[-1][0] != "TORQUE":
        answer.append(_recv(link, wire, deadline))
    return answer


def _send(link: SerialLink, wire: Wire, name: str, **raw: int) -> None:
    link.send(*wire.encode(name, raw))


def _start(link, wire, design, v_ref: int, first: bool = True) -> dict[str, int]:
    """SETPOINT; its STATUS (the first answer in lockstep; realtime periods may come first)."""
    _send(link, wire, "SETPOINT", V_REF=v_ref, MODE=0)
    deadline = time.monotonic() + REPLY_TIMEOUT_S
    name, status = _recv(link, wire, deadline)
    while not first and name != "STATUS":
        name, status = _recv(link, wire, deadline)
    assert name == "STATUS", name
    assert status["DESIGN_HASH"] == int(design.hash[:8], 16)
    return status


def _lockstep(q, link, wire, design, steps: int, seed: int) -> tuple[float, int, dict]:
    """`steps` random lockstep steps, each TORQUE checked against bittrue; (seconds, saturated, last answer)."""
    rng = random.Random(seed)
    v_ref = 1000
    _start(link, wire, design, v_ref)
    state = bittrue.ControllerState()
    saturated = 0
    t0 = time.perf_counter()
    answer: list = []
    for k in range(steps):
        x, omega = hostfw.random_inputs(rng, wire.db)
        _send(link, wire, "IMU", PHI=x[0], PHIDOT=x[1], PSI=x[2], PSIDOT=x[3])
        _send(link, wire, "WHEELS", OMEGA1=omega[0], OMEGA2=omega[1], OMEGA3=omega[2], STEP=k)
        _send(link, wire, "SYNC", STEP=k)
        answer = _until_torque(link, wire)
        torque = answer[-1][1]
        expected = bittrue.step(design.fixed, state, x, omega, v_ref)
        assert torque["STEP"] == k
        assert [torque["TAU1"], torque["TAU2"], torque["TAU3"]] == expected, f"step {k}: inputs {x} {omega}"
        saturated += any(abs(t) == design.fixed.pid["tau_limit"] for t in expected)
    return time.perf_counter() - t0, saturated, dict(answer)


def _report(capsys, line: str) -> None:
    with capsys.disabled():
        print(f"\n{line}")


# ---- lockstep, bit-true, with instruction counts ----------------------------

def test_m3_runs_300_lockstep_steps_bit_true_with_an_instruction_count_each(built, design, capsys, tmp_path):
    elfs, wire, _ = built
    rx_log = tmp_path / "rx.log"
    with qemu.QemuFirmware(elfs["cortex-m3"], "cortex-m3", wire=wire, frame_log=rx_log) as q:
        assert q.hello.design_hash32 == int(design.hash[:8], 16) and q.hello.core == 3
        assert q.hello.mode == "lockstep"
        link = _serial_link(q, wire)
        seconds, saturated, _ = _lockstep(q, link, wire, design, STEPS_M3, seed=20240611)
        assert 0 < saturated < STEPS_M3, saturated  # both regimes: the comparison means something
        # the PIL frames did not disturb the application: no rejects, no gaps
        _send(link, wire, "WHEELS", OMEGA1=0, OMEGA2=0, OMEGA3=0, STEP=STEPS_M3)
        _send(link, wire, "SYNC", STEP=STEPS_M3)
        last = dict(_until_torque(link, wire))
        c = last["COUNTERS"]
        assert c["RX_OK"] == 1 + 3 * STEPS_M3 + 2 and c["RX_REJECTED"] == 0 and c["SEQ_GAPS"] == 0, c
        instr = q.instructions()
        assert [k for k, _ in instr] == list(range(STEPS_M3 + 1)), "one PIL_CYCLES per step, before its TORQUE"
        counts = [n for _, n in instr]
        assert all(STEP_INSTRUCTIONS[0] < n < STEP_INSTRUCTIONS[1] for n in counts), (min(counts), max(counts))
        reads = q.port.reads
        stack = q.query().stack_used
        assert 0 < stack < 1024, stack
    received = sum(len(f) for _, _, f in read_frame_log(rx_log))
    # QEMU's UART sends a byte per guest store; a read takes every byte there, not one (as it once did)
    assert reads < received, (reads, received)
    _report(capsys, f"PIL cortex-m3 (mps2-an385, -icount shift={frames.ICOUNT_SHIFT}): {STEPS_M3} lockstep steps in "
                    f"{seconds:.3f} s = {1000 * seconds / STEPS_M3:.3f} s per 1,000 steps; instructions per "
                    f"step min {min(counts)} median {statistics.median(counts):g} max {max(counts)}; "
                    f"stack used {stack} B")


def test_m4_runs_lockstep_bit_true_once(built, design, capsys):
    elfs, wire, _ = built
    with qemu.QemuFirmware(elfs["cortex-m4"], "cortex-m4", wire=wire) as q:
        assert q.hello.core == 4 and q.hello.design_hash32 == int(design.hash[:8], 16)
        seconds, _, _ = _lockstep(q, _serial_link(q, wire), wire, design, STEPS_M4, seed=7)
        counts = [n for _, n in q.instructions()]
        assert len(counts) == STEPS_M4 and all(STEP_INSTRUCTIONS[0] < n < STEP_INSTRUCTIONS[1] for n in counts)
    _report(capsys, f"PIL cortex-m4 (mps2-an386): {STEPS_M4} lockstep steps, {1000 * seconds / STEPS_M4:.3f} s "
                    f"per 1,000 steps; instructions per step min {min(counts)} median "
                    f"{statistics.median(counts):g} max {max(counts)}")


# ---- the instruction count against an instruction trace ---------------------

def _symbol(elf: Path, name: str) -> tuple[int, int]:
    """(address, size) of a symbol."""
    out = subprocess.run(["arm-none-eabi-nm", "-S", str(elf)], capture_output=True, text=True, check=True,
                         timeout=30).stdout
    for line in out.splitlines():
        parts = line.split()
        if parts[-1] == name:
            return int(parts[0], 16), (int(parts[1], 16) if len(parts) == 4 else 0)
    raise AssertionError(f"{name} not in {elf.name}")


def _wrapped_step(elf: Path) -> str:
    """The control step the image counts: the NAME of its ``__wrap_NAME`` (the Makefile's CTRL_STEP)."""
    out = subprocess.run(["arm-none-eabi-nm", str(elf)], capture_output=True, text=True, check=True,
                         timeout=30).stdout
    names = sorted({m.group(1) for m in re.finditer(r" T __wrap_(\w+)$", out, re.M)})
    assert len(names) == 1, f"{elf.name}: wrapped functions {names}, expected the control step alone"
    return names[0]


_TRACE = re.compile(r"^Trace \d+: 0x[0-9a-f]+ \[[0-9a-f]+/([0-9a-f]+)/")
_NOT_RUN = re.compile(r"^Stopped execution of TB chain before 0x[0-9a-f]+ \[([0-9a-f]+)\]")


def trace_counts(log: Path, before: int, after: int, func: tuple[int, int]) -> list[tuple[int, int]]:
    """(instructions from the `before` read up to the `after` read, of which inside `func`) per window.

    With -singlestep every translation block is one instruction, and
    ``-d exec,nochain`` logs each block as it is entered ("Trace ...:
    [.../PC/...]"). Two cases log a block that did not execute, and are
    undone here:

    - "Stopped execution of TB chain before ... [PC]": the block was entered
      with the instruction budget of -icount used up (a timer deadline, such
      as the SysTick reload, falls in the window), left at once, and entered
      again later;
    - "cpu_io_recompile: rewound execution of TB to PC": an I/O instruction
      (only the two SysTick reads here) re-translated to end its block; a
      window restarts at each `before`, so a repeated first read is harmless.
    """
    lo, hi = func[0], func[0] + func[1]
    out, n, inside, last = [], None, 0, None
    with open(log, errors="replace") as f:
        for line in f:
            m = _TRACE.match(line)
            if not m:
                s = _NOT_RUN.match(line)
                if s and n is not None and last == int(s.group(1), 16):
                    n -= 1
                    inside -= lo <= last < hi
                continue
            pc = last = int(m.group(1), 16)
            if pc == before:
                n, inside = 0, 0
            elif pc == after and n is not None:
                out.append((n, inside))
                n = None
            if n is not None:
                n += 1
                inside += lo <= pc < hi
    return out


@pytest.mark.parametrize("core", ["cortex-m3", "cortex-m4"])
def test_the_instruction_count_is_what_an_instruction_trace_counts(built, design, core, tmp_path, capsys):
    elfs, wire, _ = built
    elf = elfs[core]
    log = tmp_path / "exec.log"
    with qemu.QemuFirmware(elf, core, wire=wire, trace_log=log, hello_timeout=10.0) as q:
        _lockstep(q, _serial_link(q, wire), wire, design, TRACE_STEPS, seed=3)
        measured = [n for _, n in q.instructions()]
    assert log.stat().st_size < TRACE_MAX_BYTES
    before, _ = _symbol(elf, "pb_cm_cvr_read_before")
    after, _ = _symbol(elf, "pb_cm_cvr_read_after")
    step = _wrapped_step(elf)
    traced = trace_counts(log, before, after, _symbol(elf, step))
    assert [n for n, _ in traced] == measured, (traced, measured)
    overhead = {n - inside for n, inside in traced}
    assert len(overhead) == 1, traced  # the wrapper's own instructions do not vary
    _report(capsys, f"{core}: SysTick-decoded {measured} = traced {[n for n, _ in traced]} instructions per step; "
                    f"of which in {step} {[i for _, i in traced]}, call overhead {overhead.pop()}")


# ---- the port's link accounting ---------------------------------------------------

def test_garbage_and_damaged_frames_are_dropped_counted_and_survived(built, design):
    """As tests/test_host_pty.py checks the host port: the same counts from the Cortex-M port."""
    elfs, wire, _ = built
    with qemu.QemuFirmware(elfs["cortex-m3"], "cortex-m3", wire=wire) as q:
        link = _serial_link(q, wire)
        v_ref = 4000
        _start(link, wire, design, v_ref)
        state = bittrue.ControllerState()
        x, omega = [1000, 200, -1500, -100], [800, 900, 1000]

        def step(k):
            _send(link, wire, "IMU", PHI=x[0], PHIDOT=x[1], PSI=x[2], PSIDOT=x[3])
            _send(link, wire, "WHEELS", OMEGA1=omega[0], OMEGA2=omega[1], OMEGA3=omega[2], STEP=k)
            _send(link, wire, "SYNC", STEP=k)
            answer = _until_torque(link, wire)
            t = answer[-1][1]
            assert [t["TAU1"], t["TAU2"], t["TAU3"]] == bittrue.step(design.fixed, state, x, omega, v_ref), k
            return dict(answer)

        for k in range(3):
            step(k)
        rng = random.Random(7)
        imu = wire.by_name["IMU"]
        good = imu.encode({"PHI": 1, "PHIDOT": 2, "PSI": 3, "PSIDOT": 4})
        def frame(msg_id, data):  # frames that take the link's sequence numbers, as SerialLink would
            raw = encode_frame(msg_id, link._seq, data)  # noqa: SLF001 - the test plays the link's own role
            link._seq = (link._seq + 1) & 0xFF  # noqa: SLF001
            return raw

        junk = bytearray()
        junk += bytes(rng.randrange(1, 256) for _ in range(40)) + b"\x00"  # oversized run
        junk += bytes(rng.randrange(0, 256) for _ in range(30)) + b"\x00"  # noise, some 0x00 inside
        lost = 0
        for bit in (3, 17, 40):  # bit-flipped frames: each uses up a sequence number
            f = bytearray(frame(imu.can_id & 0xFF, good))
            lost += 1
            f[bit // 8] ^= 1 << (bit % 8)
            junk += f
        for cut in (2, 5):  # truncated frames, ended early by a delimiter
            lost += 1
            junk += frame(imu.can_id & 0xFF, good)[:cut] + b"\x00"
        from pipebot.hil.links.framing import FrameParser

        twin = FrameParser()
        assert twin.feed(bytes(junk)) == []
        dropped = twin.counters.dropped
        q.port.write(bytes(junk))
        q.port.write(frame(0x55, b"\x01\x02"))  # a good frame with an unknown id
        q.port.write(frame(imu.can_id & 0xFF, good[:7]))  # a good frame, IMU one byte short
        for k in range(3, 101):
            seen = step(k)
        r, c = seen["REJECTS"], seen["COUNTERS"]
        assert r["BAD_FRAME"] == dropped
        assert r["UNKNOWN_ID"] == 1 and r["BAD_LENGTH"] == 1 and r["OUT_OF_RANGE"] == 0
        assert c["RX_REJECTED"] == dropped + 2
        assert c["SEQ_GAPS"] == lost
        assert c["RX_OK"] == 1 + 3 * 101
        assert seen["STATUS"]["STATE"] == 1


@pytest.mark.alone
def test_link_silence_goes_safe_on_the_firmware_clock_and_traffic_brings_it_back(built, design):
    elfs, wire, _ = built
    with qemu.QemuFirmware(elfs["cortex-m3"], "cortex-m3", wire=wire) as q:
        link = _serial_link(q, wire)
        _start(link, wire, design, 3000)
        _send(link, wire, "IMU", PHI=500, PHIDOT=0, PSI=500, PSIDOT=0)
        _send(link, wire, "WHEELS", OMEGA1=100, OMEGA2=100, OMEGA3=100, STEP=0)
        _send(link, wire, "SYNC", STEP=0)
        _until_torque(link, wire)
        start = time.monotonic()
        name, status = _recv(link, wire, start + 4.0)
        waited = time.monotonic() - start
        assert name == "STATUS" and (status["STATE"], status["REASON"]) == (2, 3)  # SAFE, LINK_TIMEOUT
        # 1 s of the firmware's SysTick; idle, QEMU's -icount clock follows the host's (sleep=on)
        assert 0.8 <= waited <= 2.0, waited
        _send(link, wire, "IMU", PHI=500, PHIDOT=0, PSI=500, PSIDOT=0)
        _send(link, wire, "WHEELS", OMEGA1=100, OMEGA2=100, OMEGA3=100, STEP=1)
        _send(link, wire, "SYNC", STEP=1)
        answer = dict(_until_torque(link, wire))
        assert answer["STATUS"]["STATE"] == 1 and any(answer["TORQUE"][f"TAU{i}"] for i in (1, 2, 3))


# ---- realtime -------------------------------------------------------------------

@pytest.mark.alone
def test_realtime_mode_ticks_on_the_firmware_clock(built, design):
    elfs, wire, _ = built
    with qemu.QemuFirmware(elfs["cortex-m3"], "cortex-m3", mode="realtime", wire=wire) as q:
        assert q.hello.mode == "realtime"
        link = _serial_link(q, wire)
        _start(link, wire, design, 3000, first=False)  # the firmware ticks already: TORQUEs may come first
        steps, states = [], set()
        end = time.monotonic() + 0.5
        k = 0
        while time.monotonic() < end:
            _send(link, wire, "IMU", PHI=100, PHIDOT=0, PSI=100, PSIDOT=0)
            _send(link, wire, "WHEELS", OMEGA1=0, OMEGA2=0, OMEGA3=0, STEP=k)
            k = (k + 1) & 0xFFFF
            while (got := link.recv(0.0005)) is not None:
                name, sig = wire.decode(*got)
                if name == "TORQUE":
                    steps.append(sig["STEP"])
                elif name == "STATUS":
                    states.add(sig["STATE"])
        assert len(steps) >= 100, f"only {len(steps)} periods in 0.5 s at 1 kHz"
        assert all(b > a for a, b in zip(steps, steps[1:])), "STEP is the firmware's own increasing tick"
        assert 1 in states, f"never reached RUN: {states}"
        assert q.cycles, "realtime periods in RUN report their instruction counts too"


# ---- faults and start-up errors ------------------------------------------------

def test_a_hardfault_is_reported_as_one_line(built, tmp_path):
    _, wire, root = built
    out = tmp_path / "fault"
    flags = " ".join((*ctools.STRICT_FLAGS, "-DPB_CM_FAULT_INJECT"))
    cmd = ["make", "-s", "-C", str(FIRMWARE), f"BUILD={root}", f"GEN={root / 'generated'}", f"OUT={out}",
           f"CM_CFLAGS={flags}", "cortex-m3"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    elf = out / "pipebot-fw-cortex-m3.elf"
    inject, _ = _symbol(elf, "pb_cm_fault_inject")
    with qemu.QemuFirmware(elf, "cortex-m3", wire=wire) as q:
        q.port.write(encode_frame(frames.PIL_HELLO_ID, 0, bytes([0xFA])))
        deadline = time.monotonic() + REPLY_TIMEOUT_S
        with pytest.raises(frames.FirmwareFault) as err:
            while time.monotonic() < deadline:
                q.port.read(64)
        assert q.alive()  # stopped, not exited: QEMU is ended by stop()
    msg = str(err.value)
    assert msg == f"the firmware took a HardFault at pc=0x{inject:08x} (CFSR=0x00010000) and stopped", msg


def test_qemu_missing_is_one_clear_line(tmp_path, monkeypatch):
    real = shutil.which
    monkeypatch.setattr(qemu.shutil, "which", lambda n, *a, **k: None if n == qemu.QEMU else real(n, *a, **k))
    with pytest.raises(qemu.QemuMissing, match=r"qemu-system-arm is not installed; `apt-get install") as err:
        qemu.QemuFirmware(tmp_path / "x.elf").start()
    assert "\n" not in str(err.value) and isinstance(err.value, UserError)


def test_a_missing_image_is_one_clear_line(tmp_path):
    _need("qemu-system-arm", "apt-get install --no-install-recommends qemu-system-arm")
    with pytest.raises(qemu.PilError, match=r"no firmware image; run `pipebot build --target cortex-m4`"):
        qemu.QemuFirmware(tmp_path / "none.elf", "cortex-m4").start()


@pytest.mark.alone
def test_qemu_exiting_at_start_is_one_clear_line(built, monkeypatch):
    elfs, _, _ = built
    real = qemu.QemuFirmware.command
    monkeypatch.setattr(qemu.QemuFirmware, "command", lambda self, port: [*real(self, port), "-no-such-option"])
    q = qemu.QemuFirmware(elfs["cortex-m3"])
    t0 = time.monotonic()
    with pytest.raises(qemu.PilError, match=r"exited with status 1 at start: .*no-such-option") as err:
        q.start()
    assert time.monotonic() - t0 < 5 and "\n" not in str(err.value)
    assert not q.alive()


@pytest.mark.alone
def test_a_silent_uart_is_one_clear_line_within_seconds(built, tmp_path):
    _, _, _ = built
    src = tmp_path / "silent.c"
    src.write_text("extern unsigned _estack[];\n"
                   "void pb_cm_reset(void) { for (;;) { __asm__ volatile(\"wfi\"); } }\n"
                   "__attribute__((section(\".isr_vector\"), used))\n"
                   "void (*const vectors[2])(void) = {(void (*)(void))_estack, pb_cm_reset};\n")
    elf = tmp_path / "silent.elf"
    subprocess.run(["arm-none-eabi-gcc", "-mcpu=cortex-m3", "-mthumb", "-O2", "-nostdlib", "-T",
                    str(FIRMWARE / "ports" / "cortex-m" / "pb_cm.ld"), str(src), "-o", str(elf)],
                   check=True, capture_output=True, timeout=60)
    q = qemu.QemuFirmware(elf, "cortex-m3", hello_timeout=1.0)
    t0 = time.monotonic()
    with pytest.raises(qemu.PilError, match=r"did not answer on its UART within 1 s") as err:
        q.start()
    assert time.monotonic() - t0 < 5 and "\n" not in str(err.value)
    assert not q.alive()  # stopped on the way out


def test_a_wrong_core_is_one_clear_line(built):
    elfs, _, _ = built  # the M3 image runs on the M4 board, and says it is an M3 image
    with pytest.raises(qemu.PilError, match=r"is a Cortex-M3 image, not cortex-m4"):
        qemu.QemuFirmware(elfs["cortex-m3"], "cortex-m4").start()


# ---- the decoding helpers (no QEMU needed) ---------------------------------------

def test_ticks_decode_to_instructions_at_3_2_ticks_each():
    # 25 MHz SysTick (40 ns) and 2^7 ns per instruction: 3.2 ticks per instruction
    assert [frames.ticks_to_instructions(t) for t in (0, 3, 1846, 1847, 1882)] == [0, 1, 577, 577, 588]
    for n in range(2000):  # either whole-tick neighbour of n instructions decodes to n
        exact = Fraction(n * 128, 40)
        assert frames.ticks_to_instructions(math.floor(exact)) == n
        assert frames.ticks_to_instructions(math.ceil(exact)) == n


def _torque_wire(tmp_path) -> Wire:
    from pipebot.designer.codegen import generate

    generate(make_design(config.load(preset="paper")).doc, tmp_path / "gen")
    return Wire(tmp_path / "gen" / "pipebot.dbc")


def test_cycles_pair_with_the_torque_that_follows_in_a_tap_and_a_frame_log(tmp_path):
    wire = _torque_wire(tmp_path)
    torque = wire.by_name["TORQUE"]
    stream = b""
    for k, ticks in ((5, 1846), (6, 1882)):
        stream += encode_frame(frames.PIL_CYCLES_ID, 2 * k, struct.pack("<I", ticks))
        stream += encode_frame(torque.can_id & 0xFF, 2 * k + 1, torque.encode({"STEP": k}))
    stream += encode_frame(0x21, 99, bytes(8))  # anything else is passed on, not paired

    class FakePort:
        timeout = 0.0

        def __init__(self, data):
            self.data = data

        def read(self, n=1):
            out, self.data = self.data[:n], self.data[n:]
            return out

        def close(self):
            pass

    log = tmp_path / "frames.log"
    port = cycle_port.CyclePort(FakePort(stream), wire, frame_log=log)
    got = b""
    while chunk := port.read(7):
        got += chunk
    port.close()
    assert got == stream  # the tap passes every byte on
    assert port.cycles == [(5, 1846), (6, 1882)]
    assert frames.cycles_from_frame_log(log, wire) == [(5, 1846), (6, 1882)]
    received = [Frame(frames.PIL_CYCLES_ID, 0, struct.pack("<I", 3)), Frame(0x20, 1, torque.encode({"STEP": 9}))]
    assert frames.cycles_from_frames(received, wire) == [(9, 3)]
    assert frames.cycles_from_frames(received) == [(-1, 3)]


def test_a_fault_frame_in_the_tap_raises_a_link_error():
    from pipebot.hil.contract.run_errors import LinkError

    class FakePort:
        def read(self, n=1):
            return encode_frame(frames.PIL_FAULT_ID, 0, struct.pack("<II", 0x1234, 0x00010000))

    with pytest.raises(LinkError, match=r"HardFault at pc=0x00001234 \(CFSR=0x00010000\)"):
        cycle_port.CyclePort(FakePort()).read(64)


# ---- reading the socket: whole bursts, counts paired with their steps (loopback TCP, no QEMU) ----

class _Uart:
    """QEMU's side of the PIL socket, played by a real TCP server on loopback (TCP_NODELAY, as QEMU's)."""

    def __init__(self) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.server.settimeout(REPLY_TIMEOUT_S)
        import serial

        self.port = serial.serial_for_url(f"socket://127.0.0.1:{self.server.getsockname()[1]}", timeout=0.05)
        self.peer, _ = self.server.accept()
        self.peer.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def landed(self, n: int) -> None:
        """Wait (bounded) until n bytes wait unread on the harness's socket."""
        deadline = time.monotonic() + REPLY_TIMEOUT_S
        while len(self.port._socket.recv(1 << 16, socket.MSG_PEEK)) < n:  # noqa: SLF001 - look, do not take
            assert time.monotonic() < deadline, f"{n} bytes did not arrive on loopback"
            time.sleep(0.001)

    def close(self) -> None:
        self.port.close()
        self.peer.close()
        self.server.close()


def _answer(wire: Wire, k: int, ticks: int, status: bool) -> bytes:
    """What the firmware sends for step k: [STATUS], PIL_CYCLES, TORQUE (seq numbers as the port's)."""
    out = b""
    if status:
        out += encode_frame(wire.by_name["STATUS"].can_id & 0xFF, 3 * k, wire.by_name["STATUS"].encode({"STATE": 1}))
    out += encode_frame(frames.PIL_CYCLES_ID, (3 * k + 1) & 0xFF, struct.pack("<I", ticks))
    t = wire.by_name["TORQUE"]
    return out + encode_frame(t.can_id & 0xFF, (3 * k + 2) & 0xFF, t.encode({"TAU1": k, "STEP": k}))


def test_a_read_takes_every_byte_that_has_arrived_not_one(tmp_path):
    wire = _torque_wire(tmp_path)
    uart = _Uart()
    try:
        port = cycle_port.CyclePort(uart.port, wire)
        link = SerialLink(port, {c.can_id & 0xFF: c.can_id for c in wire.by_name.values()})
        stream = _answer(wire, 0, 1846, status=True)
        uart.peer.sendall(stream)
        uart.landed(len(stream))
        got = [wire.decode(*link.recv(REPLY_TIMEOUT_S))[0] for _ in range(2)]
        assert got == ["STATUS", "TORQUE"]
        assert port.reads == 1, f"{port.reads} reads for {len(stream)} bytes that were all there"
        assert link.recv(0.01) is None and port.cycles == [(0, 1846)]
        uart.peer.close()  # QEMU gone: one clear error, not a silent hang or a busy loop
        with pytest.raises(LinkError, match="closed the serial connection"):
            port.read_available(REPLY_TIMEOUT_S)
    finally:
        uart.close()


@pytest.mark.parametrize("cut", [1, 5, 13, 0], ids=["bytewise", "5-byte-pieces", "13-byte-pieces", "whole"])
def test_counts_stay_paired_with_their_steps_however_the_bytes_arrive(tmp_path, cut):
    """Lockstep as the harness runs it: a request, then the answer in pieces that land apart."""
    wire = _torque_wire(tmp_path)
    uart = _Uart()
    rng = random.Random(cut)
    steps = 40
    ticks = [rng.randrange(700, 2200) for _ in range(steps)]
    answers = [_answer(wire, k, ticks[k], status=k % 7 == 0) for k in range(steps)]

    def firmware() -> None:  # one answer per request byte, sent in pieces of `cut` bytes
        for data in answers:
            if not uart.peer.recv(1):
                return
            pieces = [data] if cut == 0 else [data[i:i + cut] for i in range(0, len(data), cut)]
            for piece in pieces:
                uart.peer.sendall(piece)
                time.sleep(0.0002)

    thread = threading.Thread(target=firmware, daemon=True)
    thread.start()
    try:
        port = cycle_port.CyclePort(uart.port, wire)
        link = SerialLink(port, {c.can_id & 0xFF: c.can_id for c in wire.by_name.values()})
        torque = wire.by_name["TORQUE"]
        for k in range(steps):
            port.write(b"?")
            deadline = time.monotonic() + REPLY_TIMEOUT_S
            while True:
                got = link.recv(deadline - time.monotonic())
                assert got is not None, f"no TORQUE for step {k}"
                if got[0] == torque.can_id:
                    assert torque.decode(got[1])["STEP"] == k
                    break
            assert port.cycles[-1:] == [(k, ticks[k])], k  # known as soon as its TORQUE is read
        assert port.cycles == list(enumerate(ticks))
        assert port.reads <= sum(map(len, answers))
    finally:
        thread.join(REPLY_TIMEOUT_S)
        uart.close()


def test_each_pinned_qemu_claims_a_cpu_of_its_own(tmp_path):
    """claim_cpu hands out each CPU once (flock), says 'do not pin' when all are held, and frees on close."""
    import os
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        pytest.skip("one CPU: QEMU is never pinned")
    held = [cpu_claim.claim_cpu(tmp_path) for _ in cpus]
    assert sorted(cpu for cpu, _ in held) == cpus
    assert cpu_claim.claim_cpu(tmp_path) == (None, None)
    first_cpu, first_lock = held[0]
    first_lock.close()
    again = cpu_claim.claim_cpu(tmp_path)
    assert again[0] == first_cpu
    for _, lock in held[1:] + [again]:
        lock.close()


@pytest.mark.alone
def test_qemu_and_all_its_threads_run_on_the_claimed_cpu(built):
    """A started QEMU is pinned, every thread of it, to the CPU it claimed (per-byte UART hand-offs stay on one core)."""
    import os
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one CPU: QEMU is never pinned")
    elfs, wire, _ = built
    with qemu.QemuFirmware(elfs["cortex-m3"], "cortex-m3", wire=wire) as q:
        if q.cpu is None:
            pytest.skip("every CPU is held by another pinned QEMU (tests running in parallel)")
        tasks = list(Path(f"/proc/{q.proc.pid}/task").iterdir())
        allowed = {(t / "status").read_text().split("Cpus_allowed_list:")[1].split()[0] for t in tasks}
        assert allowed == {str(q.cpu)}
        assert len(os.sched_getaffinity(0)) > 1, "the harness itself must not stay pinned"


def test_a_serial_link_on_a_plain_socket_url_takes_the_whole_burst(tmp_path):
    """Not only PIL: any ``socket://`` port is read in bursts; the first frame's read leaves nothing
    behind on the socket (a byte-per-read would leave the second frame there)."""
    import serial

    from pipebot.hil.links import serial_link

    wire = _torque_wire(tmp_path)
    uart = _Uart()
    try:
        assert serial_link._plain_socket(uart.port) is uart.port._socket  # noqa: SLF001
        assert serial_link._plain_socket(cycle_port.CyclePort(uart.port, wire)) is None  # it taps what it reads
        assert serial_link._plain_socket(serial.serial_for_url("rfc2217://127.0.0.1:1", do_not_open=True)) is None
        link = SerialLink(uart.port, {c.can_id & 0xFF: c.can_id for c in wire.by_name.values()})
        stream = _answer(wire, 0, 1846, status=True)
        uart.peer.sendall(stream)
        uart.landed(len(stream))
        assert wire.decode(*link.recv(REPLY_TIMEOUT_S))[0] == "STATUS"
        with pytest.raises(BlockingIOError):  # every byte was taken in that one read
            uart.port._socket.recv(1, socket.MSG_PEEK)  # noqa: SLF001
        assert wire.decode(*link.recv(0.0))[0] == "TORQUE"
    finally:
        uart.close()
