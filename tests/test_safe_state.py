"""The safe state, measured on the real host program over its pseudo-terminal.

The program (firmware/ports/posix) is built from the paper design as
``pipebot build`` builds it, started as the harness starts it
(:class:`pipebot.hil.links.firmware_proc.FirmwareProcess`), and driven frame by frame
(hil/links/framing.py, the DBC's messages through cantools): in lockstep
each step is IMU, WHEELS(STEP = k), SYNC(STEP = k) (designer/wire.py).

What is asserted is the design's promise (``firmware.watchdog_periods`` =
N, pb_supervisor.h): after a watched stream's last message the firmware
runs N periods on the held value and answers zero torque, SAFE, with the
stream as the reason, in period N + 1 -- an exact count in lockstep, a
bound in real time (the firmware's own 1 kHz timer). Lost SYNCs count as
periods without data; duplicated frames and stamps are dropped and
counted, never acted on twice. A tilt beyond the design range faults from
the first such reading (sil and the host program).

``pytest -s tests/test_safe_state.py`` prints the figures (docs/firmware.md
quotes them).
"""
from __future__ import annotations

import csv
import json
import statistics
import time
from pathlib import Path

import cantools
import pytest

import hostfw
from pipebot.designer import bittrue
from pipebot.designer.firmware_build import build_firmware
from pipebot.designer.wire import angle_fault_limit
from pipebot.hil.links import framing
from pipebot.hil.links.firmware_proc import FirmwareProcess

serial = pytest.importorskip("serial", reason="pyserial is needed to talk to the pty")

REPLY_TIMEOUT_S = 5.0
SAFE, FAULT = 2, 3
IMU_TIMEOUT, WHEELS_TIMEOUT, OUT_OF_RANGE = 1, 2, 4
X, OMEGA, V_REF = [2000, 300, -1000, 50], [1000, 1100, 1200], 6000
REALTIME_REPEATS = 7


@pytest.fixture(scope="module")
def art(paper_design, tmp_path_factory):
    if hostfw.shutil.which("gcc") is None:
        pytest.skip("gcc is not installed")
    return build_firmware(paper_design.doc, tmp_path_factory.mktemp("build"), "gcc")


@pytest.fixture(scope="module")
def n_watchdog(paper_design) -> int:
    return int(paper_design.doc["inputs"]["config"]["firmware"]["watchdog_periods"])


class Frames(hostfw.LockstepSteps):
    """A port to the firmware: frames by name, raw frames, decoded answers (others' frames skipped)."""

    reply_timeout_s = REPLY_TIMEOUT_S

    def __init__(self, port, dbc: Path) -> None:
        self.port = port
        self.db = cantools.database.load_file(str(dbc))
        self.by_serial = {m.frame_id & 0xFF: m for m in self.db.messages}
        self.parser = framing.FrameParser()
        self.frames: list[tuple[float, framing.Frame]] = []
        self.seq = 0

    def frame(self, name: str, **raw: int) -> bytes:
        """One frame of message `name`; it takes the next sequence number."""
        msg = self.db.get_message_by_name(name)
        out = framing.encode_frame(msg.frame_id & 0xFF, self.seq, msg.encode(raw, scaling=False))
        self.seq = (self.seq + 1) & 0xFF
        return out

    def write(self, data: bytes) -> None:
        self.port.write(data)
        self.port.flush()

    def send(self, name: str, **raw: int) -> None:
        self.write(self.frame(name, **raw))

    def poll(self) -> None:
        got = self.port.read(max(1, self.port.in_waiting))
        now = time.monotonic()
        self.frames.extend((now, f) for f in self.parser.feed(got) if f.msg_id in self.by_serial)  # not PIL's

    def recv_timed(self, deadline: float) -> tuple[float, str, dict[str, int]]:
        while not self.frames:
            assert time.monotonic() < deadline, "no answer from the firmware in time"
            self.poll()
        t, f = self.frames.pop(0)
        msg = self.by_serial[f.msg_id]
        return t, msg.name, msg.decode(f.data, decode_choices=False, scaling=False)

    def recv(self, deadline: float) -> tuple[str, dict[str, int]]:
        return self.recv_timed(deadline)[1:]


