"""A stranger's STEP far from the expected one is rejected and counted; a real jump is followed within R periods.

Issue 17 §2, first item. Before: stamp_is_new() took any STEP up to 2^15 ahead as new, after which every real
stamp looked older ("LATE"): one SYNC with STEP = k + 1000 left the next 1,000 real steps unanswered
(k + 20,000: 0 of 1,500 answered), and in realtime one WHEELS with STEP = k + 2000 held SAFE/WHEELS_TIMEOUT and
zero torque for 2,000 periods. Now (firmware/app/pb_app.h, "Stamps") a STEP more than W = PB_STAMP_WINDOW
periods ahead of or behind the last accepted one is rejected (GUARDS.FAR_STEP, in RX_REJECTED) and the
reference kept, so the very next real step is answered; R = PB_STAMP_RESYNC far stamps in a row that agree
with each other are a sender that truly jumped, and are followed: R - 1 steps unanswered, the R-th answered.

Everything runs on the real compiled firmware: the SIL library (the application, codec and supervisor built
from the same sources as the host program and the Cortex-M image), and the host program over a pty in realtime.
"""
from __future__ import annotations

import time
from pathlib import Path

import pytest

from pipebot.designer import wire as wire_schema
from pipebot.designer.firmware_build import build_firmware
from pipebot.hil.links.sil_library import SilApp, load_library
from pipebot.hil.links.wire_codec import Wire

W, R = wire_schema.STAMP_WINDOW, wire_schema.STAMP_RESYNC
RUN, SAFE = wire_schema.STATES.index("RUN"), wire_schema.STATES.index("SAFE")
X = {"PHI": 300, "PHIDOT": 20, "PSI": -200, "PSIDOT": -10}          # a small tilt: torques far from zero
OMEGA = {"OMEGA1": 100, "OMEGA2": -50, "OMEGA3": 25}


@pytest.fixture(scope="module")
def fw(paper_design, tmp_path_factory):
    """The paper design's firmware, built with gcc: (artifacts, wire, SIL library)."""
    art = build_firmware(paper_design.doc, tmp_path_factory.mktemp("build"), "gcc")
    return art, Wire(art.generated / "pipebot.dbc"), load_library(art.sil_library)


class Robot:
    """One firmware instance of the SIL library driven as the harness drives it, answers decoded."""

    def __init__(self, lib, wire: Wire, realtime: bool = False) -> None:
        self.app, self.wire = SilApp(lib, realtime=realtime), wire
        self.state: int | None = None
        self.last: dict[str, dict[str, int]] = {}
        self.send("SETPOINT", {"V_REF": 2000, "MODE": 0})

    def send(self, name: str, raw: dict[str, int]) -> list[tuple[str, dict[str, int]]]:
        """One message in; the firmware's answers out (each booked in :attr:`last`, STATUS in :attr:`state`)."""
        can_id, data = self.wire.encode(name, raw)
        return self._book(self.app.on_message(can_id, data))

    def _book(self, out: list[tuple[int, bytes]]) -> list[tuple[str, dict[str, int]]]:
        got = [self.wire.decode(can_id, data) for can_id, data in out]
        for name, raw in got:
            self.last[name] = raw
            if name == "STATUS":
                self.state = raw["STATE"]
        return got

    def step(self, k: int) -> dict[str, int] | None:
        """Lockstep step k: IMU, WHEELS(k), SYNC(k); the TORQUE answering it, or None."""
        self.send("IMU", X)
        self.send("WHEELS", {**OMEGA, "STEP": k & 0xFFFF})
        got = dict(self.send("SYNC", {"STEP": k & 0xFFFF}))
        return got.get("TORQUE")

    def tick(self, k: int) -> dict[str, int]:
        """Realtime period k: IMU, WHEELS(k), then the firmware's tick; its TORQUE."""
        self.send("IMU", X)
        self.send("WHEELS", {**OMEGA, "STEP": k & 0xFFFF})
        return dict(self._book(self.app.on_tick()))["TORQUE"]


def answered(robot: Robot, steps: range) -> list[int]:
    """The steps of ``steps`` whose own TORQUE came."""
    out = []
    for k in steps:
        t = robot.step(k)
        if t is not None and t["STEP"] == k & 0xFFFF:
            out.append(k)
    return out


