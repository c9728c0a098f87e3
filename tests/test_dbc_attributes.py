"""The DBC's attributes, read by cantools: each message's period (GenMsgCycleTime) and the bus type."""
from __future__ import annotations

import json

import cantools
import pytest

from pipebot.designer.codegen import SEND_EVERY_PERIODS, cycle_times_ms, generate
from pipebot.hil.links import link_budget
from pipebot.hil.links.wire_codec import Wire


@pytest.fixture(scope="module")
def dbc_path(paper_design, tmp_path_factory):
    out = tmp_path_factory.mktemp("dbc")
    generate(paper_design.doc, out)
    return out / "pipebot.dbc"


def test_cantools_reads_each_messages_period_at_the_designs_rate(dbc_path):
    db = cantools.database.load_file(str(dbc_path))
    periods = {m.name: m.cycle_time for m in db.messages}
    # paper preset: 1 kHz, so one control period is 1 ms
    assert periods == {"IMU": 1, "WHEELS": 1, "SYNC": 1, "TORQUE": 1, "STATUS": 10, "COUNTERS": 100,
                       "REJECTS": 100, "SEQUENCE": 100, "GUARDS": 100,
                       "SETPOINT": None}  # an event message: cantools reads GenMsgCycleTime 0 as None
    setpoint = db.get_message_by_name("SETPOINT")
    assert setpoint.dbc.attributes["GenMsgCycleTime"].value == 0  # written, not left to the default
    assert setpoint.send_type is None


def test_the_bus_is_declared_can_and_named(dbc_path):
    db = cantools.database.load_file(str(dbc_path))
    assert db.dbc.attributes["BusType"].value == "CAN"
    assert db.dbc.attribute_definitions["BusType"].default_value == "CAN"
    assert [b.name for b in db.buses] == ["pipebot"]


def test_cycle_times_follow_the_rate_and_never_round_a_cyclic_message_to_zero(paper_design):
    doc = json.loads(json.dumps(paper_design.doc))
    doc["sampled"]["rate_hz"] = 2000.0  # 0.5 ms per period
    got = cycle_times_ms(doc)
    assert (got["TORQUE"], got["STATUS"], got["COUNTERS"], got["SETPOINT"]) == (1, 5, 50, 0)
    doc["sampled"]["rate_hz"] = 250.0
    got = cycle_times_ms(doc)
    assert (got["IMU"], got["STATUS"], got["SEQUENCE"], got["SETPOINT"]) == (4, 40, 400, 0)


def test_the_periods_are_the_ones_the_link_budget_counts(dbc_path):
    """hil/links/link_budget.py budgets the rates the firmware sends at; the DBC must state the same."""
    per_step = link_budget.per_step(Wire(dbc_path), "lockstep")
    assert {name: 1.0 / every for name, every in SEND_EVERY_PERIODS.items()} == per_step
