"""pipebot generate: deterministic output, a golden copy, a DBC that cantools reads, a C codec equal to cantools."""
from __future__ import annotations

import ctypes
import json
import subprocess
from pathlib import Path

import cantools
import pytest

import ctools
import variants
from pipebot import cli
from pipebot.designer.codegen import OUTPUTS, render
from pipebot.designer.codegen import generate
from pipebot.designer.design_file import load_design
from pipebot.common.errors import UserError

GOLDEN = Path(__file__).parent / "golden" / "paper"


def test_rendering_twice_is_byte_identical(paper_design):
    assert render(paper_design.doc) == render(json.loads(json.dumps(paper_design.doc)))


def test_paper_preset_output_equals_the_golden_copy(paper_design):
    """tests/golden/paper holds the reviewed output; regenerate it with
    `pipebot design && pipebot generate -o tests/golden/paper` when a change is intended."""
    files = render(paper_design.doc)
    assert sorted(p.name for p in GOLDEN.iterdir()) == sorted(OUTPUTS)
    for name, text in files.items():
        assert (GOLDEN / name).read_text() == text, f"{name} differs from tests/golden/paper/{name}"


def test_each_file_says_what_produced_it(paper_design):
    for name, text in render(paper_design.doc).items():
        head = "\n".join(text.splitlines()[:8])
        assert "pipebot 0.1.0" in head and paper_design.hash[:16] in head, name
        assert "20" + "26" not in head  # no date


def test_dbc_loads_with_cantools_and_scales_follow_the_formats(paper_design, tmp_path):
    generate(paper_design.doc, tmp_path)
    db = cantools.database.load_file(str(tmp_path / "pipebot.dbc"))
    f = paper_design.fixed.formats
    imu = db.get_message_by_name("IMU")
    assert imu.frame_id == 0x110 and imu.length == 8
    assert imu.get_signal_by_name("PHI").scale == 2.0 ** -f["phi"].frac_bits
    assert db.get_message_by_name("TORQUE").get_signal_by_name("TAU1").scale == 2.0 ** -f["tau"].frac_bits
    assert db.get_message_by_name("STATUS").get_signal_by_name("STATE").choices[2] == "SAFE"
    assert len({m.frame_id & 0xFF for m in db.messages}) == len(db.messages)


def test_generated_header_carries_every_coefficient(paper_design, tmp_path):
    generate(paper_design.doc, tmp_path)
    text = (tmp_path / "pb_design.h").read_text()
    fx = paper_design.fixed
    for i in range(3):
        for j in range(4):
            assert f"#define PB_LQR_G{i}{j}" in text and f"({fx.lqr[i][j]})" in text
    assert f"PB_DESIGN_HASH32 0x{paper_design.hash[:8].upper()}u" in text


def _code(text: str) -> str:
    """C text without its comments."""
    import re

    return re.sub(r"/\*.*?\*/", "", text, flags=re.S)


@pytest.mark.parametrize("name", list(variants.VARIANTS))
def test_the_specialised_step_writes_its_proof_and_drops_its_zero_gains(name):
    d = variants.design(name)
    text = render(d.doc)["pb_ctrl_step_design.c"]
    head, code = text.split("*/", 1)[0], _code(text)
    step = d.doc["fixed_point"]["specialised_step"]
    for q_name, q in step["intermediates"].items():  # one table row per intermediate: name, bound, width
        row = [ln for ln in head.splitlines() if ln.split()[1:2] == [q_name]]
        assert len(row) == 1 and str(q["bound"]) in row[0] and f"int{q['bits']}" in row[0], q_name
    fx = d.fixed
    for i in range(3):
        for j in range(4):
            assert (f"PB_LQR_G{i}{j}" in code) == (fx.lqr[i][j] != 0), (i, j)
    for k in ("pv", "pw", "iv", "iw", "dv", "dw"):
        assert (f"PB_PID_{k.upper()}" in code) == (fx.pid[k] != 0), k
    assert ("PB_PID_D_LIMIT" in code) == step["clamps"]["derivative"]["acts"]
    assert ("word_q(" in code) == (fx.formats["phi"].word_bits < 16)
    assert "S->c" not in code and "->c." not in code  # constants from pb_design.h, not the instance
    assert "void pb_ctrl_step_design_q(pb_ctrl_q_t *S, const int16_t x[PB_STATES], const int16_t omega[PB_WHEELS],\n" \
           "                           int16_t v_ref, int16_t tau[PB_WHEELS])\n{" in text


@pytest.mark.parametrize("cc", ctools.COMPILERS)
def test_the_specialised_step_of_every_variant_compiles_warning_free(cc, tmp_path):
    import shutil

    if shutil.which(cc) is None:
        pytest.skip(f"{cc} is not installed")
    for name in variants.VARIANTS:
        out = tmp_path / name
        generate(variants.design(name).doc, out)
        ctools.compile_c([out / "pb_ctrl_step_design.c"], out / "step.o", cc=cc,
                         include_dirs=(ctools.REPO / "firmware" / "core", out), extra_flags=("-c",))


