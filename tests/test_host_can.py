"""The host firmware program over CAN: its socketcand client, and SocketCAN.

The program (firmware/ports/posix) is built from the paper design into a
temporary folder (``designer.firmware_build.build_firmware``, as ``pipebot
build`` does; and once more with ASan/UBSan: every test runs on both) and
started with ``--can-socketcand 127.0.0.1:PORT`` as the second client of a
:class:`pipebot.hil.links.can_hub.server.CanHub`. The harness is python-can's own ``socketcand``
interface on the same channel, with the DBC's messages
(:class:`pipebot.hil.links.wire_codec.Wire`); torques are compared with the designer's
bit-true model. A socketcand server played by hand in the test checks what
the hub never lets through (malformed elements, splits at any byte, the
exact ``< send >`` text) and the handshake failures.

When the hub (or a socketcand daemon) goes away, the program exits with
status 1 and one line on stderr (it does not reconnect: the harness owns
both processes and must see the failure).

SocketCAN: the lockstep test (marked ``socketcan``) runs where
``socket(AF_CAN)`` works and the interface ``$PIPEBOT_VCAN`` (default vcan0)
exists; elsewhere tests/test_vcan_box.py runs it inside the user-mode Linux
box. Where ``socket(AF_CAN)`` fails with errno 97 the program's one-line
refusal is checked too. Every wait has a deadline.
"""
from __future__ import annotations

import errno
import random
import re
import signal
import socket
import subprocess
import time
from pathlib import Path

import can
import pytest

import ctools
import hostfw
from socketcan_env import VCAN, prebuilt_or_build
from pipebot.designer import bittrue, config
from pipebot.hil.links.can_hub.server import CanHub
from pipebot.hil.links.wire_codec import Wire

HOST = "127.0.0.1"
CHANNEL = "vcan0"
START_TIMEOUT_S = 10.0
REPLY_TIMEOUT_S = 5.0
EXIT_TIMEOUT_S = 5.0
LINK_TIMEOUT_S = 1.0  # PB_LINK_TIMEOUT_MS of the paper preset (checked below)
HEADER = ctools.REPO / "firmware" / "ports" / "posix" / "pb_link_socketcand.h"
FIRMWARE_IDS = {"TORQUE", "STATUS", "COUNTERS", "REJECTS", "SEQUENCE", "GUARDS"}
SEND_RE = re.compile(r"< send ([0-9A-F]{3}) ([0-8])((?: [0-9A-F]{2})*) >")
NO_SOCKETCAN_LINE = ("pipebot-fw: no SocketCAN in this kernel (socket(AF_CAN) failed: Address family not "
                     "supported); use --can-socketcand HOST:PORT with pipebot can-hub\n")


def _header_ms(name: str) -> float:
    m = re.search(rf"#define {name} (\d+)", HEADER.read_text())
    assert m, name
    return int(m.group(1)) / 1000.0


CONNECT_S = _header_ms("PB_SOCKETCAND_CONNECT_MS")
HANDSHAKE_S = _header_ms("PB_SOCKETCAND_HANDSHAKE_MS")


# ---- build -------------------------------------------------------------------

@pytest.fixture(scope="module")
def design():
    from pipebot.designer.design import make_design  # here: control takes 10 s to import inside the vcan box
    return make_design(config.load(preset="paper"))


@pytest.fixture(scope="module", params=["plain", "sanitized"])
def built(request, design, tmp_path_factory):
    """(program, wire) for the paper design: as `pipebot build` makes it, and with ASan/UBSan."""
    root = tmp_path_factory.mktemp(f"host-can-{request.param}")
    try:
        program, gen = hostfw.build_host(design.doc, root, request.param)
    except hostfw.BuildSkipped as exc:
        pytest.skip(str(exc))
    header = (gen / "pb_design.h").read_text()
    assert f"PB_LINK_TIMEOUT_MS           {int(LINK_TIMEOUT_S * 1000)}u" in header
    return program, Wire(gen / "pipebot.dbc")


