"""report.html opened in headless Chromium: it renders, every image decodes, nothing errs, nothing is fetched.

``pipebot faults`` and ``pipebot hil`` write it at the end of their runs (``reproduce``'s is checked in
test_reproduce.py, on the folders that its tests make anyway); ``pipebot report DIR`` writes it again
for any of those folders. Each page opened keeps its screenshot, report.png, beside it (tests/chromium.py).
"""
from __future__ import annotations

import contextlib
import io
import json
import shutil
from pathlib import Path

import pytest

import markdown_tables
from chromium import SCREENSHOT, assert_renders, open_page, table
from pipebot.hil.results.html_report import REPORT, write_report
from pipebot import cli


def quiet(*argv: str) -> tuple[int, str, str]:
    """``pipebot ARGV`` in this process: exit status, standard output, standard error."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(list(argv))
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def faults_dir(tmp_path_factory) -> Path:
    """``pipebot faults --transports sil --scenarios imu-loss``: its folder (and the build the hil run reuses)."""
    out = tmp_path_factory.mktemp("report-faults")
    code, _, err = quiet("faults", "--transports", "sil", "--scenarios", "imu-loss", "-o", str(out), "--json")
    assert code == 0, err
    return out


@pytest.fixture(scope="module")
def hil_run(faults_dir, tmp_path_factory) -> Path:
    """``pipebot hil --scenario paper-3`` over sil with its figure: report.html comes from the figure process."""
    run = tmp_path_factory.mktemp("report-hil") / "run"
    code, out, err = quiet("hil", "--scenario", "paper-3", "--transport", "sil", "-o", str(run),
                           "--design", str(faults_dir / "build" / "design.json"),
                           "--build-dir", str(faults_dir / "build"))
    # 0: paper-3's "torques converge within 0.02 s" does not hold, a known deviation (docs/errata.md E9)
    assert code == 0 and err == "", err
    assert f"results in {run}/ (report.html)" in out
    return run


def test_faults_writes_a_report_with_its_verdicts_and_runs(faults_dir):
    t = json.loads((faults_dir / "faults.json").read_text())
    facts = assert_renders(faults_dir / REPORT, images=0)  # fault runs draw no figure
    faults = table(facts, "fault")  # the verdicts, then what was measured (one table was wider than the page)
    assert faults["head"] == ["fault", "expected", "sil", "torques"]
    assert [r[0] for r in faults["rows"]] == ["imu-loss"]
    assert faults["rows"][0][-2:] == ["ok", "-"]  # one transport: no pair to compare torques
    measured = next(x for x in facts["tables"] if x["head"][:2] == ["fault", "periods to safe"])
    assert measured["head"] == ["fault", *t["measured_columns"]] and measured["rows"][0][0] == "imu-loss"
    assert [r[0] for r in table(facts, "run")["rows"]] == t["runs"] == ["imu-loss-sil"]
    assert ["design hash", t["design_hash"]] in table(facts, "what")["rows"]


def test_faults_md_parses_as_one_table_with_every_cell_in_its_column(faults_dir):
    t = json.loads((faults_dir / "faults.json").read_text())
    (md,) = markdown_tables.tables((faults_dir / "faults.md").read_text())
    head, body = md[0], md[1:]
    assert head == ["fault", "expected", *t["measured_columns"], *t["transports"], "torques"]
    assert all(len(row) == len(head) for row in body)
    assert [(row[0], row[-2], row[-1]) for row in body] == [("imu-loss", "ok", "-")]
    assert body[0][1] == t["rows"][0]["expected"]


def test_hil_writes_a_report_with_checks_counters_budget_figure_and_design(hil_run):
    m = json.loads((hil_run / "metrics.json").read_text())
    facts = assert_renders(hil_run / REPORT, images=1)
    assert facts["images"][0]["width"] > 1000  # fig4.png itself, not a thumbnail
    checks = table(facts, "check")
    assert [r[0] for r in checks["rows"]] == [c["name"] for c in m["checks"]]
    assert [r[-1].split(":")[0] for r in checks["rows"]] == [c["verdict"] for c in m["checks"]]
    assert "KNOWN: known deviation: docs/errata.md E9" in [r[-1] for r in checks["rows"]][4]
    assert ["counters", "RX_OK", str(m["firmware_counters"]["RX_OK"])] in table(facts, "group")["rows"]
    design = table(facts, "what")["rows"]
    assert ["design hash", m["design_hash"]] in design and ["control rate [Hz]", "1000"] in design
    k = table(facts, "")  # K: one row per wheel, one column per state
    assert k["head"] == ["", "phi", "phidot", "psi", "psidot"] and len(k["rows"]) == 3
    assert m["design_hash"][:16] in facts["title"] and "paper-3 over sil" in facts["title"]


def test_report_rewrites_a_folder_and_finds_its_design_beside_it_by_hash(faults_dir, hil_run, tmp_path):
    # a run of `faults`: its design is in ../../build/design.json
    run = faults_dir / "runs" / "imu-loss-sil"
    code, out, err = quiet("report", str(run))
    assert (code, err) == (0, "") and out == f"report: {run / REPORT}\n"
    page = (run / REPORT).read_text()
    assert json.loads((faults_dir / "build" / "design.json").read_text())["design_hash"] in page
    assert "design.json was not found" not in page
    # a hil run elsewhere: not found, and the page says how to name it; then named
    copy = tmp_path / "run"
    shutil.copytree(hil_run, copy)
    shutil.copy(copy / "fig4.png", copy / SCREENSHOT)  # as a screenshot kept beside an earlier report
    assert quiet("report", str(copy))[0] == 0
    assert "design.json was not found beside this folder" in (copy / REPORT).read_text()
    assert quiet("report", str(copy), "--design", str(faults_dir / "build" / "design.json"))[0] == 0
    assert "design.json was not found" not in (copy / REPORT).read_text()
    # the screenshot kept beside the report is never inlined into the next one
    assert (copy / REPORT).read_text().count("<img") == 1


def test_the_browser_check_catches_a_broken_image_a_fetch_and_an_error(tmp_path):
    """The checks above can fail: an image that does not decode, a request off the page, a console error."""
    page = tmp_path / "bad.html"
    page.write_text('<!DOCTYPE html><html><head><title>bad</title></head><body><table><tbody><tr><td>x</td></tr>'
                    '</tbody></table><img src="data:image/png;base64,AAAA"><img src="http://127.0.0.1:9/x.png">'
                    '<script>console.error("planted")</script></body></html>')
    facts = open_page(page)
    assert [i["width"] for i in facts["images"]] == [0, 0]
    assert "http://127.0.0.1:9/x.png" in facts["requests"]
    assert any("planted" in e for e in facts["errors"])


def test_names_and_errors_are_text_not_markup(hil_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(hil_run, run)
    m = json.loads((run / "metrics.json").read_text())
    m["scenario"] = '<img src="x" onerror="alert(1)">'
    m["error"] = "<b>the link broke</b> | & more"
    (run / "metrics.json").write_text(json.dumps(m))
    page = write_report(run).read_text()
    assert page.count("<img") == 1  # the figure only
    assert "&lt;img src=&#34;x&#34; onerror=&#34;alert(1)&#34;&gt;" in page and "&lt;b&gt;the link broke" in page


@pytest.mark.parametrize("setup, says", [
    (lambda d: None, "no such folder"),
    (lambda d: d.mkdir(), "not a pipebot folder"),
    (lambda d: (d.mkdir(), (d / "metrics.json").write_text("{")), "cannot read it as JSON"),
    (lambda d: (d.mkdir(), (d / "reproduction.json").write_text("[1]")), "a JSON object expected"),
    (lambda d: (d.mkdir(), (d / "metrics.json").write_text('{"checks": [1]}')), "not as pipebot writes it"),
    (lambda d: (d.mkdir(), (d / "faults.json").write_text('{"rows": 3}')), "not as pipebot writes it"),
])
def test_a_bad_folder_is_one_line_and_exit_2(tmp_path, setup, says):
    folder = tmp_path / "dir"
    setup(folder)
    code, out, err = quiet("report", str(folder))
    assert code == 2 and out == "" and says in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
