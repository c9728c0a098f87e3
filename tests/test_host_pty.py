"""The host firmware program (firmware/ports/posix) over its pseudo-terminal.

The program is built with the firmware Makefile from a design generated into
a temporary folder, started, and driven as the HIL harness drives it: frames
(hil/links/framing.py) carrying the DBC's messages (cantools on the generated
pipebot.dbc), pyserial on the announced pty. Every wait has a deadline.
"""
from __future__ import annotations

import os
import random
import selectors
import shutil
import signal
import subprocess
import time
import tty
from pathlib import Path

import cantools
import pytest

import ctools
from hostfw import (LockstepSteps, by_name as _by_name, check_link_silence_goes_safe_and_back,
                    random_inputs as _random_inputs, read_line as _read_line, torques as _torques)
from pipebot.designer import bittrue, config
from pipebot.designer.codegen import generate
from pipebot.designer.design import make_design
from pipebot.hil.links import framing

serial = pytest.importorskip("serial", reason="pyserial is needed to talk to the pty")

FIRMWARE = ctools.REPO / "firmware"
BUILD_TIMEOUT_S = 300.0
START_TIMEOUT_S = 10.0
REPLY_TIMEOUT_S = 5.0
EXIT_TIMEOUT_S = 5.0
WATCHDOG_PERIODS = 1  # PB_WATCHDOG_PERIODS of the paper preset (checked below)
LINK_TIMEOUT_S = 1.0  # PB_LINK_TIMEOUT_MS of the paper preset (checked below)


# ---- build -----------------------------------------------------------------

@pytest.fixture(scope="module")
def design():
    return make_design(config.load(preset="paper"))


@pytest.fixture(scope="module", params=["plain", "sanitized"])
def built(request, design, tmp_path_factory):
    """(program, dbc) built with gcc from the paper design in a temporary folder:
    with the Makefile's flags, and with ASan/UBSan added (every test runs on both)."""
    root = tmp_path_factory.mktemp(f"host-{request.param}")
    if shutil.which("gcc") is None:
        pytest.skip("gcc is not installed")
    gen = root / "generated"
    generate(design.doc, gen)
    header = (gen / "pb_design.h").read_text()
    assert f"PB_WATCHDOG_PERIODS          {WATCHDOG_PERIODS}u" in header
    assert f"PB_LINK_TIMEOUT_MS           {int(LINK_TIMEOUT_S * 1000)}u" in header
    cmd = ["make", "-C", str(FIRMWARE), f"BUILD={root}", f"GEN={gen}", "CC=gcc", f"OUT={root / 'fw-gcc'}"]
    if request.param == "sanitized":
        ctools.require_sanitizers("gcc", root)
        cmd.append("CFLAGS=" + " ".join((*ctools.STRICT_FLAGS, *ctools.SANITIZE_FLAGS, "-O1")))
    cmd.append("host")
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S, check=False)
    except FileNotFoundError:
        pytest.skip("make is not installed")
    assert proc.returncode == 0, f"{' '.join(cmd)}\n{proc.stdout}{proc.stderr}"
    assert "warning" not in proc.stderr.lower(), proc.stderr
    program = root / "fw-gcc" / "pipebot-fw"
    assert program.is_file()
    return program, cantools.database.load_file(str(gen / "pipebot.dbc"))


# ---- the harness side ------------------------------------------------------

