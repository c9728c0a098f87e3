"""The DBC says how to read STATUS.DESIGN_HASH: hex, the first 8 hex digits of the design hash.

Issue 17 §3. Before: cantools showed DESIGN_HASH as the decimal 1586843611 and nothing in the DBC said that it
is 5e954fdb, the hash written in hex everywhere else (design.json, pb_design.h, `pipebot design`). Now its
signal comment says so, with this design's own digits and the decimal a reader sees; checked with the real
``python -m cantools dump --with-comments`` and against a STATUS the compiled firmware sends.
"""
from __future__ import annotations

import subprocess
import sys

import cantools
import pytest

from pipebot.designer.codegen import generate
from pipebot.designer.firmware_build import build_firmware
from pipebot.hil.links.sil_library import SilApp, load_library
from pipebot.hil.links.wire_codec import Wire


@pytest.fixture(scope="module")
def dbc(paper_design, tmp_path_factory):
    out = tmp_path_factory.mktemp("gen")
    generate(paper_design.doc, out)
    return out / "pipebot.dbc"


def test_cantools_dump_says_the_design_hash_is_hex_with_this_designs_digits(paper_design, dbc):
    hash8 = paper_design.doc["design_hash"][:8]
    proc = subprocess.run([sys.executable, "-m", "cantools", "dump", "--with-comments", "-m", "STATUS", str(dbc)],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    text = " ".join(proc.stdout.split())  # cantools wraps the comment over lines and colours it
    text = text.replace("\x1b[94m", "").replace("\x1b[0m", "")
    assert "DESIGN_HASH first 32 bits of the design hash" in text, text
    assert f"hex: the first 8 hex digits of the design hash, e.g. {hash8}" in text, text
    assert f"a decimal reader shows {int(hash8, 16)}" in text, text


def test_the_comment_is_how_to_read_what_the_firmware_sends(paper_design, tmp_path):
    """The compiled firmware's STATUS, decoded by cantools from the DBC: a number that, read as the comment
    says (%08x), is the design hash's first 8 hex digits."""
    art = build_firmware(paper_design.doc, tmp_path / "build", "gcc")
    wire = Wire(art.generated / "pipebot.dbc")
    app = SilApp(load_library(art.sil_library))
    ((can_id, data),) = app.on_message(*wire.encode("SETPOINT", {"V_REF": 0, "MODE": 0}))
    db = cantools.database.load_file(str(art.generated / "pipebot.dbc"))
    status = db.decode_message(can_id, data)
    value = status["DESIGN_HASH"]
    assert isinstance(value, int)  # still a plain integer for every reader (no value table turns it to text)
    assert f"{value:08x}" == paper_design.doc["design_hash"][:8]
    comment = db.get_message_by_name("STATUS").get_signal_by_name("DESIGN_HASH").comment
    assert f"e.g. {value:08x}" in comment and f"shows {value}:" in comment, comment