class Pty(Frames):
    """The host program on its pty, started as the harness starts it."""

    def __init__(self, art, mode: str = "lockstep") -> None:
        self.fw = FirmwareProcess(art.host_program, ["--mode", mode], announce="PTY")
        try:
            port = serial.Serial(self.fw.announced, baudrate=115200, timeout=0.002, write_timeout=REPLY_TIMEOUT_S)
        except BaseException:
            self.fw.stop()
            raise
        super().__init__(port, art.generated / "pipebot.dbc")

    def close(self) -> None:
        self.port.close()
        self.fw.stop()


@pytest.fixture
def pty(art):
    p = Pty(art)
    try:
        yield p
    finally:
        p.close()


def _torques(answer) -> list[int]:
    return hostfw.torques(answer)


def _running(h: Pty, paper_design, steps: int = 10) -> tuple[bittrue.ControllerState, int]:
    """Steps 0 .. steps-1 with every stream, checked against the bit-true model; (state, next k)."""
    h.start_run(V_REF)
    state = bittrue.ControllerState()
    for k in range(steps):
        assert _torques(h.step(k, X, OMEGA)) == bittrue.step(paper_design.fixed, state, X, OMEGA, V_REF), k
    return state, steps


# ---- lockstep: exact counts -------------------------------------------------------

@pytest.mark.parametrize("stream, reason", [("IMU", IMU_TIMEOUT), ("WHEELS", WHEELS_TIMEOUT)])
def test_a_stopped_stream_gives_zero_torque_in_period_n_plus_1_in_lockstep(pty, paper_design, n_watchdog,
                                                                            stream, reason, capsys):
    state, k = _running(pty, paper_design)
    last = k - 1  # the stream's last message is in step `last`
    periods = None
    for k in range(k, k + 10):
        answer = pty.step(k, None if stream == "IMU" else X, None if stream == "WHEELS" else OMEGA)
        if _torques(answer) == [0, 0, 0]:
            periods = k - last
            status = hostfw.by_name(answer)["STATUS"]  # sent because the state changed
            assert (status["STATE"], status["REASON"]) == (SAFE, reason)
            break
        # the held value: the bit-true step on the last inputs
        assert _torques(answer) == bittrue.step(paper_design.fixed, state, X, OMEGA, V_REF)
    assert periods == n_watchdog + 1
    with capsys.disabled():
        print(f"\nlockstep, {stream} stops: first zero torque {periods} periods after its last message")
    # it comes back, primed, when the stream does
    answer = pty.step(k + 1, X, OMEGA)
    assert hostfw.by_name(answer)["STATUS"]["STATE"] == 1
    assert _torques(answer) == bittrue.step(paper_design.fixed, bittrue.ControllerState(), X, OMEGA, V_REF)


def test_lost_syncs_count_as_periods_without_data(pty, paper_design, n_watchdog):
    state, k = _running(pty, paper_design)

    def data_only(k):  # the step's data, its SYNC lost
        pty.send("IMU", PHI=X[0], PHIDOT=X[1], PSI=X[2], PSIDOT=X[3])
        pty.send("WHEELS", OMEGA1=OMEGA[0], OMEGA2=OMEGA[1], OMEGA3=OMEGA[2], STEP=k)

    # N SYNCs lost: tolerated, and no period ran for them
    for _ in range(n_watchdog):
        data_only(k)
        k += 1
    answer = pty.step(k, X, OMEGA)
    assert answer[-1][1]["STEP"] == k
    assert _torques(answer) == bittrue.step(paper_design.fixed, state, X, OMEGA, V_REF)
    # N + 1 lost: the first SYNC after them answers SAFE and zero torque, the next RUN again
    for _ in range(n_watchdog + 1):
        k += 1
        data_only(k)
    k += 1
    answer = pty.step(k, X, OMEGA)
    status = hostfw.by_name(answer)["STATUS"]
    assert (status["STATE"], status["REASON"]) == (SAFE, IMU_TIMEOUT) and _torques(answer) == [0, 0, 0]
    k += 1
    answer = pty.step(k, X, OMEGA)
    assert hostfw.by_name(answer)["STATUS"]["STATE"] == 1
    assert _torques(answer) == bittrue.step(paper_design.fixed, bittrue.ControllerState(), X, OMEGA, V_REF)
    while k < 100:
        k += 1
        seen = hostfw.by_name(pty.step(k, X, OMEGA))
        if k == 50:
            assert seen["SEQUENCE"]["MISSED_PERIODS"] == 2 * n_watchdog + 1, seen["SEQUENCE"]
    assert seen["COUNTERS"]["SEQ_GAPS"] == 2 * n_watchdog + 1  # the SYNC gaps; every WHEELS came


