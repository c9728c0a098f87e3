"""pipebot reproduce: the claims table, computed end to end (sil only here; all transports in test_hil_run)."""
from __future__ import annotations

import json

import pytest

from pipebot import cli


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    import contextlib
    import io
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert cli.main(["reproduce", "--transports", "sil", "-o", str(out), "--json"]) == 0
    return json.loads(buf.getvalue()), out


def test_every_claim_has_a_row_with_float_and_firmware_figures(table):
    t, _ = table
    claims = [r["claim"] for r in t["rows"]]
    assert claims[0].startswith("gain matrix K")
    for n in ("paper-1", "paper-2", "paper-3"):
        assert f"{n}: velocity reaches V_d" in claims and f"{n}: phi stabilized" in claims
    assert "paper-3: torques converge within 0.02 s" in claims
    for r in t["rows"]:
        assert set(r["measured"]) == {"float model", "sil"}


def test_verdicts_are_measured_not_typed(table):
    t, _ = table
    rows = {r["claim"]: r for r in t["rows"]}
    assert rows["gain matrix K (Section 5)"]["verdict"] == "holds"
    assert rows["paper-3: initial torque near 12 N*m"]["measured"]["sil"] == "11.06"
    # the finding: wheel 3's torque is not inside the band by 0.02 s
    late = rows["paper-3: torques converge within 0.02 s"]
    assert late["verdict"] == "does not hold" and float(late["measured"]["sil"]) > 0.02
    assert all(r["verdict"] == "holds" for c, r in rows.items() if "stabilized" in c)


def test_report_files(table):
    t, out = table
    md = (out / "reproduction.md").read_text()
    assert "| claim | paper | float model | sil | verdict |" in md and t["design_hash"][:16] in md
    assert (out / "fig4.png").stat().st_size > 20_000
    assert (out / "runs" / "paper-3-sil" / "junit.xml").exists()


def test_unknown_transport_is_one_line(capsys, tmp_path):
    assert cli.main(["reproduce", "--transports", "sil,carrier-pigeon", "-o", str(tmp_path)]) == 2
    assert "carrier-pigeon" in capsys.readouterr().err
