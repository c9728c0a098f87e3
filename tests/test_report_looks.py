"""How the results look to a reviewer (issue 17, §3 "The report", "The faults terminal table", the pil minimum).

report.html: no heading said twice ("Claims / Claims"), the instruction table once with what is exact in
its counts, wall times to the millisecond, every table inside its box at a laptop's width (the frame
counters ran off the right); fig4.png: no legend over a trace or a check's band (the 0.3 m/s of
iteration 2, the 10.8-13.2 N*m band), an inset whose ticks can be read; ``pipebot faults``: a terminal
table within 100 columns. Real folders: ``pipebot reproduce`` (sil, and pil where QEMU is) and ``pipebot
faults`` run once for the module.
"""
from __future__ import annotations

import collections
import html
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

import chromium
from pipebot.hil.results.claims_table import INSTRUCTION_NOTE
from pipebot.hil.results.html_report import REPORT
from pipebot.hil.runners.fault_runs import TERMINAL_WIDTH, table_lines as fault_lines
from pipebot.pytest_plugin.firmware import pil_missing

CLI = [sys.executable, "-m", "pipebot.cli"]
TIMEOUT_S = 900
LAPTOP_PX = 1024
"""The page width every table must fit (its box scrolls beyond: nothing may need to)."""


def pipebot(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=TIMEOUT_S)