def stranger_sync(lib, wire: Wire, offset: int, k0: int = 100, after: int = 1500) -> tuple[int, Robot, Robot]:
    """A run with one SYNC(k0 + offset) after step k0's answer; (steps answered of the ``after`` that follow,
    the robot, a twin that never got the stranger frame)."""
    robot, twin = Robot(lib, wire), Robot(lib, wire)
    assert answered(robot, range(k0 + 1)) == answered(twin, range(k0 + 1)) == list(range(k0 + 1))
    assert robot.send("SYNC", {"STEP": (k0 + offset) & 0xFFFF}) == []  # rejected: nothing answered
    return len(answered(robot, range(k0 + 1, k0 + 1 + after))), robot, twin


@pytest.mark.parametrize("offset", [1000, 20000, 2**15 - 1, 2**15, W + 1, -(W + 1), -5000])
def test_one_sync_far_from_the_step_costs_no_period(fw, offset):
    """Before: + 1000 left 1,000 of 1,500 steps unanswered, + 20,000 and 2^15 - 1 all 1,500; now none."""
    _, wire, lib = fw
    n, robot, _ = stranger_sync(lib, wire, offset)
    assert n == 1500, f"SYNC at k + {offset}: {1500 - n} of the next 1,500 steps unanswered"
    assert robot.state == RUN
    assert robot.last["GUARDS"]["FAR_STEP"] == 1 and robot.last["GUARDS"]["RESYNCS"] == 0, robot.last["GUARDS"]
    assert robot.last["SEQUENCE"]["LATE"] == 0 and robot.last["SEQUENCE"]["MISSED_PERIODS"] == 0
    assert robot.last["COUNTERS"]["RX_REJECTED"] == 1  # counted as rejected, under its reason


def test_the_torques_after_a_stranger_frame_are_those_of_a_run_without_it(fw):
    """Bit for bit: the rejected frame changed nothing, not even the controller's memory."""
    _, wire, lib = fw
    robot, twin = stranger_sync(lib, wire, 1000, after=0)[1:]
    for k in range(101, 400):
        assert robot.step(k) == twin.step(k), k


@pytest.mark.parametrize("offset", [1000, 20000, 2**15 - 1])
def test_one_wheels_far_ahead_costs_no_period_and_its_speeds_are_not_taken(fw, offset):
    _, wire, lib = fw
    robot, twin = Robot(lib, wire), Robot(lib, wire)
    for k in range(100):
        assert robot.step(k) == twin.step(k)
    robot.send("IMU", X)
    twin.send("IMU", X)
    robot.send("WHEELS", {"OMEGA1": 3000, "OMEGA2": 3000, "OMEGA3": 3000, "STEP": (100 + offset) & 0xFFFF})
    for k in range(100, 1600):
        assert robot.step(k) == twin.step(k), k  # every step answered, with the twin's torques
    assert robot.state == RUN and robot.last["GUARDS"]["FAR_STEP"] == 1


def test_stranger_frames_between_the_real_ones_never_take_over(fw):
    """A second harness clocking its own sequence on the same bus: R of its frames agree with each other,
    but a real one comes between, so the reference stays the real harness's."""
    _, wire, lib = fw
    robot = Robot(lib, wire)
    for k in range(300):
        assert robot.step(k) is not None
        robot.send("SYNC", {"STEP": (k + 20000) & 0xFFFF})
        robot.send("WHEELS", {**OMEGA, "STEP": (k + 20000) & 0xFFFF})
    assert robot.last["GUARDS"]["RESYNCS"] == 0 and robot.last["GUARDS"]["FAR_STEP"] == 2 * 250, robot.last
    assert robot.state == RUN


@pytest.mark.parametrize("restart_at", [0, 40000])
def test_a_harness_that_truly_jumped_is_answered_again_within_r_periods(fw, restart_at):
    """The harness restarts its count (at 0 after 1,000 steps: 1,000 behind) or skips ahead far: R - 1 steps
    unanswered, the R-th answered (zero torque, SAFE: the gap is unknown), then RUN again."""
    _, wire, lib = fw
    robot = Robot(lib, wire)
    assert len(answered(robot, range(1000))) == 1000
    got = [robot.step(restart_at + j) for j in range(R + 1)]
    assert got[:R - 1] == [None] * (R - 1), got
    assert got[R - 1] is not None and got[R - 1]["STEP"] == restart_at + R - 1
    assert (got[R - 1]["TAU1"], got[R - 1]["TAU2"], got[R - 1]["TAU3"]) == (0, 0, 0)
    assert got[R] is not None and got[R]["STEP"] == restart_at + R and robot.state == RUN
    assert (got[R]["TAU1"], got[R]["TAU2"], got[R]["TAU3"]) != (0, 0, 0)
    assert len(answered(robot, range(restart_at + R + 1, restart_at + 600))) == 600 - R - 1
    assert robot.last["GUARDS"]["RESYNCS"] == 2  # WHEELS and SYNC
    assert robot.last["GUARDS"]["FAR_STEP"] == 2 * (R - 1)