@pytest.fixture(params=["host", "cortex-m3"])
def port_under_test(request, art, paper_design, tmp_path_factory):
    """The host program on its pty, and the Cortex-M3 image in QEMU on its UART (its own port code)."""
    if request.param == "host":
        p = Pty(art)
        try:
            yield p
        finally:
            p.close()
        return
    from pipebot.common.errors import UserError
    from pipebot.hil.links.pil import qemu

    for tool in ("arm-none-eabi-gcc", qemu.QEMU):
        if hostfw.shutil.which(tool) is None:
            pytest.skip(f"{tool} is not installed")
    root = tmp_path_factory.mktemp("cm3")
    try:
        elf = build_firmware(paper_design.doc, root, target="cortex-m3").elf
    except UserError as exc:
        raise AssertionError(f"the cortex-m3 build failed: {exc}") from None
    with qemu.QemuFirmware(elf, "cortex-m3") as q:
        yield Frames(q.port, root / "generated" / "pipebot.dbc")


def test_duplicated_frames_and_stamps_are_dropped_counted_and_never_run_twice(port_under_test, paper_design):
    pty = port_under_test
    pty.start_run(V_REF)
    state = bittrue.ControllerState()
    for k in range(101):
        imu = pty.frame("IMU", PHI=X[0], PHIDOT=X[1], PSI=X[2], PSIDOT=X[3])
        pty.write(imu + imu)  # no stamp: only the port's sequence check can tell (DUPLICATES, RX_OK below)
        wheels = pty.frame("WHEELS", OMEGA1=OMEGA[0], OMEGA2=OMEGA[1], OMEGA3=OMEGA[2], STEP=k)
        pty.write(wheels + wheels)  # the same bytes and sequence number twice (the port drops one)
        pty.send("WHEELS", OMEGA1=-OMEGA[0], OMEGA2=0, OMEGA3=0, STEP=k)  # the same STEP again (the app drops it)
        sync = pty.frame("SYNC", STEP=k)
        pty.write(sync + sync)
        pty.send("SYNC", STEP=k)
        answer = pty.until_torque()
        assert answer[-1][1]["STEP"] == k  # a second answer to step k - 1 would be here
        assert _torques(answer) == bittrue.step(paper_design.fixed, state, X, OMEGA, V_REF), k
        seen = hostfw.by_name(answer)
        if k == 50:
            # steps 0..49, and step 50's IMU and WHEELS repeats: SEQUENCE goes out in step 50's period,
            # before its SYNC repeats arrive
            assert seen["SEQUENCE"]["DUPLICATES"] == 5 * 50 + 3 and seen["SEQUENCE"]["LATE"] == 0, seen["SEQUENCE"]
    c = seen["COUNTERS"]
    assert c["SEQ_GAPS"] == 0 and c["RX_REJECTED"] == 0, c  # a repeat is no gap: SEQ_GAPS never went down
    assert c["RX_OK"] == 1 + 3 * 101, c  # each step's IMU, WHEELS and SYNC, once: the repeated IMU frame too


# ---- realtime: bounds ---------------------------------------------------------------

