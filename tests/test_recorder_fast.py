"""The recorder's own line formatting writes the files python-can's writers and ``csv.writer`` write, byte for byte.

The reference is built here from the real python-can writers (``CanutilsLogWriter``, the recorder's
``_RunASCWriter``) and ``csv.writer``, fed the way the recorder fed them before it formatted the lines itself.
"""
from __future__ import annotations

import csv
import math
from datetime import datetime
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipebot.hil.results.recorder import COLUMNS, FLUSH_EVERY_ROWS, NUMERIC_COLUMNS, FrameBlock, Recorder, _RunASCWriter

START = 1_700_000_000.123


def reference(folder: Path, channel: str, rows: list) -> None:
    """What the recorder wrote with python-can's writers and csv.writer (its code before issue 11)."""
    folder.mkdir()
    start_us = 1000 * round(START * 1e3)
    with open(folder / "trajectories.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        writers = [can.io.CanutilsLogWriter(folder / "can.log", channel=channel),
                   _RunASCWriter(folder / "can.asc", datetime.fromtimestamp(start_us / 1e6))]
        writers[1].log_event("pipebot run start", start_us / 1e6)
        for values, names, msgs in rows:
            w.writerow([f"{x:.9g}" for x in values] + list(names))
            for t, can_id, data, tx in msgs:
                msg = can.Message(timestamp=(start_us + round(t * 1e6)) / 1e6, arbitration_id=can_id, data=data,
                                  is_extended_id=False, is_rx=not tx, channel=channel)
                for wr in writers:
                    wr.on_message_received(msg)
        for wr in writers:
            wr.stop()


def recorded(folder: Path, channel: str, rows: list) -> None:
    rec = Recorder(folder, channel, start_unix_s=START)
    try:
        for values, names, msgs in rows:
            for m in msgs:
                rec.message(m[1], m[2], m[3], m[0])
            t, v, phi, phidot, psi, psidot, tau1, tau2, tau3, v_ref = values
            rec.row(t, (0.0, v, phi, phidot, psi, psidot), np.array([tau1, tau2, tau3]), v_ref, *names)
    finally:
        rec.close()


def same_files(a: Path, b: Path) -> None:
    for name in ("trajectories.csv", "can.log", "can.asc"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, 1e-300, 0.5]),
                   st.integers(-10, 10))
times = st.floats(0.0, 1e5, allow_nan=False)
message = st.tuples(times, st.integers(0, 0x7FF), st.binary(max_size=8), st.booleans())
names = st.tuples(st.sampled_from(["RUN", "INIT", "SAFE", 'we"ird', "a,b", ""]), st.sampled_from(["", "NONE", "x y"]))
row = st.tuples(st.tuples(*[floats] * 10), names, st.lists(message, max_size=5))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rows=st.lists(row, max_size=12), channel=st.sampled_from(["vcan0", "can1", "7", "bus"]))
def test_rows_and_frames_are_written_as_python_can_and_csv_write_them(tmp_path_factory, rows, channel):
    base = tmp_path_factory.mktemp("rec")
    reference(base / "ref", channel, rows)
    recorded(base / "new", channel, rows)
    same_files(base / "ref", base / "new")


def test_a_run_long_enough_to_flush_keeps_the_files_equal(tmp_path):
    """Over several flushes (FLUSH_EVERY_ROWS), with times that go backwards once (candump holds the first)."""
    rows = []
    for k in range(3 * FLUSH_EVERY_ROWS + 7):
        t = k * 1e-3
        msgs = [(t, 0x101, bytes([k & 0xFF, 1, 2, 3, 4, 5, 6, 7]), True), (t, 0x181, b"\x00" * 8, False)]
        if k == 150:
            msgs.append((0.0, 0x7FF, b"", False))
        rows.append(((t, math.sin(t), -t, 1 / (k + 1), 0.0, -0.0, 1.5, -2.25, 3e-7, 0.5), ("RUN", ""), msgs))
    reference(tmp_path / "ref", "vcan0", rows)
    recorded(tmp_path / "new", "vcan0", rows)
    same_files(tmp_path / "ref", tmp_path / "new")


