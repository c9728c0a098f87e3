"""A sweep folder's report.html: one self-contained page, as ``pipebot report`` writes for a run or reproduce folder.

``pipebot sweep`` writes it at the end; ``pipebot report DIR`` writes it again from the folder's files
(summary.json, results.csv, the PNGs hil/sweep/figures.py drew), nothing is run again. The page is rendered
from templates/sweep_report.html.j2 with autoescaping on (a run's error or a check's name is text, never
markup), its CSS is inline and every figure a ``data:`` URI, and its Content-Security-Policy forbids any
other source: it shows the same mailed or attached to a CI job, and never reaches the network.

Every file is opened as a regular file of the folder, without following a symbolic link and at most
:data:`MAX_FILE_BYTES` long: a figure that is a link (to /etc/passwd, to /dev/zero) is refused in one line.
"""
from __future__ import annotations

import base64
import csv
import importlib.resources
import io
import json
import re
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jinja2

from pipebot.common.errors import UserError
from pipebot.common.fileio import read_regular, write_atomic
from pipebot.hil.results.html_table import Cell, Table

REPORT = "report.html"
SUMMARY = "summary.json"
TABLE = "results.csv"
MAX_FILE_BYTES = 64 * 2**20
MAX_FAILING_SHOWN = 30
KEY_COLUMNS = ("peak_torque_Nm", "saturation_s", "headroom_bits", "metric.phi_settle_s", "metric.psi_settle_s")
"""The worst cases ``pipebot sweep`` prints, shown first."""
OUTCOMES = ("stabilized", "saturated", "failed")  # hil/sweep/rows.py's, without importing the harness
_FIGURE = re.compile(r"^[A-Za-z0-9_.\[\]-]{1,200}\.png$")


@dataclass
class Section:
    """A heading, its lines, tables, figures (caption, data URI) and notes."""

    title: str
    lines: list[str] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    figures: list[tuple[str, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    folded: bool = False  # shown collapsed (<details>): long, and secondary


def _table(title: str, head: list[str]) -> Table:
    """A table whose plain values are shown by :func:`text`."""
    return Table(title, head, fmt=text)


def read_file(path: Path, max_bytes: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of ``path``, a regular file opened without following a link, at most ``max_bytes``
    (:func:`pipebot.common.fileio.read_regular`).

    Raises
    ------
    UserError
        Missing, a link, not a regular file, or too long (one line).
    """
    try:
        return read_regular(path, max_bytes)
    except OSError as exc:
        raise UserError(f"{path}: cannot read it: {exc.strerror or type(exc).__name__}") from None


def summary_of(folder: Path) -> dict[str, Any] | None:
    """The folder's summary.json when it is a sweep's (``spec``, ``swept``, ``outcomes``), else None."""
    path = Path(folder) / SUMMARY
    try:
        if not stat.S_ISREG(path.lstat().st_mode):
            return None
        doc = json.loads(read_file(path))
    except (OSError, UserError, ValueError):
        return None
    if isinstance(doc, dict) and all(k in doc for k in ("spec", "swept", "outcomes")):
        return doc
    return None


def is_sweep_folder(folder: Path) -> bool:
    """``folder`` holds a ``pipebot sweep``'s summary.json."""
    return Path(folder).is_dir() and summary_of(folder) is not None


def write_sweep_report(folder: Path) -> Path:
    """Render ``folder/report.html`` from the sweep's files; returns its path.

    Raises
    ------
    UserError
        Not a sweep folder, or a file in it that is not as ``pipebot sweep`` writes it (one line).
    """
    folder = Path(folder)
    page = render(context(folder))
    write_atomic(folder / REPORT, page)
    return folder / REPORT


def render(ctx: dict[str, Any]) -> str:
    """The page: templates/sweep_report.html.j2 with autoescaping on."""
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(importlib.resources.files("pipebot.templates"))),
                             autoescape=True, undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)
    return env.get_template("sweep_report.html.j2").render(**ctx)


def context(folder: Path) -> dict[str, Any]:
    """Everything the template shows, read from ``folder``."""
    s = summary_of(folder)
    if s is None:
        raise UserError(f"{folder}: not a sweep folder (no {SUMMARY} as pipebot sweep writes it)")
    try:
        rows = _rows(folder)
        sections = [_overview(s), _checks(s), _figures(folder, s), _worst(s, KEY_COLUMNS), _failing(s, rows),
                    _designs(s), _worst(s)]
        verdict = _verdict(s)
        title = f"pipebot sweep {s['spec']}: {s['runs']} runs of {Path(str(s['scenario'])).name} on {s['engine']}"
    except (KeyError, TypeError, AttributeError, ValueError, IndexError) as exc:
        raise UserError(f"{folder / SUMMARY}: not as pipebot sweep writes it ({type(exc).__name__}: {exc})") from None
    for sec in sections:
        sec.tables = [t for t in sec.tables if t.rows]
    return {"title": title, "folder": folder.resolve().name, "verdict": verdict, "sections": sections}


def text(v: Any) -> str:
    """A value as the page shows it: 4 significant digits, "-" for none."""
    if v is None or v == "":
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, dict):
        return ", ".join(f"{k}={text(x)}" for k, x in v.items())
    return str(v)


def _verdict(s: dict[str, Any]) -> Cell:
    o = s["outcomes"]
    counts = f"{o['stabilized']} stabilized, {o['saturated']} saturated, {o['failed']} failed"
    if s.get("checks"):
        ok = not s["failed_checks"] and not o["failed"]
        return Cell(f"{s['passed']} of {s['runs']} runs passed every check; {counts}", "pass" if ok else "fail")
    return Cell(f"{counts}; no checks", "pass" if not o["failed"] else "fail")


