"""A frame with one of the firmware's own transmit ids is counted as what it is: GUARDS.OWN_ID.

Issue 17 §2. Before: SEQUENCE (0x124) from another firmware on the bus was counted as REJECTS.UNKNOWN_ID (in
the SIL library and over serial every own id was; the CAN ports dropped TORQUE, STATUS, COUNTERS and REJECTS
without counting them and passed SEQUENCE on as unknown). Now each of the firmware's own ids (TORQUE, STATUS,
COUNTERS, REJECTS, SEQUENCE, GUARDS) is rejected and counted in GUARDS.OWN_ID ("another node speaks as this
one") and in COUNTERS.RX_REJECTED, on every link, and REJECTS.UNKNOWN_ID keeps the ids no message has.

The firmware is the real one: the SIL library, the host program over a pty (serial frames), and the host
program on the CAN hub with a second client on the channel playing the other firmware.
"""
from __future__ import annotations

import time

import can
import pytest

from pipebot.designer.firmware_build import build_firmware
from pipebot.hil.links.can_hub.server import CanHub
from pipebot.hil.links.sil_library import SilApp, load_library
from pipebot.hil.links.wire_codec import Wire

X = {"PHI": 300, "PHIDOT": 20, "PSI": -200, "PSIDOT": -10}
OMEGA = {"OMEGA1": 100, "OMEGA2": -50, "OMEGA3": 25}
STRANGER = {"SEQUENCE": {"DUPLICATES": 7, "LATE": 1}, "TORQUE": {"TAU1": 5, "STEP": 3}, "STATUS": {"STATE": 1},
            "COUNTERS": {"RX_OK": 9}, "REJECTS": {}, "GUARDS": {}}
"""One well-formed frame of each of the firmware's own messages, as another firmware would send them."""


@pytest.fixture(scope="module")
def fw(paper_design, tmp_path_factory):
    art = build_firmware(paper_design.doc, tmp_path_factory.mktemp("build"), "gcc")
    return art, Wire(art.generated / "pipebot.dbc"), load_library(art.sil_library)


def test_the_firmwares_own_ids_are_the_wires_firmware_messages(fw):
    """The set this test sends is the DBC's: every message the FIRMWARE node sends."""
    _, wire, _ = fw
    assert set(STRANGER) == {name for name in wire.by_name if "FIRMWARE" in wire.db.get_message_by_name(name).senders}


def _sil_run(lib, wire: Wire, strangers: list[str]) -> tuple[dict[str, dict[str, int]], list]:
    """Steps 0..150 on a SIL instance, ``strangers`` sent before step 30; the last of each answer, the torques."""
    app = SilApp(lib)
    last: dict[str, dict[str, int]] = {}
    torques = []

    def send(name: str, raw: dict[str, int]) -> list:
        got = [wire.decode(*m) for m in app.on_message(*wire.encode(name, raw))]
        last.update(got)
        return got

    send("SETPOINT", {"V_REF": 2000, "MODE": 0})
    for k in range(151):
        if k == 30:
            for name in strangers:
                assert send(name, STRANGER[name]) == []  # rejected: nothing answered
        send("IMU", X)
        send("WHEELS", {**OMEGA, "STEP": k})
        torques.append(dict(send("SYNC", {"STEP": k}))["TORQUE"])
    return last, torques


def test_sil_another_firmwares_sequence_counts_as_own_id_not_unknown_id(fw):
    """Before: REJECTS.UNKNOWN_ID = 1 for one SEQUENCE from another node; now GUARDS.OWN_ID = 1."""
    _, wire, lib = fw
    last, torques = _sil_run(lib, wire, ["SEQUENCE"])
    assert last["REJECTS"]["UNKNOWN_ID"] == 0, last["REJECTS"]
    assert last["GUARDS"]["OWN_ID"] == 1, last["GUARDS"]
    assert last["COUNTERS"]["RX_REJECTED"] == 1
    assert last["SEQUENCE"]["DUPLICATES"] == 0  # the stranger's values were not taken as the firmware's
    assert torques == _sil_run(lib, wire, [])[1]  # nothing else changed