def _realtime_stop(art, stream: str, period_s: float) -> tuple[float, int] | None:
    """Realtime: both streams every period until RUN, then `stream` stops.

    The stop comes in the first period after 0.1 s in which the firmware's
    last STATUS says RUN and the harness's last 10 sends were each at most
    1.5 periods apart. Returns (seconds from the last message of `stream` to
    the first zero TORQUE's arrival, the REASON then reported), or None when
    the harness itself was late after the stop (two sends more than 1.5
    periods apart): with N = 1 the firmware rightly goes SAFE when the
    harness misses a period, and that trial would measure the harness.
    """
    h = Pty(art, "realtime")
    try:
        h.start_run(V_REF)
        t0 = time.monotonic()
        k, state, last, zero_at, reason, stopped = 0, 0, None, None, None, False
        sends: list[float] = []
        while zero_at is None or reason is None:
            now = time.monotonic()
            assert now - t0 < 5.0, "no zero torque within 5 s"
            gaps = [b - a for a, b in zip(sends[-11:], sends[-10:])]
            if stopped and gaps and gaps[-1] > 1.5 * period_s:
                return None
            if not stopped and now - t0 > 0.1 and state == 1 and len(gaps) == 10 \
                    and max(gaps) <= 1.5 * period_s:
                stopped = True
            frames = b""
            if not (stopped and stream == "IMU"):
                frames += h.frame("IMU", PHI=X[0], PHIDOT=X[1], PSI=X[2], PSIDOT=X[3])
            if not (stopped and stream == "WHEELS"):
                frames += h.frame("WHEELS", OMEGA1=OMEGA[0], OMEGA2=OMEGA[1], OMEGA3=OMEGA[2], STEP=k & 0xFFFF)
            h.write(frames)  # one write a period
            sends.append(time.monotonic())
            if not stopped:
                last = sends[-1]
            k += 1
            h.poll()
            while h.frames:
                t, name, sig = h.recv_timed(now + 1.0)
                if name == "STATUS":
                    state = sig["STATE"]
                    if stopped and state == SAFE and reason is None:
                        reason = sig["REASON"]
                if name == "TORQUE" and stopped and zero_at is None and t > last:
                    if (sig["TAU1"], sig["TAU2"], sig["TAU3"]) == (0, 0, 0):
                        zero_at = t
            while time.monotonic() < now + period_s:  # pace by the wall clock, one step a period
                h.poll() if h.port.in_waiting else time.sleep(0.0001)
        return zero_at - last, reason
    finally:
        h.close()


@pytest.mark.parametrize("stream, want", [("IMU", IMU_TIMEOUT), ("WHEELS", WHEELS_TIMEOUT)])
@pytest.mark.alone
def test_a_stopped_stream_gives_zero_torque_within_a_bound_in_realtime(art, paper_design, n_watchdog, stream,
                                                                       want, capsys):
    period = 1.0 / paper_design.doc["sampled"]["rate_hz"]
    got, tries = [], 0
    while len(got) < REALTIME_REPEATS and tries < 4 * REALTIME_REPEATS:
        tries += 1
        trial = _realtime_stop(art, stream, period)
        if trial is not None:
            got.append(trial)
    if len(got) < 3:
        pytest.skip(f"the harness missed periods in {tries - len(got)} of {tries} trials: this host is too busy "
                    "for a 1 kHz realtime measurement now")
    # The other stream named as the reason: both timed out, which needs the firmware itself to have missed
    # its ticks (its process descheduled on a busy host, then two ticks back to back). Such a trial is late
    # by more than N + 2 periods; one that names the wrong stream in time is a defect.
    late_by_host = [(d, r) for d, r in got if r != want and d > (n_watchdog + 2) * period]
    assert all(r == want for d, r in got if (d, r) not in late_by_host), got
    got = [(d, r) for d, r in got if r == want]
    if len(got) < 3:
        pytest.skip(f"the firmware itself missed its ticks in {len(late_by_host)} trials: this host is too busy "
                    "for a 1 kHz realtime measurement now")
    delays = [d for d, _ in got]
    # Never before the N held periods. The firmware answers zero torque in its tick N + 1 after the
    # message arrived, so within N + 2 periods of the send (it may land just after a tick); the median
    # is held to that plus 2 ms, each sample to 50 ms (the arrival time is taken when the harness
    # reads, which is late at times on a shared 2-core machine).
    assert all(n_watchdog * period <= d <= 0.050 for d in delays), delays
    assert statistics.median(delays) <= (n_watchdog + 2) * period + 0.002, delays
    with capsys.disabled():
        print(f"\nrealtime, {stream} stops: first zero torque {min(delays) * 1e3:.2f} / "
              f"{statistics.median(delays) * 1e3:.2f} / {max(delays) * 1e3:.2f} ms (min / median / max of "
              f"{len(delays)} valid trials of {tries}) after its last message")


