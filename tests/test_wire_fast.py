"""The lockstep loop's positional codec (encoder_for, unpack) is the dict codec (encode, decode), errors included."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipebot.designer.codegen import generate
from pipebot.hil.links.wire_codec import EncodeError, Wire


@pytest.fixture(scope="module")
def wire(paper_design, tmp_path_factory):
    out = tmp_path_factory.mktemp("gen")
    generate(paper_design.doc, out)
    return Wire(out / "pipebot.dbc")


value = st.one_of(st.integers(-2**40, 2**40), st.integers(-40000, 70000), st.floats(-1e6, 1e6),
                  st.sampled_from([math.nan, math.inf, -math.inf, "x", None, True]))


@settings(max_examples=400, deadline=None)
@given(data=st.data())
def test_positional_encoding_is_dict_encoding(wire, data):
    """Any subset of a message's signals, in any order, with in- and out-of-range and bad values."""
    codec = wire.by_name[data.draw(st.sampled_from(sorted(wire.by_name)))]
    names = data.draw(st.permutations(codec.signals).flatmap(lambda p: st.integers(0, len(p)).map(lambda n: p[:n])))
    values = data.draw(st.lists(value, min_size=len(names), max_size=len(names)))
    try:
        want = codec.encode(dict(zip(names, values)))
    except EncodeError as exc:
        with pytest.raises(EncodeError) as got:
            codec.encoder_for(names)(*values)
        assert str(got.value) == str(exc)
    else:
        assert codec.encoder_for(names)(*values) == want


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_unpack_is_decode_in_signal_order(wire, data):
    codec = wire.by_name[data.draw(st.sampled_from(sorted(wire.by_name)))]
    raw = data.draw(st.binary(min_size=codec.dlc, max_size=codec.dlc))
    assert dict(zip(codec.signals, codec.unpack(raw))) == codec.decode(raw)
    with pytest.raises(ValueError, match=codec.name):
        codec.unpack(raw + b"\x00")


def test_a_name_that_is_no_signal_is_refused(wire):
    with pytest.raises(ValueError, match="IMU: no signal OMEGA1"):
        wire.by_name["IMU"].encoder_for(("PHI", "OMEGA1"))