# ---- the program -------------------------------------------------------------

class Program:
    """pipebot-fw started with `args`; every wait on it bounded."""

    def __init__(self, program: Path, *args: str) -> None:
        self.proc = subprocess.Popen([str(program), *args], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE)

    def announcement(self, timeout: float = START_TIMEOUT_S) -> str:
        return hostfw.read_line(self.proc, time.monotonic() + timeout)

    def wait(self, timeout: float = EXIT_TIMEOUT_S) -> int:
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"the program did not exit within {timeout} s") from None

    def stop(self, sig: int = signal.SIGTERM) -> int:
        self.proc.send_signal(sig)
        return self.wait()

    def stderr(self) -> str:
        assert self.proc.poll() is not None
        return self.proc.stderr.read().decode(errors="replace")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=EXIT_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=EXIT_TIMEOUT_S)
        for stream in (self.proc.stdout, self.proc.stderr):
            stream.close()


# ---- the harness side --------------------------------------------------------

class BusLink:
    """A python-can bus as (can_id, data) messages; only classic data frames with standard ids."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus

    def send(self, can_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False), timeout=1.0)

    def recv(self, timeout: float) -> tuple[int, bytes] | None:
        msg = self.bus.recv(timeout=timeout)
        if msg is None:
            return None
        assert not msg.is_extended_id and not msg.is_error_frame and not msg.is_remote_frame, msg
        assert msg.dlc == len(msg.data), msg
        return msg.arbitration_id, bytes(msg.data)


class Harness(hostfw.LockstepSteps):
    """Messages by name over a link with send(can_id, data) and recv(timeout)."""

    def __init__(self, link, wire: Wire) -> None:
        self.link = link
        self.wire = wire

    def send(self, name: str, **raw: int) -> None:
        self.link.send(*self.wire.encode(name, raw))

    def recv(self, deadline: float) -> tuple[str, dict[str, int]]:
        while True:
            left = deadline - time.monotonic()
            assert left > 0, "no answer from the firmware in time"
            got = self.link.recv(min(left, 0.2))
            if got is None:
                continue
            decoded = self.wire.decode(*got)
            assert decoded is not None and decoded[0] in FIRMWARE_IDS, f"not from the firmware: {got}"
            return decoded

    reply_timeout_s = REPLY_TIMEOUT_S

    def expect_silence(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            got = self.link.recv(left)
            assert got is None, f"unexpected message {got}"


_by_name, _torques = hostfw.by_name, hostfw.torques


def run_lockstep(h: Harness, design, steps: int, seed: int) -> None:
    """SETPOINT, then `steps` lockstep steps checked against the bit-true model, then the counters."""
    rng = random.Random(seed)
    v_ref = 1000
    status = h.start_run(v_ref)
    assert status["DESIGN_HASH"] == int(design.hash[:8], 16)
    state = bittrue.ControllerState()
    saturated = 0
    x, omega = [0, 0, 0, 0], [0, 0, 0]
    for k in range(steps):
        x, omega = hostfw.random_inputs(rng, h.wire.db)
        answer = h.step(k, x, omega)
        names = [n for n, _ in answer]
        assert names[-1] == "TORQUE" and answer[-1][1]["STEP"] == k
        expected = bittrue.step(design.fixed, state, x, omega, v_ref)
        assert _torques(answer) == expected, f"step {k}: inputs {x} {omega}"
        saturated += any(abs(t) == design.fixed.pid["tau_limit"] for t in expected)
        assert ("STATUS" in names) == (k % 10 == 0), names
        assert ("COUNTERS" in names) == ("REJECTS" in names) == (k % 100 == 0), names
        if "STATUS" in names:
            assert _by_name(answer)["STATUS"]["STATE"] == 1  # RUN from step 0 on
    assert 10 < saturated < steps // 2, saturated  # both regimes: the comparison means something
    answer = h.step(steps, x, omega)
    assert _torques(answer) == bittrue.step(design.fixed, state, x, omega, v_ref)
    if steps % 100 == 0:
        c = _by_name(answer)["COUNTERS"]
        assert c["RX_OK"] == 1 + 3 * (steps + 1) and c["RX_REJECTED"] == 0 and c["SEQ_GAPS"] == 0


# ---- the hub and the program on it --------------------------------------------

@pytest.fixture
def hub():
    h = CanHub(HOST, 0)
    h.start(timeout=5.0)
    yield h
    h.stop(timeout=5.0)


class OnHub:
    """The program as a client of `hub` on `channel`, and a python-can harness on the same channel."""

    def __init__(self, program: Path, wire: Wire, hub: CanHub, channel: str = CHANNEL, *args: str) -> None:
        self.hub = hub
        self.channel = channel
        extra = ("--can-channel", channel) if channel != CHANNEL else ()
        self.prog = Program(program, "--can-socketcand", f"{HOST}:{hub.port}", *extra, *args)
        self.bus = None
        try:
            line = self.prog.announcement()
            assert line == f"CAN socketcand {HOST}:{hub.port} {channel}", line
            assert hub.wait_for_listeners(channel, 1, timeout=REPLY_TIMEOUT_S), hub.stats()
            self.bus = can.Bus(interface="socketcand", host=HOST, port=hub.port, channel=channel, tcp_tune=True)
            assert hub.wait_for_listeners(channel, 2, timeout=REPLY_TIMEOUT_S), hub.stats()
            self.h = Harness(BusLink(self.bus), wire)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None
        self.prog.close()


@pytest.fixture
def fw(built, hub):
    program, wire = built
    f = OnHub(program, wire, hub)
    try:
        yield f
    finally:
        f.close()


class RawClient:
    """A hub client speaking the protocol by hand (to inject what python-can never sends)."""

    def __init__(self, port: int, channel: str = CHANNEL) -> None:
        self.sock = socket.create_connection((HOST, port), timeout=REPLY_TIMEOUT_S)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.buf = b""
        for say, expect in ((None, "< hi >"), (f"< open {channel} >", "< ok >"), ("< rawmode >", "< ok >")):
            if say:
                self.sock.sendall(say.encode())
            assert self._element() == expect

    def _element(self) -> str:
        deadline = time.monotonic() + REPLY_TIMEOUT_S
        while b">" not in self.buf:
            self.sock.settimeout(max(0.01, deadline - time.monotonic()))
            chunk = self.sock.recv(4096)
            assert chunk, "the hub closed the connection"
            self.buf += chunk
        element, _, self.buf = self.buf.partition(b">")
        return element.decode().strip() + " >"

    def close(self) -> None:
        self.sock.close()


# ---- tests: the program on the hub ---------------------------------------------

def test_it_announces_the_link_and_answers_setpoint_with_the_design_hash(fw, design):
    status = fw.h.start_run(0)
    assert status["DESIGN_HASH"] == int(design.hash[:8], 16)
    assert status["STATE"] == 0 and status["REASON"] == 0  # INIT, NONE
    again = fw.h.start_run(0)
    assert again["HEARTBEAT"] == (status["HEARTBEAT"] + 1) % 256
    peers = [c for c in fw.hub.clients() if c.mode == "raw"]
    assert len(peers) == 2 and all(c.channel == CHANNEL and c.errors == 0 for c in peers), peers


def test_300_lockstep_steps_give_the_torques_of_the_bittrue_model(fw, design):
    run_lockstep(fw.h, design, steps=300, seed=20240612)
    s = fw.hub.stats()
    assert s.errors == 0 and s.frames_dropped == 0, s  # the firmware's text is what the hub accepts


def test_malformed_text_from_another_client_on_the_channel_does_not_break_it(fw, design):
    h = fw.h
    v_ref = 4000
    h.start_run(v_ref)
    state = bittrue.ControllerState()
    x, omega = [1000, 200, -1500, -100], [800, 900, 1000]
    for k in range(3):
        assert _torques(h.step(k, x, omega)) == bittrue.step(design.fixed, state, x, omega, v_ref)

    raw = RawClient(fw.hub.port)
    try:
        before = fw.hub.stats()
        garbage = [b"hello", b"< frame 110 1.000000 00 >", b"< send 110 9 1 2 3 4 5 6 7 8 9 >",
                   b"< send XYZ 1 00 >", b"< send 123 2 1 >", b"\xff\xfe< >"]
        relayed = [  # valid commands: the hub relays them to the firmware (and to the harness)
            (b"< send 155 2 01 02 >", 0x155),                     # unknown id
            (b"< send 110 7 1 2 3 4 5 6 7 >", 0x110),             # IMU one byte short
            (b"< send 00000110 8 1 2 3 4 5 6 7 8 >", 0x110),      # extended id: not the IMU
            (b"< send 120 8 0 0 0 0 0 0 0 0 >", 0x120),           # the firmware's own TORQUE id: GUARDS.OWN_ID
            (b"< send 110 0 >", 0x110),                           # IMU without data
            (b"< send 7ff 0 >", 0x7FF),                           # lower case, unknown id
        ]
        blob = b"".join(garbage) + b"".join(t for t, _ in relayed)
        for i in range(0, len(blob), 7):  # in pieces, some elements split
            raw.sock.sendall(blob[i:i + 7])
        assert fw.hub.wait_until(lambda s: s.frames_received >= before.frames_received + len(relayed),
                                 timeout=REPLY_TIMEOUT_S), fw.hub.stats()
        assert fw.hub.stats().errors >= before.errors + len(garbage) - 1, fw.hub.stats()
        seen = []
        deadline = time.monotonic() + REPLY_TIMEOUT_S
        while len(seen) < len(relayed):  # the harness sees the injected frames too
            assert time.monotonic() < deadline, seen
            msg = fw.bus.recv(timeout=0.2)
            if msg is not None:
                seen.append(msg.arbitration_id)
        assert seen == [i for _, i in relayed]
        h.expect_silence(0.2)  # the firmware answered none of it
    finally:
        raw.close()

    for k in range(3, 101):
        answer = h.step(k, x, omega)
        assert _torques(answer) == bittrue.step(design.fixed, state, x, omega, v_ref), k
    seen = _by_name(answer)
    r, c = seen["REJECTS"], seen["COUNTERS"]
    assert (r["BAD_FRAME"], r["UNKNOWN_ID"], r["BAD_LENGTH"], r["OUT_OF_RANGE"]) == (0, 3, 2, 0), r
    assert c["RX_REJECTED"] == 6 and c["RX_OK"] == 1 + 3 * 101 and c["SEQ_GAPS"] == 0, c  # 6: + the own TORQUE id
    assert seen["STATUS"]["STATE"] == 1


@pytest.mark.alone
def test_link_silence_goes_safe_and_traffic_brings_it_back(fw):
    hostfw.check_link_silence_goes_safe_and_back(fw.h, LINK_TIMEOUT_S)


@pytest.mark.alone
def test_hub_stop_ends_the_program_with_status_1_and_one_line(fw, design):
    fw.h.start_run(2000)
    for k in range(5):
        fw.h.step(k, [100, 0, 100, 0], [10, 10, 10])
    t0 = time.monotonic()
    fw.hub.stop(timeout=5.0)
    assert fw.prog.wait(timeout=EXIT_TIMEOUT_S) == 1
    assert time.monotonic() - t0 < 2.0
    assert fw.prog.stderr() == f"pipebot-fw: socketcand {HOST}:{fw.hub.port} {CHANNEL}: Connection reset by peer\n"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_exits_cleanly_with_status_0(fw, sig):
    fw.h.start_run(0)
    assert fw.prog.stop(sig) == 0
    assert fw.prog.stderr() == ""
    assert fw.hub.wait_for_listeners(CHANNEL, 1, timeout=1.0)
    assert fw.hub.wait_until(lambda s: s.listeners.get(CHANNEL) == 1, timeout=REPLY_TIMEOUT_S)


def test_another_channel_is_another_bus(built, hub, design):
    program, wire = built
    f = OnHub(program, wire, hub, "pipebot-bus7")
    other = can.Bus(interface="socketcand", host=HOST, port=hub.port, channel=CHANNEL, tcp_tune=True)
    try:
        status = f.h.start_run(0)
        assert status["DESIGN_HASH"] == int(design.hash[:8], 16)
        assert other.recv(timeout=0.2) is None  # vcan0 heard nothing of it
    finally:
        other.shutdown()
        f.close()


@pytest.mark.alone
def test_realtime_mode_ticks_on_its_own_clock(built, hub):
    program, wire = built
    f = OnHub(program, wire, hub, CHANNEL, "--mode", "realtime")
    try:
        h = f.h
        h.start_run(3000)
        steps, states = [], set()
        end = time.monotonic() + 0.5
        k = 0
        while time.monotonic() < end:
            h.send("IMU", PHI=100, PHIDOT=0, PSI=100, PSIDOT=0)
            h.send("WHEELS", OMEGA1=0, OMEGA2=0, OMEGA3=0, STEP=k)
            k = (k + 1) & 0xFFFF
            time.sleep(0.0005)
            while (got := h.link.recv(0.0)) is not None:
                name, sig = wire.decode(*got)
                if name == "TORQUE":
                    steps.append(sig["STEP"])
                elif name == "STATUS":
                    states.add(sig["STATE"])
        assert len(steps) >= 100, f"only {len(steps)} periods in 0.5 s at 1 kHz"
        assert all(b > a for a, b in zip(steps, steps[1:])), "STEP is the firmware's own increasing tick"
        assert 1 in states, f"never reached RUN: {states}"
        assert f.prog.stop() == 0
    finally:
        f.close()


# ---- a socketcand server played by hand ------------------------------------------

class FakeServer:
    """Listens on an ephemeral port; accepts one client; speaks raw socketcand text with it.

    As a link (send/recv of (can_id, data)) it writes ``< frame >`` elements in
    random pieces (an element split anywhere, or several in one write) and
    parses the client's ``< send >`` elements strictly.
    """

    def __init__(self, rng: random.Random | None = None) -> None:
        self.listener = socket.create_server((HOST, 0))
        self.listener.settimeout(START_TIMEOUT_S)
        self.port = self.listener.getsockname()[1]
        self.conn: socket.socket | None = None
        self.buf = b""
        self.rng = rng
        self.pending = b""

    def accept(self) -> None:
        self.conn, _ = self.listener.accept()
        self.conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def write(self, data: bytes) -> None:
        """Send `data` in random pieces (at random points), some after a short pause."""
        assert self.conn is not None
        if self.rng is None:
            self.conn.sendall(data)
            return
        cuts = sorted(self.rng.sample(range(1, len(data)), min(len(data) - 1, self.rng.randint(0, 3))))
        for a, b in zip([0, *cuts], [*cuts, len(data)]):
            self.conn.sendall(data[a:b])
            if self.rng.random() < 0.3:
                time.sleep(0.0005)  # the next piece most likely lands in another read

    def element(self, timeout: float = REPLY_TIMEOUT_S) -> str | None:
        """The next element from the client, or None at the deadline; '' when it closed."""
        assert self.conn is not None
        deadline = time.monotonic() + timeout
        while b">" not in self.buf:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.conn.settimeout(left)
            try:
                chunk = self.conn.recv(4096)
            except socket.timeout:
                return None
            if not chunk:
                return ""
            self.buf += chunk
        element, _, self.buf = self.buf.partition(b">")
        text = (element + b">").decode("ascii")
        assert text.startswith("< "), f"not an element: {text!r}"
        return text

    def handshake(self, channel: str = CHANNEL) -> None:
        self.accept()
        self.write(b"< hi >")
        assert self.element() == f"< open {channel} >"
        self.write(b"< ok >")
        assert self.element() == "< rawmode >"
        self.write(b"< ok >")

    # as a link
    def send(self, can_id: int, data: bytes) -> None:
        self.pending += f"< frame {can_id:03X} {time.time():.6f} {data.hex().upper()} >".encode()
        if self.rng is None or self.rng.random() < 0.5:  # else: goes with the next one, in one write
            self.flush()

    def flush(self) -> None:
        if self.pending:
            data, self.pending = self.pending, b""
            self.write(data)

    def recv(self, timeout: float) -> tuple[int, bytes] | None:
        self.flush()
        text = self.element(timeout)
        if text is None:
            return None
        assert text, "the firmware closed the connection"
        m = SEND_RE.fullmatch(text)
        assert m, f"not a '< send ID DLC B0 .. >' element: {text!r}"
        data = bytes.fromhex(m.group(3).replace(" ", ""))
        assert len(data) == int(m.group(2)), text
        return int(m.group(1), 16), data

    def close(self) -> None:
        for s in (self.conn, self.listener):
            if s is not None:
                s.close()


def test_against_a_hand_played_server_frames_split_anywhere_and_malformed_elements(built, design):
    program, wire = built
    server = FakeServer(random.Random(99))
    prog = Program(program, "--can-socketcand", f"{HOST}:{server.port}")
    try:
        server.handshake()
        assert prog.announcement() == f"CAN socketcand {HOST}:{server.port} {CHANNEL}"
        h = Harness(server, wire)
        h.expect_silence(0.2)  # nothing is sent before the harness speaks
        v_ref = 5000
        h.start_run(v_ref)
        state = bittrue.ControllerState()
        rng = random.Random(5)
        x = omega = None
        for k in range(50):
            x, omega = hostfw.random_inputs(rng, wire.db)
            assert _torques(h.step(k, x, omega)) == bittrue.step(design.fixed, state, x, omega, v_ref), k

        # (text, bad frames, unknown ids, bad lengths) it adds
        inject = [
            (b"hello world ", 1, 0, 0),                                  # counted at the next '<'
            (b"< frame 110 1.000000 01020 >", 1, 0, 0),                  # odd number of hex digits
            (b"< frame 110 1.000000 0102030405060708090A >", 1, 0, 0),   # 10 data bytes
            (b"< frame 800 1.000000 00 >", 1, 0, 0),                     # standard id > 7FF
            (b"< frame 11G 1.000000 00 >", 1, 0, 0),                     # not hex
            (b"< frame 110 1000000 00 >", 1, 0, 0),                      # no '.' in the time stamp
            (b"< frame 110 >", 1, 0, 0),                                 # too short
            (b"< frame 110 1.000000 00 11 >", 1, 0, 0),                  # data with a space
            (b"< FRAME 110 1.000000 00 >", 1, 0, 0),                     # unknown element
            (b"< error 1 2 >", 1, 0, 0),
            (b"< fdframe 110 00 1.000000 00 >", 1, 0, 0),                # CAN FD: not for this firmware
            (b"< >", 1, 0, 0),                                           # empty
            (b"< frame 110 1.000000 " + b"A" * 300 + b" >", 1, 0, 0),    # overlong
            (b" > ", 1, 0, 0),                                           # a '>' alone
            (b"\xff\xfe\x80 ", 1, 0, 0),                                 # not ASCII, outside an element
            (b"< frame 110 1.0 < frame 155 1.000000 01 >", 1, 1, 0),     # broken, then an unknown id
            (b"< ok >< echo >", 0, 0, 0),                                # chatter: ignored
            (b"< frame 120 1.000000 0000000000000000 >", 0, 0, 0),       # its own TORQUE id: GUARDS.OWN_ID
            (b"< frame 00000110 1.000000 0102030405060708 >", 0, 1, 0),  # extended id: not the IMU
            (b"< frame 110 1.000000 0102 >", 0, 0, 1),                   # IMU, 2 bytes
            (b"< frame 112 1.000000  >", 0, 0, 1),                       # SETPOINT, no data
        ]
        server.write(b"".join(t for t, *_ in inject))
        h.expect_silence(0.3)  # none of it is answered
        bad, unknown, badlen = (sum(item[i] for item in inject) for i in (1, 2, 3))

        for k in range(50, 101):
            answer = h.step(k, x, omega)
            assert _torques(answer) == bittrue.step(design.fixed, state, x, omega, v_ref), k
        seen = _by_name(answer)
        r, c = seen["REJECTS"], seen["COUNTERS"]
        assert (r["BAD_FRAME"], r["UNKNOWN_ID"], r["BAD_LENGTH"], r["OUT_OF_RANGE"]) == (bad, unknown, badlen, 0)
        assert c["RX_REJECTED"] == bad + unknown + badlen + 1 and c["RX_OK"] == 1 + 3 * 101, c  # + 1: own id
        assert prog.proc.poll() is None

        server.conn.close()  # the server goes away: exit 1, one line
        server.conn = None
        assert prog.wait() == 1
        assert prog.stderr() == f"pipebot-fw: socketcand {HOST}:{server.port} {CHANNEL}: Connection reset by peer\n"
    finally:
        prog.close()
        server.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def _one_line_exit_2(prog: Program, says: str, within: float) -> float:
    t0 = time.monotonic()
    assert prog.wait(timeout=within) == 2
    took = time.monotonic() - t0
    err = prog.stderr()
    assert err.count("\n") == 1 and err.startswith("pipebot-fw: ") and says in err, err
    assert prog.proc.stdout.read() == b""  # no CAN line: the link never became ready
    return took


@pytest.mark.alone
def test_a_refused_connection_is_one_line_and_exit_2(built):
    program, _ = built
    port = _free_port()
    prog = Program(program, "--can-socketcand", f"{HOST}:{port}")
    try:
        _one_line_exit_2(prog, f"socketcand {HOST}:{port} {CHANNEL}: cannot connect: Connection refused", 2.0)
    finally:
        prog.close()


@pytest.mark.alone
def test_an_unreachable_address_gives_up_within_the_connect_timeout(built):
    program, _ = built
    prog = Program(program, "--can-socketcand", "192.0.2.1:29536")  # TEST-NET-1: nobody answers
    try:
        # at once (no route here) or at the connect timeout: bounded either way
        _one_line_exit_2(prog, "socketcand 192.0.2.1:29536 vcan0: cannot connect", CONNECT_S + 3.0)
    finally:
        prog.close()


@pytest.mark.parametrize("script, says", [
    ("silent", "no '< hi >' (on connect) from the server within"),
    ("no-ok", "expected '< ok >' (answering '< open vcan0 >'), got '< error could not open bus >'"),
    ("garbage", "expected '< hi >' (on connect), got text that is not a socketcand element"),
    ("close", "the server closed the connection before '< ok >' (answering '< rawmode >')"),
])
@pytest.mark.alone
def test_a_failed_handshake_is_one_line_and_exit_2_within_its_timeout(built, script, says):
    program, _ = built
    server = FakeServer()
    prog = Program(program, "--can-socketcand", f"{HOST}:{server.port}")
    try:
        server.accept()
        t0 = time.monotonic()
        if script == "garbage":
            server.write(b"HTTP/1.1 400 Bad Request\r\n\r\n")
        elif script != "silent":
            server.write(b"< hi >")
            assert server.element() == "< open vcan0 >"
            if script == "no-ok":
                server.write(b"< error could not open bus >")
            else:
                server.write(b"< ok >")
                assert server.element() == "< rawmode >"
                server.conn.close()
                server.conn = None
        _one_line_exit_2(prog, says, HANDSHAKE_S + 3.0)
        took = time.monotonic() - t0
        if script == "silent":
            assert HANDSHAKE_S * 0.9 <= took <= HANDSHAKE_S + 2.0, took
        else:
            assert took < HANDSHAKE_S, took
    finally:
        prog.close()
        server.close()


@pytest.mark.parametrize("args, says", [
    (["--can-socketcand", "localhost"], "expected HOST:PORT"),
    (["--can-socketcand", "127.0.0.1:0"], "expected HOST:PORT"),
    (["--can-socketcand", "127.0.0.1:70000"], "expected HOST:PORT"),
    (["--can-socketcand", "::1:29536"], "expected HOST:PORT"),
    (["--can-socketcand", "127.0.0.1:29536", "--can-channel", "a<b"], "--can-channel 'a<b'"),
    (["--can-socketcand", "127.0.0.1:29536", "--can-channel", "x" * 65], "--can-channel"),
    (["--can-channel", "vcan1"], "--can-channel goes with --can-socketcand"),
    (["--can-socketcand"], "missing value after '--can-socketcand'"),
    (["--tty", "/dev/null", "--can-socketcan", "vcan0"], "more than one link"),
    (["--can-socketcand", "127.0.0.1:1", "--can-socketcan", "vcan0"], "more than one link"),
    (["--can-socketcan", "an-interface-name-too-long"], "--can-socketcan 'an-interface-name-too-long'"),
])
def test_a_bad_can_argument_is_one_line_and_exit_2(built, args, says):
    program, _ = built
    proc = subprocess.run([str(program), *args], capture_output=True, timeout=EXIT_TIMEOUT_S, check=False)
    err = proc.stderr.decode()
    assert proc.returncode == 2, err
    assert err.count("\n") == 1 and says in err, err
    assert proc.stdout == b""


# ---- SocketCAN -------------------------------------------------------------------

def _af_can_error() -> tuple[str | None, int | None]:
    """(why socket(AF_CAN) does not work here, its errno), or (None, None) when it works."""
    if not all(hasattr(socket, n) for n in ("AF_CAN", "SOCK_RAW", "CAN_RAW")):
        return "this Python has no AF_CAN", None
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        return f"socket(AF_CAN, SOCK_RAW, CAN_RAW) fails here: {exc}", exc.errno
    return None, None


AF_CAN_ERROR, AF_CAN_ERRNO = _af_can_error()


@pytest.fixture(scope="module")
def socketcan_fw(tmp_path_factory):
    """The plain build of the paper design: prebuilt on the host for the vcan box (tests/socketcan_env.py)."""
    return prebuilt_or_build(tmp_path_factory.mktemp("host-can-socketcan"))


@pytest.mark.socketcan
def test_socketcan_300_lockstep_steps_give_the_torques_of_the_bittrue_model(socketcan_fw):
    # Plain build only: ASan programs do not run inside the user-mode Linux box.
    fw = socketcan_fw
    prog = Program(fw.art.host_program, "--can-socketcan", VCAN)
    bus = None
    try:
        assert prog.announcement() == f"CAN socketcan {VCAN}"
        bus = can.Bus(interface="socketcan", channel=VCAN, receive_own_messages=False)
        run_lockstep(Harness(BusLink(bus), Wire(fw.art.generated / "pipebot.dbc")), fw, steps=300, seed=20240613)
        assert prog.stop() == 0 and prog.stderr() == ""
    finally:
        if bus is not None:
            bus.shutdown()
        prog.close()


@pytest.mark.skipif(AF_CAN_ERRNO != errno.EAFNOSUPPORT,
                    reason="socket(AF_CAN) works here" if AF_CAN_ERROR is None else
                    f"socket(AF_CAN) does not fail with EAFNOSUPPORT here: {AF_CAN_ERROR}")
def test_socketcan_without_kernel_support_is_one_clear_line_and_exit_2(built):
    program, _ = built
    proc = subprocess.run([str(program), "--can-socketcan", "vcan0"], capture_output=True,
                          timeout=EXIT_TIMEOUT_S, check=False)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.decode() == NO_SOCKETCAN_LINE
    assert proc.stdout == b""
