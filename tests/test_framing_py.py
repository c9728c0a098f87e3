"""Tests of hil/links/framing.py, and the cross-check against the C framer.

The Python tests check the wire format against independent facts (the CRC
catalogue value, a worked example, COBS properties); the cross-check runs
tests/c/frame_tool.c (the C encoder and parser) and the Python twin on the
same inputs and requires identical bytes, frames and counters.
"""
from __future__ import annotations

import binascii
import random
from pathlib import Path

import pytest
from cobs import cobs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import ctools
from pipebot.hil.links import framing
from pipebot.hil.links.framing import Frame, FrameParser, encode_frame, seq_gap

u8 = st.integers(0, 255)
data_field = st.binary(min_size=0, max_size=framing.MAX_DATA)
message = st.tuples(u8, u8, data_field)
WORKED_EXAMPLE = bytes.fromhex("03 21 07 04 01 8b 50 00")  # pb_serial_frame.h


# ---- CRC, encoder ----------------------------------------------------------

def test_crc_hqx_is_crc16_ccitt_false_catalogue_check_value():
    assert binascii.crc_hqx(b"123456789", 0xFFFF) == 0x29B1
    assert framing.crc16_ccitt_false(b"123456789") == 0x29B1
    assert framing.crc16_ccitt_false(b"") == 0xFFFF


def test_crc16_matches_a_bitwise_reference():
    def reference(data: bytes) -> int:
        crc = 0xFFFF
        for byte in data:
            crc ^= byte << 8
            for _ in range(8):
                crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
        return crc

    rng = random.Random(1)
    for n in range(0, 40):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert framing.crc16_ccitt_false(data) == reference(data)


def test_encode_frame_matches_worked_example():
    assert encode_frame(0x21, 0x07, b"\x00\x01") == WORKED_EXAMPLE


@given(message)
def test_encode_frame_layout(msg):
    msg_id, seq, data = msg
    wire = encode_frame(msg_id, seq, data)
    assert len(wire) == len(data) + 6 <= framing.MAX_WIRE
    assert wire[-1] == 0 and 0 not in wire[:-1]
    payload = cobs.decode(wire[:-1])
    assert payload[:2] == bytes((msg_id, seq)) and payload[2:-2] == data
    assert int.from_bytes(payload[-2:], "little") == binascii.crc_hqx(payload[:-2], 0xFFFF)


@pytest.mark.parametrize("msg_id, seq, data, what", [
    (256, 0, b"", "msg_id"), (-1, 0, b"", "msg_id"), (0, 256, b"", "seq"),
    (0, -1, b"", "seq"), (0, 0, bytes(9), "at most 8"),
])
def test_encode_frame_rejects_out_of_range_input(msg_id, seq, data, what):
    with pytest.raises(ValueError, match=what):
        encode_frame(msg_id, seq, data)


# ---- parser ---------------------------------------------------------------

@given(message)
def test_round_trip_one_frame(msg):
    msg_id, seq, data = msg
    p = FrameParser()
    assert p.feed(encode_frame(msg_id, seq, data)) == [Frame(msg_id, seq, data)]
    assert p.counters.as_dict() == {"frames_ok": 1, "oversized": 0, "cobs_error": 0,
                                    "too_short": 0, "bad_crc": 0}
    assert p.pending == 0