class Harness(LockstepSteps):
    """Frames and messages over a pyserial port: send by name, receive decoded."""

    def __init__(self, port, db):
        self.port = port
        self.db = db
        self.parser = framing.FrameParser()
        self.seq = 0
        self.frames: list[framing.Frame] = []
        self.by_serial = {m.frame_id & 0xFF: m for m in db.messages}

    def send_bytes(self, data: bytes) -> None:
        self.port.write(data)
        self.port.flush()

    def frame(self, msg_id: int, data: bytes) -> bytes:
        raw = framing.encode_frame(msg_id, self.seq, data)
        self.seq = (self.seq + 1) & 0xFF
        return raw

    def send(self, name: str, **raw: int) -> None:
        msg = self.db.get_message_by_name(name)
        self.send_bytes(self.frame(msg.frame_id & 0xFF, msg.encode(raw, scaling=False)))

    def poll(self) -> None:
        """Parse what has arrived; waits at most the port's read timeout for one byte."""
        waiting = getattr(self.port, "in_waiting", 0)
        self.frames.extend(self.parser.feed(self.port.read(max(1, waiting))))

    def recv(self, deadline: float) -> tuple[str, dict[str, int]]:
        while not self.frames:
            assert time.monotonic() < deadline, "no answer from the firmware in time"
            self.poll()
        f = self.frames.pop(0)
        msg = self.by_serial[f.msg_id]
        return msg.name, msg.decode(f.data, decode_choices=False, scaling=False)

    reply_timeout_s = REPLY_TIMEOUT_S

    def expect_silence(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.poll()
        assert not self.frames, f"unexpected frames: {self.frames}"


class Firmware:
    """The program, started with `args`, and a Harness on its pty."""

    def __init__(self, program: Path, db, *args: str):
        self.proc = subprocess.Popen([str(program), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.port = None
        try:
            line = _read_line(self.proc, time.monotonic() + START_TIMEOUT_S)
            assert line.startswith("PTY /"), line
            self.path = line[4:]
            self.port = serial.Serial(self.path, baudrate=115200, timeout=0.02, write_timeout=REPLY_TIMEOUT_S)
            self.port.reset_input_buffer()
            self.h = Harness(self.port, db)
        except BaseException:
            self.close()
            raise

    def stop(self, sig: int = signal.SIGTERM) -> int:
        """Send `sig`; the exit status (AssertionError if it does not exit in time)."""
        self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout=EXIT_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"the program did not exit within {EXIT_TIMEOUT_S} s of {sig!r}") from None

    def close(self) -> None:
        if self.port is not None:
            self.port.close()
            self.port = None
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=EXIT_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=EXIT_TIMEOUT_S)
        for stream in (self.proc.stdout, self.proc.stderr):
            stream.close()


@pytest.fixture
def fw(built):
    program, db = built
    f = Firmware(program, db)
    try:
        yield f
    finally:
        f.close()


# ---- tests -----------------------------------------------------------------

def test_setpoint_is_answered_with_status_carrying_the_design_hash(fw, design):
    status = fw.h.start_run(0)
    assert status["DESIGN_HASH"] == int(design.hash[:8], 16)
    assert status["STATE"] == 0 and status["REASON"] == 0  # INIT, NONE
    again = fw.h.start_run(0)
    assert again["HEARTBEAT"] == (status["HEARTBEAT"] + 1) % 256


def test_200_lockstep_steps_give_the_torques_of_the_bittrue_model(fw, design):
    rng = random.Random(20240611)
    v_ref = 1000  # 0.06 m/s: near the drawn wheel speeds, so the integrators do not run away
    fw.h.start_run(v_ref)
    state = bittrue.ControllerState()
    saturated = 0
    for k in range(200):
        x, omega = _random_inputs(rng, fw.h.db)
        answer = fw.h.step(k, x, omega)
        names = [n for n, _ in answer]
        assert names[-1] == "TORQUE" and answer[-1][1]["STEP"] == k
        expected = bittrue.step(design.fixed, state, x, omega, v_ref)
        assert _torques(answer) == expected, f"step {k}: inputs {x} {omega}"
        saturated += any(abs(t) == design.fixed.pid["tau_limit"] for t in expected)
        assert ("STATUS" in names) == (k % 10 == 0), names
        assert ("COUNTERS" in names) == ("REJECTS" in names) == (k % 100 == 0), names
        if "STATUS" in names:
            assert _by_name(answer)["STATUS"]["STATE"] == 1  # RUN from step 0 on
    assert 10 < saturated < 100, saturated  # both regimes, mostly linear: the comparison means something
    counters = fw.h.step(200, x, omega)
    c = _by_name(counters)["COUNTERS"]
    assert c["RX_OK"] == 1 + 3 * 201 and c["RX_REJECTED"] == 0 and c["SEQ_GAPS"] == 0  # SETPOINT; IMU, WHEELS, SYNC


def test_garbage_and_damaged_frames_are_dropped_counted_and_survived(fw, design):
    h = fw.h
    v_ref = 4000
    fw.h.start_run(v_ref)
    state = bittrue.ControllerState()
    x, omega = [1000, 200, -1500, -100], [800, 900, 1000]
    for k in range(3):
        assert _torques(h.step(k, x, omega)) == bittrue.step(design.fixed, state, x, omega, v_ref)

    rng = random.Random(7)
    imu = h.db.get_message_by_name("IMU")
    good = imu.encode({"PHI": 1, "PHIDOT": 2, "PSI": 3, "PSIDOT": 4}, scaling=False)
    junk = bytearray()
    junk += bytes(rng.randrange(1, 256) for _ in range(40)) + b"\x00"  # oversized run
    junk += bytes(rng.randrange(0, 256) for _ in range(30)) + b"\x00"  # noise, some 0x00 inside
    lost = 0
    for bit in (3, 17, 40):  # bit-flipped frames: each uses up a sequence number
        f = bytearray(h.frame(imu.frame_id & 0xFF, good))
        lost += 1
        f[bit // 8] ^= 1 << (bit % 8)
        junk += f
    for cut in (2, 5):  # truncated frames, ended early by a delimiter
        f = h.frame(imu.frame_id & 0xFF, good)
        lost += 1
        junk += f[:cut] + b"\x00"
    twin = framing.FrameParser()
    assert twin.feed(bytes(junk)) == [], "the garbage must not contain a good frame"
    dropped = twin.counters.dropped
    assert dropped >= 7
    h.send_bytes(bytes(junk))
    h.send_bytes(h.frame(0x55, b"\x01\x02"))  # a good frame with an unknown id
    h.send_bytes(h.frame(imu.frame_id & 0xFF, good[:7]))  # a good frame, IMU one byte short
    h.expect_silence(0.2)  # nothing of that is answered

    # still answers, correctly; the counters (step 100) show the drops
    for k in range(3, 101):
        answer = h.step(k, x, omega)
        assert _torques(answer) == bittrue.step(design.fixed, state, x, omega, v_ref), k
    seen = _by_name(answer)
    r, c = seen["REJECTS"], seen["COUNTERS"]
    assert r["BAD_FRAME"] == dropped
    assert r["UNKNOWN_ID"] == 1 and r["BAD_LENGTH"] == 1 and r["OUT_OF_RANGE"] == 0
    assert c["RX_REJECTED"] == dropped + 2
    assert c["SEQ_GAPS"] == lost  # the damaged frames' sequence numbers
    assert c["RX_OK"] == 1 + 3 * 101
    assert seen["STATUS"]["STATE"] == 1


def test_watchdog_goes_safe_without_imu_and_back_to_run(fw, design):
    h = fw.h
    v_ref = 6000
    fw.h.start_run(v_ref)
    state = bittrue.ControllerState()
    x, omega = [2000, 300, -1000, 50], [1000, 1100, 1200]
    k = 0
    for k in range(3):
        h.step(k, x, omega)
        bittrue.step(design.fixed, state, x, omega, v_ref)
    for _ in range(WATCHDOG_PERIODS):  # the last IMU is held for N periods
        k += 1
        answer = h.step(k, None, omega)
        assert _torques(answer) == bittrue.step(design.fixed, state, x, omega, v_ref)
        assert any(_torques(answer))
    k += 1
    answer = h.step(k, None, omega)  # period N + 1 without IMU
    assert _torques(answer) == [0, 0, 0]
    status = _by_name(answer)["STATUS"]
    assert (status["STATE"], status["REASON"]) == (2, 1)  # SAFE, IMU_TIMEOUT
    for _ in range(12):
        k += 1
        assert _torques(h.step(k, None, omega)) == [0, 0, 0]
    k += 1
    answer = h.step(k, x, omega)  # IMU again: RUN, restarted primed
    assert _by_name(answer)["STATUS"]["STATE"] == 1
    state = bittrue.ControllerState()
    assert _torques(answer) == bittrue.step(design.fixed, state, x, omega, v_ref)
    assert any(_torques(answer))


@pytest.mark.alone
def test_link_silence_goes_safe_and_traffic_brings_it_back(fw, design):
    check_link_silence_goes_safe_and_back(fw.h, LINK_TIMEOUT_S)


def test_a_reopened_pty_keeps_working(fw):
    fw.h.start_run(0)
    fw.port.close()
    fw.port = serial.Serial(fw.path, baudrate=115200, timeout=0.02)
    fw.port.reset_input_buffer()
    fw.h.port = fw.port
    status = fw.h.start_run(0)
    assert status["STATE"] == 0
    assert fw.proc.poll() is None


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_exits_cleanly_with_status_0(fw, sig):
    fw.h.start_run(0)
    assert fw.stop(sig) == 0
    assert fw.proc.stderr.read() == b""


@pytest.mark.alone
def test_realtime_mode_ticks_on_its_own_clock(built):
    program, db = built
    fw = Firmware(program, db, "--mode", "realtime")
    try:
        h = fw.h
        fw.h.start_run(3000)
        steps, states = [], set()
        end = time.monotonic() + 0.5
        k = 0
        while time.monotonic() < end:
            h.send("IMU", PHI=100, PHIDOT=0, PSI=100, PSIDOT=0)
            h.send("WHEELS", OMEGA1=0, OMEGA2=0, OMEGA3=0, STEP=k)
            k = (k + 1) & 0xFFFF
            time.sleep(0.0005)
            h.poll()
            for f in h.frames:
                msg = h.by_serial[f.msg_id]
                sig = msg.decode(f.data, decode_choices=False, scaling=False)
                if msg.name == "TORQUE":
                    steps.append(sig["STEP"])
                elif msg.name == "STATUS":
                    states.add(sig["STATE"])
            h.frames.clear()
        assert len(steps) >= 100, f"only {len(steps)} periods in 0.5 s at 1 kHz"
        assert all(b > a for a, b in zip(steps, steps[1:])), "STEP is the firmware's own increasing tick"
        assert 1 in states, f"never reached RUN: {states}"
        assert fw.stop() == 0
    finally:
        fw.close()


def test_tty_option_serves_an_existing_terminal(built, design):
    program, db = built
    master, slave = os.openpty()
    tty.setraw(slave)  # no echo even before the program has opened it
    proc = subprocess.Popen([str(program), "--tty", os.ttyname(slave)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        h = Harness(_FdPort(master), db)
        # With --tty nothing says "ready", and opening flushes pending input:
        # ask until answered.
        deadline = time.monotonic() + START_TIMEOUT_S
        while not h.frames:
            assert time.monotonic() < deadline, "no answer on the tty"
            h.send("SETPOINT", V_REF=0, MODE=0)
            end = time.monotonic() + 0.2
            while not h.frames and time.monotonic() < end:
                h.poll()
        name, status = h.recv(deadline)
        assert name == "STATUS" and status["DESIGN_HASH"] == int(design.hash[:8], 16)
        proc.terminate()
        assert proc.wait(timeout=EXIT_TIMEOUT_S) == 0
        assert proc.stdout.read() == b""  # with --tty nothing is announced
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=EXIT_TIMEOUT_S)
        proc.stdout.close()
        proc.stderr.close()
        os.close(master)
        os.close(slave)


class _FdPort:
    """The little of pyserial's interface Harness uses, on a raw descriptor."""

    def __init__(self, fd: int):
        self.fd = fd

    def write(self, data: bytes) -> None:
        os.write(self.fd, data)

    def flush(self) -> None:
        pass

    def read(self, n: int) -> bytes:
        sel = selectors.DefaultSelector()
        sel.register(self.fd, selectors.EVENT_READ)
        try:
            return os.read(self.fd, n) if sel.select(timeout=0.02) else b""
        finally:
            sel.close()


@pytest.mark.parametrize("args, status, says", [
    (["--bogus"], 2, "unknown argument '--bogus'"),
    (["--mode", "fast"], 2, "lockstep or realtime"),
    (["--tty"], 2, "missing value after '--tty'"),
    (["--tty", "/nonexistent/tty"], 1, "/nonexistent/tty"),
])
def test_a_bad_argument_is_one_line_on_stderr_and_a_nonzero_exit(built, args, status, says):
    program, _ = built
    proc = subprocess.run([str(program), *args], capture_output=True, timeout=EXIT_TIMEOUT_S, check=False)
    err = proc.stderr.decode()
    assert proc.returncode == status, err
    assert err.count("\n") == 1 and says in err, err
    assert proc.stdout == b""
