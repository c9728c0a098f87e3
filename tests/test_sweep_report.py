"""A sweep folder's report.html: written by `pipebot sweep`, again by `pipebot report DIR`; self-contained, safe.

Before: a sweep wrote no report, and `pipebot report <sweep folder>` said "not a pipebot folder" (exit 2).
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

import chromium
from pipebot import cli
from pipebot.hil.sweep import spec_files as specs
from pipebot.hil.sweep.runner import run_sweep

SPEC = """
name = "report"
scenario = "paper-3"
[checks]
use = ["phi stabilized"]
[[checks.add]]
name = "<script>alert(1)</script> phi in 0.9 s"
metric = "phi_settle_s"
compare = "<="
threshold = 0.9
[fixed]
"scenario.duration_s" = 1.5
[[grid]]
key = "scenario.initial.phi_deg"
values = [-50.0, -40.0, 0.0]
[[grid]]
key = "scenario.initial.psi_deg"
values = [-10.0, 10.0]
"""


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sweep")
    run_sweep(specs.parse(SPEC, "probe"), out, workers=1)
    return out


def _copy(sweep_dir: Path, tmp_path: Path) -> Path:
    d = tmp_path / "copy"
    shutil.copytree(sweep_dir, d, symlinks=True)
    return d


def test_the_sweep_writes_its_report_with_the_figures_checks_and_failing_runs(sweep_dir):
    page = (sweep_dir / "report.html").read_text()
    s = json.loads((sweep_dir / "summary.json").read_text())
    assert "<title>pipebot sweep report: 6 runs of paper-3 on batch</title>" in page
    assert page.count("data:image/png;base64,") == len(s["plots"]) == 3  # roa.png and two vs_*.png
    assert "Content-Security-Policy" in page and "<script" not in page  # the check's name is text
    assert "&lt;script&gt;alert(1)&lt;/script&gt; phi in 0.9 s" in page
    assert f"{s['passed']} of 6 runs passed every check" in page
    # phi0 = -50 deg is beyond the design's angle range: the firmware goes to FAULT, the run fails
    assert s["outcomes"]["failed"] == 2 and "pipebot hil --scenario paper-3" in page
    assert "Failing runs" in page and "r0000" in page


def test_pipebot_report_renders_a_sweep_folder(sweep_dir, tmp_path, capsys):
    d = _copy(sweep_dir, tmp_path)
    (d / "report.html").unlink()
    assert cli.main(["report", str(d)]) == 0
    assert capsys.readouterr().out == f"report: {d / 'report.html'}\n"
    assert (d / "report.html").read_text() == (sweep_dir / "report.html").read_text().replace(
        f"<code>{sweep_dir.name}</code>", "<code>copy</code>")


def test_the_report_opens_in_a_browser_fetching_nothing(sweep_dir, tmp_path):
    d = _copy(sweep_dir, tmp_path)
    facts = chromium.assert_renders(d / "report.html", images=3)
    outcomes = chromium.table(facts, "outcome")
    assert [r[0] for r in outcomes["rows"]] == ["stabilized", "saturated", "failed"]
    checks = chromium.table(facts, "check")
    assert [r[0] for r in checks["rows"]] == ["phi stabilized", "<script>alert(1)</script> phi in 0.9 s"]


@pytest.mark.parametrize("target", ["/etc/passwd", "/dev/zero"])
def test_a_figure_that_is_a_link_is_refused_in_one_line(sweep_dir, tmp_path, capsys, target):
    d = _copy(sweep_dir, tmp_path)
    before = (d / "report.html").read_bytes()
    (d / "roa.png").unlink()
    os.symlink(target, d / "roa.png")
    assert cli.main(["report", str(d)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "roa.png: cannot read it: a symbolic link" in err
    assert (d / "report.html").read_bytes() == before  # nothing already written lost


def test_a_summary_that_is_a_link_is_not_a_sweep_folder(sweep_dir, tmp_path, capsys):
    d = _copy(sweep_dir, tmp_path)
    (d / "summary.json").rename(tmp_path / "elsewhere.json")
    os.symlink(tmp_path / "elsewhere.json", d / "summary.json")
    assert cli.main(["report", str(d)]) == 2
    assert "not a pipebot folder" in capsys.readouterr().err


def test_a_sweep_without_plots_or_checks_says_so(tmp_path):
    spec = specs.parse(SPEC.split("[checks]")[0] + SPEC.split("threshold = 0.9\n")[1], "probe")
    run_sweep(spec, tmp_path, workers=1, plots=False)
    page = (tmp_path / "report.html").read_text()
    assert "No checks: the spec&#39;s [checks] chose none" in page and "no checks</span>" in page
    assert "No figures (the sweep ran with --plots none)." in page and "data:image" not in page