def _overview(s: dict[str, Any]) -> Section:
    sec = Section("Sweep")
    est = s.get("estimate") or {}
    sec.lines += [f"spec {s['spec']}, scenario {s['scenario']}, engine {s['engine']} ({s['workers']})",
                  f"swept: {', '.join(s['swept']) or 'nothing'}",
                  f"{s['runs']} runs, {s['designs_made']} design{'s' * (s['designs_made'] != 1)} made, "
                  f"{s['wall_s']:.1f} s" + (f" (estimated {est['time_s']:.0f} s)" if "time_s" in est else "")
                  + f"; errors {s['errors']}"]
    t = _table("Outcomes", ["outcome", "runs", "share"])
    n = max(1, int(s["runs"]))
    for name in OUTCOMES:  # summary.json's keys are sorted: the page keeps the outcomes' own order
        count = s["outcomes"][name]
        t.add(Cell(name, "fail" if name == "failed" and count else ""), count, f"{count / n:.1%}")
    sec.tables.append(t)
    sec.notes.append("stabilized: both tilt angles settle for good and no torque reached its limit; saturated: "
                     "they settle, a torque reached its limit on the way; failed: they do not settle, or the run "
                     "stopped (docs/sweep.md)")
    return sec


def _checks(s: dict[str, Any]) -> Section:
    sec = Section("Checks")
    if not s.get("checks"):
        sec.lines.append("No checks: the spec's [checks] chose none, so no run is judged by one; the outcome above "
                         "is the verdict. [checks] use = [...] in the spec names the scenario's checks to judge.")
        return sec
    t = _table("Pass rate per check", ["check", "runs passed", "pass rate"])
    n = int(s["runs"])
    for name in s["checks"]:  # in the spec's order
        rate = s["pass_rate_per_check"][name]
        t.add(name, round(rate * n), Cell(f"{rate:.1%}", "pass" if rate == 1 else "fail"))
    sec.lines.append(f"{s['passed']} of {n} runs passed every check ({s['pass_rate']:.1%}); "
                     f"{s['failed_checks']} failed one or more")
    sec.tables.append(t)
    return sec


def _figures(folder: Path, s: dict[str, Any]) -> Section:
    sec = Section("Figures")
    for name in sorted({Path(str(p)).name for p in (s.get("plots") or {}).values()}, key=_figure_order):
        if not _FIGURE.match(name):
            continue  # only a PNG of the folder itself, by a plain name
        data = read_file(folder / name)
        sec.figures.append((name, "data:image/png;base64," + base64.b64encode(data).decode("ascii")))
    if not sec.figures:
        sec.lines.append("No figures (the sweep ran with --plots none).")
    return sec


def _figure_order(name: str) -> tuple[int, str]:
    return (0 if name in ("roa.png", "map.png") else 1, name)


def _worst(s: dict[str, Any], columns: tuple[str, ...] = ()) -> Section:
    """The worst run of ``columns`` (the summary's lines), or of every column, folded."""
    sec = Section("Worst cases" if columns else "Every column's worst run", folded=not columns)
    t = _table("The least headroom, the largest magnitude of the others" if columns else f"{len(s['worst'])} columns",
              ["column", "value", "run", "its swept values", "runs without a value"])
    for col in columns or list(s["worst"]):  # the summary's lines in their order, or every column
        w = s["worst"].get(col, {})
        if "value" in w:
            t.add(col, w["value"], w["run_id"], text(w["values"]), w["runs_without_value"])
    sec.tables.append(t)
    return sec


def _rows(folder: Path) -> list[dict[str, str]]:
    path = folder / TABLE
    if not path.exists() and not path.is_symlink():
        return []
    return list(csv.DictReader(io.StringIO(read_file(path).decode("utf-8"))))


def _failing(s: dict[str, Any], rows: list[dict[str, str]]) -> Section:
    sec = Section("Failing runs")
    swept = list(s["swept"])
    failing = [r for r in rows if r.get("outcome") == "failed" or r.get("passed") == "False"]
    if not failing:
        sec.lines.append("None: no run failed" + (" or failed a check." if s.get("checks") else "."))
        return sec
    t = _table(f"The first {min(len(failing), MAX_FAILING_SHOWN)} of {len(failing)}",
              ["run", *swept, "outcome", "checks not held", "error"])
    for r in failing[:MAX_FAILING_SHOWN]:
        bad = [k[len("check."):] for k, v in r.items() if k.startswith("check.") and v == "False"]
        t.add(r["run_id"], *[_number(r.get(k)) for k in swept],
              Cell(r["outcome"], "fail" if r["outcome"] == "failed" else ""), ", ".join(bad) or "-",
              r.get("error") or "-")
    sec.tables.append(t)
    if len(failing) > MAX_FAILING_SHOWN:
        sec.notes.append(f"{len(failing) - MAX_FAILING_SHOWN} more in {TABLE}")
    # one command here (a row's is long: every --set of its values); each row's is results.csv's rerun column
    sec.notes.append(f"{failing[0]['run_id']} alone: {failing[0].get('rerun', '')}")
    sec.notes.append(f"every run's command that runs it alone is the rerun column of {TABLE}")
    return sec


def _number(v: str | None) -> str:
    try:
        return text(float(v)) if v not in (None, "") else "-"
    except ValueError:
        return v or "-"


def _designs(s: dict[str, Any]) -> Section:
    sec = Section("Designs")
    t = _table(f"{len(s['designs'])} design{'s' * (len(s['designs']) != 1)}", ["design", "config values", "design.json"])
    for h, d in s["designs"].items():
        t.add(h, text(d.get("config")) if d.get("config") else "the spec's config", Cell(d["design_json"], "code"))
    sec.tables.append(t)
    return sec