@pytest.fixture(scope="module")
def repro(tmp_path_factory) -> tuple[Path, str, bool]:
    """``pipebot reproduce`` over sil (and pil, where QEMU and the ARM toolchain are): folder, stdout, pil?"""
    out = tmp_path_factory.mktemp("looks") / "repro"
    pil = not pil_missing()
    r = pipebot("reproduce", "--transports", "sil,pil" if pil else "sil", "-o", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    run = out / "runs" / "paper-3-sil"  # a run folder's own page too
    assert pipebot("report", str(run)).returncode == 0
    return out, r.stdout, pil


@pytest.fixture(scope="module")
def faults(tmp_path_factory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("looks") / "faults"
    r = pipebot("faults", "--transports", "sil,serial", "--scenarios", "serial-ber-1e-3,payload-error,imu-loss",
                "-o", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    return out, r.stdout


def pages(repro, faults) -> list[Path]:
    return [repro[0] / REPORT, repro[0] / "runs" / "paper-3-sil" / REPORT, faults[0] / REPORT]


def headings(page: Path) -> list[str]:
    return [html.unescape(re.sub(r"<[^>]+>", "", h)).strip()
            for h in re.findall(r"<h[1-3][^>]*>(.*?)</h[1-3]>", page.read_text(), re.S)]


def test_no_heading_is_said_twice_on_any_page(repro, faults):
    for page in pages(repro, faults):
        hs = headings(page)
        twice = [h for h, n in collections.Counter(hs).items() if n > 1]
        assert hs and twice == [], (page, hs)  # before: "Claims / Claims", "Runs / Runs", "Metrics / Metrics"


def test_the_instruction_table_is_there_once_with_what_is_exact(repro):
    out, stdout, pil = repro
    if not pil:
        pytest.skip(pil_missing())
    page = html.unescape((out / REPORT).read_text())
    assert page.count("Instructions per control step (pil, QEMU -icount)") == 1  # twice before
    assert page.count(INSTRUCTION_NOTE) == 2  # under the claims table and under the instruction table
    assert "the minimum may read 225 or 226" in INSTRUCTION_NOTE and "exact within its run" in INSTRUCTION_NOTE
    assert INSTRUCTION_NOTE in (out / "reproduction.md").read_text()
    assert "Instruction counts (pil, QEMU -icount): each step's count is exact" in stdout


def test_wall_times_are_to_the_millisecond(repro):
    out, _, _ = repro
    facts = chromium.open_page(out / REPORT)
    runs = chromium.table(facts, "run")
    assert runs["head"][:3] == ["run", "steps", "wall [s]"]
    assert runs["rows"] and all(re.fullmatch(r"\d+\.\d{3}", r[2]) for r in runs["rows"]), runs["rows"]
    run_page = (out / "runs" / "paper-3-sil" / REPORT).read_text()
    assert re.search(r"2000 of 2000 steps in \d+\.\d{3} s;", run_page)


# each scrolling box: how wide its table is, and how wide the box (a table cut off on the right is wider)
BOXES = """JSON.stringify([...document.querySelectorAll('div.scroll')].map(d => ({
  head: d.querySelector('th') ? d.querySelector('th').textContent : '', table: d.scrollWidth, box: d.clientWidth})))"""


def boxes(page: Path, width: int) -> list[dict]:
    chromium.require_chromium()
    b = chromium.Browser(time.monotonic() + chromium.PAGE_TIMEOUT_S)
    try:
        target = b.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        sid = b.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        b.send("Page.enable", session=sid)
        b.send("Emulation.setDeviceMetricsOverride", {"width": width, "height": 900, "deviceScaleFactor": 1,
                                                      "mobile": False}, session=sid)
        b.send("Page.navigate", {"url": page.resolve().as_uri()}, session=sid)
        b.wait_for("Page.loadEventFired")
        value = b.send("Runtime.evaluate", {"expression": BOXES, "returnByValue": True}, session=sid)
        return json.loads(value["result"]["value"])
    finally:
        b.close()


def test_every_table_fits_its_box_at_a_laptops_width(repro, faults):
    for page in pages(repro, faults):
        found = boxes(page, LAPTOP_PX)
        assert found and all(x["box"] > 0 for x in found)
        wider = [x for x in found if x["table"] > x["box"]]
        assert wider == [], (page, wider)  # before: the frame counters, a column per counter, ran off the right


@pytest.fixture(scope="module")
def figure(repro):
    """The summary figure as ``pipebot reproduce`` draws it (paper-1..3 over sil and the float model), drawn."""
    from pipebot.hil.results.plots import figure4
    from pipebot.hil.runners.reproduce import summary_checks
    from pipebot.hil.runners.run_folders import run_arrays

    runs = repro[0] / "runs"
    series = [(f"iteration {n[-1]} (sil)", run_arrays(runs / f"{n}-sil")) for n in ("paper-1", "paper-2", "paper-3")]
    fig = figure4(series, series[2][1], "looks", summary_checks())
    fig.canvas.draw()
    return fig


def _inside(box, points) -> list:
    return [p for p in points if box.x0 < p[0] < box.x1 and box.y0 < p[1] < box.y1]


def test_no_legend_covers_a_trace_or_a_band(figure):
    from matplotlib.patches import Rectangle, Polygon

    renderer = figure.canvas.get_renderer()
    legends = [ax.get_legend() for ax in figure.axes if ax.get_legend() is not None]
    assert len(legends) == 4  # one per panel
    boxes = [leg.get_window_extent(renderer) for leg in legends]
    every_axes = [*figure.axes, *(c for ax in figure.axes for c in ax.child_axes)]
    a, d = figure.axes[0], figure.axes[3]
    (v03,) = [ln for ln in a.lines if ln.get_label() == "iteration 2 (sil)"]  # the 0.3 m/s trace
    (band,) = [p for p in d.patches if "initial torque" in p.get_label()]      # the 10.8-13.2 N*m band
    assert abs(v03.get_ydata()[-1] - 0.3) < 1e-3 and isinstance(band, (Rectangle, Polygon))
    for box in boxes:
        # the named ones first (the issue's), then every line and band of every panel and of the inset
        assert _inside(box, a.transData.transform(list(zip(v03.get_xdata(), v03.get_ydata())))) == []
        assert not box.overlaps(band.get_window_extent(renderer))
        for ax in every_axes:
            clip = ax.get_window_extent(renderer)
            for line in ax.lines:
                pts = [p for p in ax.transData.transform(list(zip(line.get_xdata(), line.get_ydata())))
                       if clip.x0 <= p[0] <= clip.x1 and clip.y0 <= p[1] <= clip.y1]  # drawn: inside its axes
                assert _inside(box, pts) == [], line.get_label()
            for patch in ax.patches:
                ext = patch.get_window_extent(renderer)
                assert not box.overlaps(ext) or not clip.overlaps(ext), patch.get_label()
        for other in boxes:  # nor one legend another
            assert other is box or not box.overlaps(other)


def test_the_insets_ticks_can_be_read(figure):
    renderer = figure.canvas.get_renderer()
    d = figure.axes[3]
    (inset,) = d.child_axes
    for axis in (inset.xaxis, inset.yaxis):
        labels = [t for t in axis.get_ticklabels() if t.get_visible() and t.get_text()
                  and inset.get_window_extent(renderer).expanded(1.2, 1.2).overlaps(t.get_window_extent(renderer))]
        assert 3 <= len(labels) <= 6, [t.get_text() for t in labels]
        assert all(t.get_fontsize() >= 8 for t in labels)  # 6 pt before
        extents = [t.get_window_extent(renderer) for t in labels]
        assert not any(e.overlaps(f) for i, e in enumerate(extents) for f in extents[i + 1:])
    # the inset's time labels sit above panel (d)'s torques, not on them (they lie on zero there)
    for t in inset.xaxis.get_ticklabels():
        if t.get_visible() and t.get_text():
            box = t.get_window_extent(renderer)
            for line in d.lines[:3]:
                assert _inside(box, d.transData.transform(list(zip(line.get_xdata(), line.get_ydata())))) == []


def test_the_faults_table_fits_100_columns(faults):
    out, stdout = faults
    lines = stdout.splitlines()
    head = next(i for i, ln in enumerate(lines) if ln.startswith("fault "))
    shown = [ln for ln in lines[head:] if not ln.startswith("report: ")]  # the last names the folder, however long
    assert max(map(len, shown)) <= TERMINAL_WIDTH == 100  # about 260 before
    assert any(ln.startswith("safe after: periods from the fault's start to SAFE") for ln in lines)
    # every column is still in faults.md
    table = json.loads((out / "faults.json").read_text())
    md = (out / "faults.md").read_text()
    assert "| fault | expected | periods to safe | periods to zero torque |" in md
    # the widest a table can get: five transports, every one failing, the longest cells: it wraps, within 100
    worst = dict(table, transports=["sil", "serial", "can", "pil", "socketcan"], rows=[
        dict(r, verdict={t: "NO (model)" for t in ("sil", "serial", "can", "pil", "socketcan")},
             measured=dict(r["measured"], rejected="BAD_FRAME 12345, OUT_OF_RANGE 678, deframer model, both ways 9999"))
        for r in table["rows"]])
    wrapped = fault_lines(worst)
    assert max(map(len, wrapped)) <= TERMINAL_WIDTH and len(wrapped) > len(table["rows"]) + 2