# ---- tilt beyond the design range: FAULT -------------------------------------------

@pytest.mark.parametrize("transport, phi_deg", [("sil", 60.0), ("serial", 60.0), ("sil", 50.0)])
def test_a_tilt_beyond_the_design_range_faults_from_the_first_reading(paper_design, art, tmp_path, transport,
                                                                      phi_deg):
    from pipebot.hil.robot import scenario as scenarios
    from pipebot.hil.runners.session import TransportOptions, run

    toml = tmp_path / "tilt.toml"
    toml.write_text(f'name = "tilt"\nduration_s = 0.05\n[setpoint]\nprofile = [[0.0, 0.1]]\n'
                    f'[initial]\nphi_deg = {phi_deg}\npsi_deg = 0.0\n'
                    '[[checks]]\nname = "velocity reaches V_d"\nmetric = "v_settle_s"\ncompare = "<"\n'
                    'threshold = 0.5\n')
    sc = scenarios.load(toml)
    res = run(paper_design.doc, sc, art, TransportOptions(transport=transport), tmp_path / "run", plot=False,
              progress=False)
    assert res.outcome.error is None
    with open(tmp_path / "run" / "trajectories.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 50
    assert all(r["firmware_state"] == "FAULT" for r in rows), {r["firmware_state"] for r in rows}
    assert all(float(r[f"tau{i}_Nm"]) == 0.0 for r in rows for i in (1, 2, 3))
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["firmware_status"]["STATE"] == FAULT and m["firmware_status"]["REASON"] == OUT_OF_RANGE
    assert m["firmware_states_seen"] == ["FAULT"]


def test_the_fault_limit_is_the_design_range_and_the_wire_carries_the_whole_word(paper_design):
    doc = paper_design.doc
    from pipebot.designer.wire import by_name

    phi = by_name(doc)["IMU"].signals[0]
    limit = angle_fault_limit(doc)
    assert limit == int(0.8 * 2 ** 15) == 26214  # ranges.angle_rad = 0.8 rad at Q0.15
    assert (phi.raw_min, phi.raw_max) == (-32768, 32767)  # beyond the limit on both sides
    # a design whose range fills its word still faults on the saturated reading
    full = json.loads(json.dumps(doc))
    full["inputs"]["config"]["ranges"]["angle_rad"] = 32767 * 2.0 ** -15
    assert angle_fault_limit(full) == 32766


def test_the_harness_link_delivers_a_repeated_frame_from_the_firmware_once():
    """hil/links/serial_link.py reads the firmware's sequence numbers as the firmware reads the harness's."""
    from pipebot.hil.links.serial_link import SerialLink

    port = serial.serial_for_url("loop://", timeout=0.01)
    link = SerialLink(port, {0x20: 0x120})
    try:
        a, b = framing.encode_frame(0x20, 7, b"\x01" * 8), framing.encode_frame(0x20, 8, b"\x02" * 8)
        port.write(a + a + b + b + a)  # 7, 7, 8, 8, 7: the repeats go, a reordered 7 stays
        got = [link.recv(0.2) for _ in range(4)]
        assert got == [(0x120, b"\x01" * 8), (0x120, b"\x02" * 8), (0x120, b"\x01" * 8), None]
        assert link.duplicates == 2
    finally:
        link.close()