@given(st.lists(message, max_size=30), st.data())
def test_round_trip_stream_in_arbitrary_chunks(msgs, draw):
    stream = b"".join(encode_frame(*m) for m in msgs)
    cuts = sorted(draw.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    p = FrameParser()
    got: list[Frame] = []
    for a, b in zip([0, *cuts], [*cuts, len(stream)]):
        got += p.feed(stream[a:b])
    assert got == [Frame(*m) for m in msgs]
    assert p.counters.frames_ok == len(msgs) and p.counters.dropped == 0


@given(message, st.integers(0, 11 * 8 - 1))
def test_every_single_bit_error_in_the_payload_is_a_bad_crc(msg, bit):
    msg_id, seq, data = msg
    body = bytes((msg_id, seq)) + data
    payload = bytearray(body + framing.crc16_ccitt_false(body).to_bytes(2, "little"))
    bit %= 8 * len(payload)
    payload[bit // 8] ^= 1 << (bit % 8)
    p = FrameParser()
    assert p.feed(cobs.encode(bytes(payload)) + b"\x00") == []
    assert p.counters.bad_crc == 1 and p.counters.dropped == 1


def test_truncated_frame_is_dropped_as_cobs_error_and_next_frame_received():
    wire = encode_frame(0x05, 0x01, b"\x11\x22\x33")  # one COBS block
    p = FrameParser()
    for keep in range(1, len(wire) - 1):
        assert p.feed(wire[:keep] + b"\x00") == []
    assert p.counters.cobs_error == len(wire) - 2 == p.counters.dropped
    assert p.feed(wire) == [Frame(0x05, 0x01, b"\x11\x22\x33")]


def test_too_short_payloads_are_counted():
    p = FrameParser()
    for n in range(framing.MIN_PAYLOAD):
        assert p.feed(cobs.encode(b"\x21\x07\x8b"[:n]) + b"\x00") == []
    assert p.counters.too_short == framing.MIN_PAYLOAD == p.counters.dropped


def test_oversized_run_is_counted_once_and_parser_resyncs():
    wire = encode_frame(0x30, 0x02, b"\x09")
    p = FrameParser()
    assert p.feed(b"\x42" * 13) == [] and p.counters.oversized == 0
    assert p.feed(b"\x42") == [] and p.counters.oversized == 1 and p.discarding
    assert p.feed(b"\x42" * 100 + wire) == []  # the frame's bytes are still junk
    assert p.counters.oversized == 1 and not p.discarding
    assert p.feed(wire) == [Frame(0x30, 0x02, b"\x09")]
    assert p.counters.dropped == 1


def test_thirteen_bytes_are_a_candidate_frame_not_oversized():
    p = FrameParser()
    assert p.feed(b"\x42" * 13 + b"\x00") == []
    assert (p.counters.oversized, p.counters.cobs_error) == (0, 1)
    assert p.feed(encode_frame(1, 2, b"\xee" * 8)) == [Frame(1, 2, b"\xee" * 8)]


def test_empty_frames_are_ignored_and_uncounted():
    p = FrameParser()
    frames = p.feed(b"\x00\x00\x00" + encode_frame(1, 2, b"\x55") + b"\x00\x00")
    assert frames == [Frame(1, 2, b"\x55")]
    assert p.counters.dropped == 0 and p.counters.frames_ok == 1


def test_garbage_between_frames_costs_one_drop_per_run():
    rng = random.Random(2024)
    stream = b""
    for seq in range(6):
        stream += encode_frame(0x40, seq, b"\xde\xad\x00\xbe")
        stream += bytes(rng.randrange(1, 256) for _ in range(rng.randrange(1, 21))) + b"\x00"
    p = FrameParser()
    assert [f.seq for f in p.feed(stream)] == list(range(6))
    assert p.counters.dropped == 6


def test_counters_saturate_like_the_c_uint32():
    p = FrameParser()
    p.counters.too_short = 2**32 - 1
    p.feed(b"\x01\x00")
    assert p.counters.too_short == 2**32 - 1


def _terminated_runs(stream: bytes) -> int:
    """Independent count of what the parser must account for: each non-empty
    run of non-zero bytes that a 0x00 ends, plus each unterminated run that
    already exceeds the maximum encoded length."""
    runs = stream.split(b"\x00")
    done = sum(1 for r in runs[:-1] if r)
    return done + (1 if len(runs[-1]) > framing.MAX_ENCODED else 0)


@settings(suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=600))
def test_any_bytes_are_accounted_for_exactly_once(stream):
    p = FrameParser()
    frames = p.feed(stream)
    assert len(frames) == p.counters.frames_ok
    assert p.counters.frames_ok + p.counters.dropped == _terminated_runs(stream)
    assert p.pending <= framing.MAX_ENCODED


def test_seq_gap_wraps():
    assert seq_gap(7, 8) == 0 and seq_gap(255, 0) == 0
    assert seq_gap(250, 3) == 8 and seq_gap(0, 255) == 254 and seq_gap(5, 5) == 255
    assert all(seq_gap(p, (p + k + 1) % 256) == k for p in range(256) for k in range(255))
    with pytest.raises(ValueError, match="now"):
        seq_gap(0, 256)


# ---- cross-check against the C framer --------------------------------------

@pytest.fixture(scope="module")
def frame_tool(tmp_path_factory) -> Path:
    compilers = ctools.available_compilers()
    if not compilers:
        pytest.skip("no C compiler (gcc or clang) on PATH for the C cross-check")
    out = tmp_path_factory.mktemp("frame_tool") / "frame_tool"
    return ctools.compile_c(
        [ctools.FIRMWARE_CODEC / "pb_crc16.c", ctools.FIRMWARE_CODEC / "pb_cobs.c",
         ctools.FIRMWARE_CODEC / "pb_serial_frame.c", ctools.TESTS_C / "frame_tool.c"],
        out, cc=compilers[0])


def _c(tool: Path, args: list[str], stdin: bytes) -> str:
    proc = ctools.run(tool, args, stdin=stdin, timeout=30.0)
    assert proc.returncode == 0, proc.stderr.decode()
    return proc.stdout.decode()


def _python_report(stream: bytes) -> str:
    """The Python parser's result in frame_tool's output format."""
    p = FrameParser()
    lines = [f"frame {f.msg_id:02x} {f.seq:02x} {f.data.hex() or '-'}" for f in p.feed(stream)]
    c = p.counters
    lines.append(f"counters frames_ok={c.frames_ok} oversized={c.oversized} "
                 f"cobs_error={c.cobs_error} too_short={c.too_short} bad_crc={c.bad_crc} "
                 f"pending={p.pending} discarding={int(p.discarding)}")
    return "\n".join(lines) + "\n"


def _c_encode(tool: Path, msgs: list[tuple[int, int, bytes]]) -> list[str]:
    text = "".join(f"{i:02x} {s:02x} {d.hex() or '-'}\n" for i, s, d in msgs)
    return _c(tool, ["encode"], text.encode()).splitlines()


def test_c_and_python_encode_identical_bytes(frame_tool):
    rng = random.Random(7)
    msgs = [(i, s, bytes(n)) for i in (0, 0xFF) for s in (0, 0xFF) for n in range(9)]
    msgs += [(rng.randrange(256), rng.randrange(256),
              bytes(rng.choice((0, rng.randrange(256))) for _ in range(rng.randrange(9))))
             for _ in range(2000)]
    c_lines = _c_encode(frame_tool, msgs)
    assert len(c_lines) == len(msgs)
    for m, line in zip(msgs, c_lines):
        assert line == encode_frame(*m).hex(), m


def test_c_encodes_the_worked_example(frame_tool):
    assert _c_encode(frame_tool, [(0x21, 0x07, b"\x00\x01")]) == [WORKED_EXAMPLE.hex()]


def test_c_refuses_nine_data_bytes_like_python(frame_tool):
    assert _c_encode(frame_tool, [(1, 2, bytes(9))]) == ["error"]
    with pytest.raises(ValueError):
        encode_frame(1, 2, bytes(9))


@settings(max_examples=40, deadline=None)
@given(st.lists(message, min_size=1, max_size=40))
def test_c_and_python_encode_identical_bytes_hypothesis(frame_tool, msgs):
    assert _c_encode(frame_tool, msgs) == [encode_frame(*m).hex() for m in msgs]


def _fixed_streams() -> dict[str, bytes]:
    rng = random.Random(42)

    def msg() -> tuple[int, int, bytes]:
        return (rng.randrange(256), rng.randrange(256),
                bytes(rng.choice((0, rng.randrange(256))) for _ in range(rng.randrange(9))))

    good = [encode_frame(*msg()) for _ in range(30)]
    flips = b""
    for wire in good:
        for pos in range(len(wire) - 1):
            for bit in (0, 3, 7):
                w = bytearray(wire)
                w[pos] ^= 1 << bit
                flips += bytes(w)
    truncs = b"".join(w[:k] + b"\x00" for w in good[:10] for k in range(len(w) - 1))
    garbage = b"".join(w + bytes(rng.randrange(256) for _ in range(rng.randrange(30)))
                       for w in good)
    oversized = b"".join(w + b"\x55" * n + b"\x00" for w, n in zip(good, range(10, 40)))
    short = b"".join(cobs.encode(bytes(rng.randrange(256) for _ in range(n))) + b"\x00"
                     for n in range(4) for _ in range(5))
    return {
        "good": b"".join(good),
        "good_with_empties": b"\x00\x00" + b"\x00".join(good) + b"\x00\x00",
        "bit_flips": flips,
        "truncations": truncs,
        "garbage_between": garbage,
        "oversized_runs": oversized,
        "too_short": short,
        "joined_mid_frame": good[0][4:] + b"".join(good[1:5]),
        "unterminated_tail": b"".join(good[:3]) + good[3][:-3],
        "unterminated_oversized": b"".join(good[:3]) + b"\x77" * 50,
        "random_bytes": bytes(rng.choice((0, rng.randrange(1, 256), rng.randrange(1, 256)))
                              for _ in range(20000)),
        "all_zeros": bytes(100),
        "empty": b"",
    }


FIXED = _fixed_streams()


def test_fixed_streams_exercise_every_counter():
    """Guard against a vacuous cross-check: the streams below hit every outcome."""
    total = {k: 0 for k in framing.FrameCounters().as_dict()}
    for stream in FIXED.values():
        p = FrameParser()
        p.feed(stream)
        for k, v in p.counters.as_dict().items():
            total[k] += v
    assert all(v > 0 for v in total.values()), total


@pytest.mark.parametrize("chunk", ["1", "5", "4096"])
@pytest.mark.parametrize("name", sorted(FIXED))
def test_c_and_python_parse_streams_identically(frame_tool, name, chunk):
    stream = FIXED[name]
    assert _c(frame_tool, ["parse", chunk], stream) == _python_report(stream)


def _mutated(wire: bytes, how: int, where: int) -> bytes:
    w = bytearray(wire)
    pos = where % len(w)
    if how == 0:
        w[pos] ^= 1 << (where % 8)           # bit flip (may create or remove a 0x00)
    elif how == 1:
        del w[pos]                           # lost byte
    elif how == 2:
        w.insert(pos, where & 0xFF)          # extra byte
    else:
        w = w[:pos]                          # cut short
    return bytes(w)


piece = st.one_of(
    st.builds(lambda m: encode_frame(*m), message),
    st.builds(lambda m, how, where: _mutated(encode_frame(*m), how, where),
              message, st.integers(0, 3), st.integers(0, 1000)),
    st.binary(max_size=40),
    st.builds(lambda n, b: bytes([b]) * n, st.integers(12, 40), st.integers(1, 255)),
    st.just(b"\x00"),
)


@settings(max_examples=150, deadline=None)
@given(st.lists(piece, max_size=25))
def test_c_and_python_parse_composed_streams_identically(frame_tool, pieces):
    stream = b"".join(pieces)
    assert _c(frame_tool, ["parse", "3"], stream) == _python_report(stream)