def test_realtime_one_wheels_far_ahead_does_not_hold_safe(fw):
    """Before: one WHEELS with STEP = k + 2000 made the next 2,000 real ones LATE: SAFE/WHEELS_TIMEOUT and zero
    torque for 2,000 periods (2 s at 1 kHz). Now: not one period out of RUN."""
    _, wire, lib = fw
    robot = Robot(lib, wire, realtime=True)
    for k in range(500):
        robot.tick(k)
    assert robot.state == RUN
    robot.send("WHEELS", {**OMEGA, "STEP": (499 + 2000) & 0xFFFF})
    out_of_run = 0
    for k in range(500, 3000):
        t = robot.tick(k)
        out_of_run += robot.state != RUN or (t["TAU1"], t["TAU2"], t["TAU3"]) == (0, 0, 0)
    assert out_of_run == 0, f"{out_of_run} of 2,500 periods out of RUN or with zero torque"
    assert robot.last["GUARDS"]["FAR_STEP"] == 1


def test_w_and_r_are_stated_where_a_reader_looks(fw):
    """pb_design.h and the DBC say W and R (from designer/wire.py); pb_app.h and docs/firmware.md too."""
    art, wire, _ = fw
    header = (art.generated / "pb_design.h").read_text()
    assert f"#define PB_STAMP_WINDOW              {W}u" in header and f"#define PB_STAMP_RESYNC              {R}u" in header
    dbc = (art.generated / "pipebot.dbc").read_text()
    assert f"more than {W} ahead of or behind" in dbc and f"adopted after {R} far stamps" in dbc
    repo = Path(__file__).resolve().parent.parent
    assert "W = PB_STAMP_WINDOW (256) and R = PB_STAMP_RESYNC (3)" in (repo / "firmware/app/pb_app.h").read_text()
    doc = (repo / "docs/firmware.md").read_text()
    assert f"W = {W}" in doc and f"R = {R}" in doc


@pytest.mark.alone  # real time on the host program: periods of 1 ms
def test_realtime_host_program_one_wheels_far_ahead_does_not_hold_safe(fw):
    """The host program over a pty in realtime: one WHEELS with STEP = k + 2000. Before, STATUS said
    SAFE/WHEELS_TIMEOUT for 2 s; now RUN again within 0.3 s (on an idle machine at once; a loaded one may
    lose a period or two of its own), and GUARDS counts the stranger frame."""
    import test_host_pty  # the pty harness of the host program's own tests

    art, wire, _ = fw
    db = wire.db
    f = test_host_pty.Firmware(art.host_program, db, "--mode", "realtime")
    try:
        h = f.h
        h.start_run(2000)

        def drive(seconds: float, k: int, stranger_at: float | None = None) -> tuple[int, list[tuple[float, str, dict]]]:
            seen: list[tuple[float, str, dict]] = []
            t0 = time.monotonic()
            sent = False
            while time.monotonic() - t0 < seconds:
                h.send("IMU", **X)
                h.send("WHEELS", **OMEGA, STEP=k & 0xFFFF)
                if stranger_at is not None and not sent and time.monotonic() - t0 >= stranger_at:
                    h.send("WHEELS", **OMEGA, STEP=(k + 2000) & 0xFFFF)
                    sent = True
                k += 1
                time.sleep(0.0005)
                h.poll()
                for fr in h.frames:
                    msg = h.by_serial[fr.msg_id]
                    seen.append((time.monotonic() - t0, msg.name, msg.decode(fr.data, decode_choices=False,
                                                                              scaling=False)))
                h.frames.clear()
            return k, seen

        k, seen = drive(0.5, 0)
        assert any(n == "STATUS" and s["STATE"] == RUN for _, n, s in seen), "never reached RUN"
        k, seen = drive(1.0, k, stranger_at=0.2)
        after = [s["STATE"] for t, n, s in seen if n == "STATUS" and t >= 0.5]
        assert RUN in after, f"no STATUS in RUN from 0.3 s after the stranger frame on: {after[:10]}"
        guards = [s for _, n, s in seen if n == "GUARDS"]
        assert guards and guards[-1]["FAR_STEP"] == 1, guards[-1:]
        assert f.stop() == 0
    finally:
        f.close()