def booked_one_by_one(folder: Path, values, names, msgs, before) -> None:
    rec = Recorder(folder, "vcan0", start_unix_s=START)
    try:
        j = 0
        for r, (row_values, row_names) in enumerate(zip(values, names)):
            while j < len(msgs) and before[j] <= r:
                rec.message(msgs[j][1], msgs[j][2], msgs[j][3], msgs[j][0])
                j += 1
            t, v, phi, phidot, psi, psidot, tau1, tau2, tau3, v_ref = row_values
            rec.row(t, (0.0, v, phi, phidot, psi, psidot), (tau1, tau2, tau3), v_ref, *row_names)
        for m in msgs[j:]:
            rec.message(m[1], m[2], m[3], m[0])
    finally:
        rec.close()


def booked_in_bulk(folder: Path, values, names, msgs, before) -> Recorder:
    rec = Recorder(folder, "vcan0", start_unix_s=START)
    try:
        block = FrameBlock(t=[m[0] for m in msgs], can_id=[m[1] for m in msgs], length=[len(m[2]) for m in msgs],
                           tx=[m[3] for m in msgs], data=b"".join(m[2].ljust(8, b"\xaa") for m in msgs),
                           before_row=list(before))
        rec.rows(np.array(values, dtype=float).reshape(-1, 10), names, block)
        arrays = rec.arrays()
    finally:
        rec.close()
    return arrays


@st.composite
def steps(draw):
    """Rows and the messages booked before each (a step's share one time, as a C loop's capture has them)."""
    n = draw(st.integers(0, 2 * FLUSH_EVERY_ROWS + 30))
    values, names, msgs, before = [], [], [], []
    base = draw(st.lists(message, min_size=1, max_size=5))  # the frames of a step, repeated with its data
    for r in range(n + 1):
        t = r * 1e-3 if r < n else n * 1e-3
        for m in (base if draw(st.integers(0, 9)) else draw(st.lists(message, max_size=3))):
            msgs.append((t, m[1], m[2] if r % 3 else bytes(8 - len(m[2])) + m[2][:0], m[3]))
            before.append(r)
        if r < n:
            values.append((t, *draw(st.tuples(*[floats] * 8)), 0.5))
            names.append(draw(names_))
    return values, names, msgs, before


names_ = names


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=steps())
def test_rows_in_bulk_write_what_rows_one_by_one_write(tmp_path_factory, case):
    base = tmp_path_factory.mktemp("bulk")
    booked_one_by_one(base / "one", *case)
    arrays = booked_in_bulk(base / "bulk", *case)
    same_files(base / "one", base / "bulk")
    values = np.array(case[0], dtype=float).reshape(-1, 10)
    for i, c in enumerate(NUMERIC_COLUMNS):
        assert arrays[c].tobytes() == values[:, i].tobytes()


@pytest.mark.parametrize("start", [1_797_788_094.042, 1_797_788_094.004, 1_797_788_094.0, 1_797_788_094.999])
def test_the_asc_date_keeps_milliseconds_below_100(tmp_path, start):
    """python-can writes 42 ms as ".42" and reads that back as 420 ms; the run's ASC says ".042"."""
    rec = Recorder(tmp_path, start_unix_s=start)
    rec.message(0x110, bytes(8), tx=True, t=0.25)
    rec.row(0.0, [0.0] * 6, [0.0] * 3, 0.0, "RUN")
    rec.close()
    (log,), (asc,) = can.CanutilsLogReader(str(tmp_path / "can.log")), can.ASCReader(str(tmp_path / "can.asc"),
                                                                                   relative_timestamp=False)
    assert log.timestamp == pytest.approx(start + 0.25, abs=1e-6)
    assert asc.timestamp == pytest.approx(log.timestamp, abs=1e-6)