def test_sil_every_own_id_counts_as_own_id_and_an_unknown_one_as_unknown(fw):
    _, wire, lib = fw
    last, _ = _sil_run(lib, wire, list(STRANGER))
    assert last["GUARDS"]["OWN_ID"] == len(STRANGER) and last["REJECTS"]["UNKNOWN_ID"] == 0
    assert last["COUNTERS"]["RX_REJECTED"] == len(STRANGER)
    app = SilApp(lib)
    assert app.on_message(0x7FF, b"\x00") == []
    for k in range(51):
        out = [wire.decode(*m) for m in app.on_message(*wire.encode("SYNC", {"STEP": k}))]
    guards = dict(out)["GUARDS"]
    assert guards["OWN_ID"] == 0


def test_serial_host_program_counts_a_sequence_frame_as_own_id(fw):
    """Over the pty: a SEQUENCE frame (msg_id 0x24) written to the firmware, as a second firmware's would be."""
    import test_host_pty  # the pty harness of the host program's own tests

    art, wire, _ = fw
    f = test_host_pty.Firmware(art.host_program, wire.db)
    try:
        h = f.h
        h.start_run(2000)
        for name in ("SEQUENCE", "TORQUE"):
            can_id, data = wire.encode(name, STRANGER[name])
            h.send_bytes(h.frame(can_id & 0xFF, data))
        h.expect_silence(0.2)  # none of it answered
        answer = []
        for k in range(51):
            answer = h.step(k, list(X.values()), list(OMEGA.values()))
        seen = dict(answer)
        assert seen["GUARDS"]["OWN_ID"] == 2 and seen["TORQUE"]["STEP"] == 50, seen
        answer = h.step(100, list(X.values()), list(OMEGA.values()))
        seen = dict(answer)
        assert seen["REJECTS"]["UNKNOWN_ID"] == 0 and seen["COUNTERS"]["RX_REJECTED"] == 2, seen
        assert f.stop() == 0
    finally:
        f.close()


def test_can_host_program_counts_another_firmwares_frames_as_own_id(fw):
    """On the CAN hub: a second client on the channel sends SEQUENCE and TORQUE frames (another firmware, or an
    orphan of an earlier run). Before: SEQUENCE was REJECTS.UNKNOWN_ID and TORQUE was dropped uncounted."""
    import test_host_can  # the hub harness of the host program's own tests

    art, wire, _ = fw
    hub = CanHub(test_host_can.HOST, 0)
    hub.start(timeout=5.0)
    try:
        on = test_host_can.OnHub(art.host_program, wire, hub)
        other = can.Bus(interface="socketcand", host=test_host_can.HOST, port=hub.port,
                        channel=test_host_can.CHANNEL, tcp_tune=True)
        try:
            assert hub.wait_for_listeners(test_host_can.CHANNEL, 3, timeout=5.0), hub.stats()
            h = on.h
            h.start_run(2000)
            before = hub.stats().frames_received
            for name in ("SEQUENCE", "TORQUE", "SEQUENCE"):
                can_id, data = wire.encode(name, STRANGER[name])
                other.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False), timeout=1.0)
            assert hub.wait_until(lambda s: s.frames_received >= before + 3, timeout=5.0), hub.stats()
            deadline = time.monotonic() + 5.0
            relayed = 0
            while relayed < 3:  # the harness sees the other node's frames too: not answers
                assert time.monotonic() < deadline, relayed
                relayed += on.bus.recv(timeout=0.2) is not None
            answer = []
            for k in range(51):
                answer = h.step(k, list(X.values()), list(OMEGA.values()))
            seen = dict(answer)
            assert seen["GUARDS"]["OWN_ID"] == 3, seen
            seen = dict(h.step(100, list(X.values()), list(OMEGA.values())))
            assert seen["REJECTS"]["UNKNOWN_ID"] == 0 and seen["COUNTERS"]["RX_REJECTED"] == 3, seen
        finally:
            other.shutdown()
            on.close()
    finally:
        hub.stop(timeout=5.0)