def test_a_design_without_the_step_plan_or_with_another_one_is_one_clear_line(paper_design, tmp_path):
    doc = json.loads(json.dumps(paper_design.doc))
    del doc["fixed_point"]["specialised_step"]
    with pytest.raises(UserError, match=r"no fixed_point.specialised_step .*rerun `pipebot design`") as err:
        generate(doc, tmp_path)
    assert "\n" not in str(err.value)
    # a plan that is not what this pipebot derives (another version's): a step built from it could be wrong
    doc = json.loads(json.dumps(paper_design.doc))
    doc["fixed_point"]["specialised_step"]["intermediates"]["w1.L"]["bits"] = 32
    with pytest.raises(UserError, match=r"not this pipebot's plan .*rerun `pipebot design`"):
        generate(doc, tmp_path)
    assert not (tmp_path / "pb_ctrl_step_design.c").exists()


@pytest.fixture(scope="module")
def codec_lib(paper_design, tmp_path_factory):
    out = tmp_path_factory.mktemp("codec")
    generate(paper_design.doc, out)
    lib = ctools.compile_c([out / "pb_messages.c"], out / "libcodec.so", include_dirs=(out,),
                           extra_flags=("-shared", "-fPIC"))
    return ctypes.CDLL(str(lib)), cantools.database.load_file(str(out / "pipebot.dbc"))


def _struct_for(msg):
    fields = [(s.name.lower(), ctypes.c_uint32 if s.length == 32 else ctypes.c_int32) for s in msg.signals]
    return type(f"{msg.name}_t", (ctypes.Structure,), {"_fields_": fields})


@pytest.mark.parametrize("name", ["IMU", "WHEELS", "SETPOINT", "SYNC", "TORQUE", "STATUS", "COUNTERS", "REJECTS",
                                  "SEQUENCE"])
def test_c_codec_packs_like_cantools_and_saturates(codec_lib, name):
    lib, db = codec_lib
    msg = db.get_message_by_name(name)
    struct = _struct_for(msg)
    pack = getattr(lib, f"pb_msg_{name.lower()}_pack")
    unpack = getattr(lib, f"pb_msg_{name.lower()}_unpack")
    import random
    rng = random.Random(name)
    for _ in range(300):
        raw = {}
        for s in msg.signals:
            lo, hi = round(s.minimum / s.scale), round(s.maximum / s.scale)
            raw[s.name] = rng.randint(lo, hi)
        m = struct(**{k.lower(): v for k, v in raw.items()})
        buf = (ctypes.c_uint8 * 8)()
        assert pack(buf, ctypes.byref(m)) == 0
        expect = db.encode_message(name, raw, scaling=False, strict=True)
        assert bytes(buf[:msg.length]) == expect
        back = struct()
        assert unpack(ctypes.byref(back), bytes(expect), msg.length) == 0
        assert {s.name: getattr(back, s.name.lower()) for s in msg.signals} == raw
    # saturation instead of wrapping, and the rejections
    for s in msg.signals:
        if s.length == 32:
            continue
        hi = round(s.maximum / s.scale)
        m = struct(**{x.name.lower(): 0 for x in msg.signals})
        setattr(m, s.name.lower(), hi + 1000)
        buf = (ctypes.c_uint8 * 8)()
        assert pack(buf, ctypes.byref(m)) == 1
        assert db.decode_message(name, bytes(buf[:msg.length]), scaling=False, decode_choices=False)[s.name] == hi
        bad = bytearray(db.encode_message(name, {x.name: 0 for x in msg.signals}, scaling=False))
        if hi + 1 < 2 ** s.length:
            raw_bad = (hi + 1) if not s.is_signed or hi + 1 < 2 ** (s.length - 1) else None
            if raw_bad is not None:
                start = s.start // 8
                bad[start:start + s.length // 8] = raw_bad.to_bytes(s.length // 8, "little")
                assert unpack(ctypes.byref(struct()), bytes(bad), msg.length) == -2, s.name
    assert unpack(ctypes.byref(struct()), bytes(8), msg.length - 1) == -1
    assert unpack(ctypes.byref(struct()), bytes(9), msg.length + 1) == -1


def test_generate_cli_refuses_a_missing_or_tampered_design(tmp_path, capsys):
    assert cli.main(["generate", "--design", str(tmp_path / "none.json"), "-o", str(tmp_path / "g")]) == 2
    assert "pipebot design" in capsys.readouterr().err
    assert cli.main(["design", "-o", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "design.json").read_text())
    doc["fixed_point"]["lqr_coefficients"][0][2] += 1
    (tmp_path / "design.json").write_text(json.dumps(doc))
    with pytest.raises(UserError, match="hash does not match"):
        load_design(tmp_path / "design.json")
    assert not (tmp_path / "g").exists()


def test_a_config_path_cannot_end_the_header_comment_and_inject_code(paper_design, tmp_path):
    """Found in issue 9: the design's source (a user's path) is printed inside a C comment."""
    doc = json.loads(json.dumps(paper_design.doc))
    doc["inputs"]["source"] = "/tmp/x*/ int injected = 1; /*y\n.toml"
    header = render(doc)["pb_design.h"]
    src = tmp_path / "probe.c"
    (tmp_path / "pb_design.h").write_text(header)
    src.write_text('#include "pb_design.h"\nint main(void) { return injected; }\n')
    r = subprocess.run(["gcc", "-fsyntax-only", "-I", str(tmp_path), "-I", str(ctools.REPO / "firmware" / "core"),
                        str(src)], capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "injected" in r.stderr  # the text stayed inside the comment
    assert "*/ int injected" not in header
