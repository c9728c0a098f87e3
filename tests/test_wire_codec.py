"""The harness's struct codec is the DBC's codec: equal to cantools on every message."""
from __future__ import annotations

import random

import pytest

from pipebot.designer.codegen import generate
from pipebot.hil.links.wire_codec import Wire


@pytest.fixture(scope="module")
def wire(paper_design, tmp_path_factory):
    out = tmp_path_factory.mktemp("gen")
    generate(paper_design.doc, out)
    return Wire(out / "pipebot.dbc")


def test_struct_codec_equals_cantools_for_random_values(wire):
    rng = random.Random(3)
    for msg in wire.db.messages:
        codec = wire.by_name[msg.name]
        for _ in range(500):
            raw = {s.name: rng.randint(round(s.minimum / s.scale), round(s.maximum / s.scale)) for s in msg.signals}
            can_id, data = wire.encode(msg.name, raw)
            assert can_id == msg.frame_id
            assert data == wire.db.encode_message(msg.name, raw, scaling=False, strict=True)
            assert wire.decode(can_id, data) == (msg.name, raw)
        assert codec.dlc == msg.length


def test_encoding_saturates_to_the_signal_range(wire):
    _, data = wire.encode("IMU", {"PHI": 10**6, "PSI": -10**6})
    raw = wire.decode(0x110, data)[1]
    assert raw["PHI"] == wire.by_name["IMU"].raw_max[0] and raw["PSI"] == wire.by_name["IMU"].raw_min[2]


def test_unknown_id_and_wrong_length(wire):
    assert wire.decode(0x7FF, b"") is None
    with pytest.raises(ValueError, match="IMU"):
        wire.decode(0x110, b"\x00" * 7)


def test_sync_is_the_lowest_priority_harness_message_and_status_states_the_watchdog(wire, paper_design):
    """A transmitter that sends pending frames lowest id first must still send a step's SYNC after its data."""
    harness = {m.name: m.frame_id for m in wire.db.messages if "HARNESS" in m.senders}
    assert set(harness) == {"IMU", "WHEELS", "SETPOINT", "SYNC"}
    assert harness["SYNC"] == max(harness.values())
    assert [s.name for s in wire.db.get_message_by_name("SYNC").signals] == ["STEP"]
    n = paper_design.doc["inputs"]["config"]["firmware"]["watchdog_periods"]
    assert f"watchdog_periods = {n} control period" in wire.db.get_message_by_name("STATUS").comment
