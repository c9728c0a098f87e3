"""report.html: one self-contained page that a reviewer opens, for a run, ``reproduce`` or ``faults`` folder.

The page needs nothing but itself: the CSS is inline, every figure is a ``data:`` URI, and its
Content-Security-Policy forbids any other source, so a report mailed or attached to a CI job shows
the same everywhere and never reaches the network. It is rendered from templates/report.html.j2 with
autoescaping on: a scenario name or an error message is text, never markup.

What it shows is read from the folder's own files, nothing is run again: ``metrics.json`` (a run),
``reproduction.json`` or ``faults.json`` with ``runs/*/metrics.json``, the PNG figures, and the
``design.json`` the firmware was built from (passed in, or found beside the folder by its hash).
"""
from __future__ import annotations

import base64
import importlib.resources
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jinja2

from pipebot.common.errors import UserError
from pipebot.common.fileio import read_regular, write_atomic
from pipebot.common.paths import DEFAULT_DESIGN
from pipebot.hil.contract.checks import FAIL, KNOWN, PASS, XPASS, fails, verdict_counts, verdict_note
from pipebot.hil.results.claims_table import INSTRUCTION_NOTE, has_instructions
from pipebot.hil.results.metrics import record_verdict
from pipebot.hil.results.html_table import Cell, Table

REPORT = "report.html"
SCREENSHOT = "report.png"
MAX_FIGURE_BYTES = 32 << 20
"""The largest PNG embedded (pipebot's are below 1 MiB): a bigger one is left out, saying so."""
MAX_JSON_BYTES = 64 << 20
"""The largest metrics.json, reproduction.json, faults.json or design.json read."""
"""A screenshot of the report (tests keep one beside it); never inlined into the report itself."""
KINDS = {"reproduction.json": "reproduce", "faults.json": "faults", "metrics.json": "run"}
"""The file that makes a folder a pipebot folder, and which kind (looked for in this order)."""
STATES = ("phi", "phidot", "psi", "psidot")  # eq. (14): the order of K's columns


@dataclass
class Section:
    """A heading, lines of text, its tables, figures (caption, data URI), and notes after them."""

    title: str
    tables: list[Table] = field(default_factory=list)
    figures: list[tuple[str, str]] = field(default_factory=list)
    lines: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    folded: bool = False  # shown collapsed (<details>): long, and secondary


def _table(title: str, head: list[str]) -> Table:
    """A table whose plain values are shown by :func:`_text`."""
    return Table(title, head, fmt=_text)


def write_report(folder: Path, design: dict[str, Any] | None = None) -> Path:
    """Render ``folder/report.html`` from the folder's files; returns its path.

    Parameters
    ----------
    folder : Path
        A run folder (``metrics.json``), a ``pipebot reproduce`` folder (``reproduction.json``) or a
        ``pipebot faults`` folder (``faults.json``).
    design : dict, optional
        The design.json document; without it, one is looked for beside the folder (its hash must match).

    Raises
    ------
    UserError
        ``folder`` is missing, is not a pipebot folder, or holds a file that is not valid JSON.
    """
    folder = Path(folder)
    page = render(context(folder, design))
    write_atomic(folder / REPORT, page)
    return folder / REPORT


def kind_of(folder: Path) -> str:
    """``run``, ``reproduce`` or ``faults``; a :class:`UserError` in one line for anything else."""
    if not folder.is_dir():
        raise UserError(f"{folder}: no such folder")
    for name, kind in KINDS.items():
        if (folder / name).is_file():
            return kind
    raise UserError(f"{folder}: not a pipebot folder (no {', '.join(KINDS)})")


def render(ctx: dict[str, Any]) -> str:
    """The page: templates/report.html.j2 with autoescaping on."""
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(importlib.resources.files("pipebot.templates"))),
                             autoescape=True, undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)
    return env.get_template("report.html.j2").render(**ctx)


def context(folder: Path, design: dict[str, Any] | None = None) -> dict[str, Any]:
    """Everything the template shows, read from ``folder``."""
    kind = kind_of(folder)
    name = next(n for n, k in KINDS.items() if k == kind)
    doc = _json(folder / name)
    design = design or find_design(folder, doc.get("design_hash"))
    try:
        if kind == "run":
            title = f"{doc.get('scenario')} over {doc.get('transport')} ({doc.get('mode')})"
            verdict, sections = _run(folder, doc)
        else:
            title = "pipebot reproduce: the paper's claims" if kind == "reproduce" else "pipebot faults"
            verdict, sections = (_reproduce if kind == "reproduce" else _faults)(folder, doc)
            sections += _runs(folder, doc.get("runs"))
        sections.append(_design(design, doc.get("design_hash")))
    except (KeyError, TypeError, AttributeError, ValueError, IndexError) as exc:  # JSON, but not as pipebot writes it
        raise UserError(f"{folder / name}: not as pipebot writes it ({type(exc).__name__}: {exc})") from None
    for s in sections:  # an empty table says nothing (a lockstep run has no timing)
        s.tables = [t for t in s.tables if t.rows]
    return {"title": title, "kind": kind, "folder": folder.resolve().name, "verdict": verdict,
            "design_hash": str(doc.get("design_hash") or "unknown"), "sections": sections}


def find_design(folder: Path, design_hash: str | None) -> dict[str, Any] | None:
    """The design.json beside ``folder`` (itself, its ``build/``, or a parent's) whose hash is ``design_hash``."""
    for d in (folder, folder.parent, folder.parent.parent):  # a run of hil (runs/X/), of reproduce (DIR/runs/X/)
        for path in (d / "design.json", d / "build" / "design.json", d / DEFAULT_DESIGN):
            try:
                doc = json.loads(read_regular(path, MAX_JSON_BYTES))
            except (OSError, ValueError):
                continue
            if isinstance(doc, dict) and (design_hash is None or doc.get("design_hash") == design_hash):
                return doc
    return None


def _json(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(read_regular(path, MAX_JSON_BYTES))  # no link followed, no device read (common/fileio.py)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise UserError(f"{path}: cannot read it as JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise UserError(f"{path}: not a pipebot file (a JSON object expected)")
    return doc


def _text(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)):
        return "..".join(_text(x) for x in v)
    return str(v)


def _mark(passed: bool | None, text: str = "") -> Cell:
    if passed is None:
        return Cell(text or "n/a", "na")
    return Cell(text or ("PASS" if passed else "FAIL"), "pass" if passed else "fail")


_VERDICT_CLASS = {PASS: "pass", FAIL: "fail", KNOWN: "known", XPASS: "fail"}
"""A check verdict's cell colour: a known deviation is neither a pass nor a failure."""


def _verdict_cell(v: str, text: str = "") -> Cell:
    return Cell(text or v, _VERDICT_CLASS.get(v, "na"))


def _seconds(v: Any) -> str:
    """A wall time in seconds, to the millisecond (the clock says no more about a run)."""
    return f"{v:.3f}" if isinstance(v, (int, float)) else _text(v)


def _figures(paths: list[Path]) -> list[tuple[str, str]]:
    shown = []
    for p in paths:
        if p.name == SCREENSHOT:
            continue
        try:  # a regular file only, never through a link (x.png -> /etc/passwd, -> /dev/zero): common/fileio.py
            data = read_regular(p, MAX_FIGURE_BYTES)
        except OSError as exc:
            print(f"pipebot report: {p} not shown ({exc.strerror or exc})", file=sys.stderr)
            continue
        shown.append((str(p.name if len(p.parts) < 2 else Path(p.parent.name) / p.name),
                      "data:image/png;base64," + base64.b64encode(data).decode("ascii")))
    return shown


def _run(folder: Path, m: dict[str, Any]) -> tuple[Cell, list[Section]]:
    judged = not m.get("error") and not m.get("realtime_not_valid")
    checks = _table("Checks", ["check", "claim", "needs", "measured", "result"])
    verdicts = [record_verdict(c) for c in m.get("checks", [])]
    for c, v in zip(m.get("checks", []), verdicts):
        note = verdict_note(v, c.get("known") or "")
        checks.add(c["name"], c["claim"], f"{c['metric']} {c['compare']} {_text(c['threshold'])}",
                   _text(c["measured"]), _verdict_cell(v, f"{v}: {note}" if note else v) if judged else _mark(None))
    ok = judged and not any(fails(v) for v in verdicts)
    verdict = _mark(ok if judged else False,
                    (f"checks: {verdict_counts(verdicts)}" if verdicts else "no checks") if judged else
                    f"not judged: {m.get('error') or m.get('realtime_not_valid')}")
    summary = Section("Run", lines=[f"{m.get('steps')} of {m.get('steps_planned')} steps in "
                                    f"{_seconds(m.get('wall_s'))} s; firmware states "
                                    f"{' -> '.join(m.get('firmware_states_seen') or []) or 'none reported'}"],
                      tables=[checks])
    if m.get("error"):
        summary.lines.append(f"error: {m['error']}")
    figures = Section("Figures", figures=_figures(sorted(folder.glob("*.png"))))
    link = Section("Link budget", lines=list(m.get("link_budget") or ["no link (sil): no budget"]))
    counters = _table("Frame counters", ["group", "counter", "value"])
    for group in ("firmware_counters", "firmware_rejects", "firmware_sequence"):
        for k, v in sorted((m.get(group) or {}).items()):
            counters.add(group.removeprefix("firmware_"), k, v)
    for name, raw in sorted((m.get("firmware_other_messages") or {}).items()):  # a message a newer firmware adds
        for k, v in sorted(raw.items()):
            counters.add(name.lower(), k, v)
    if m.get("foreign_frames") is not None:  # on a shared bus: frames the harness saw that were no answer
        counters.add("harness", "foreign frames", m["foreign_frames"])
    for why, n in sorted((m.get("refused_answers") or {}).items()):  # answers the design refused (contract/answers.py)
        counters.add("harness refused", why, n)
    timing = _table("Timing", ["timing", "value"])
    for k, v in _flat(m.get("timing") or {}):
        timing.add(k, v)
    metrics = _table("Metrics", ["metric", "value"])
    for k, v in sorted((m.get("metrics") or {}).items()):
        metrics.add(k, v)
    firmware = Section("Firmware", tables=[counters, timing])
    if "instructions_per_step" in (m.get("timing") or {}):
        firmware.notes.append(INSTRUCTION_NOTE)
    return verdict, [summary, figures, link, firmware, Section("Metrics", tables=[metrics], folded=True)]


def _flat(d: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out = []
    for k, v in sorted(d.items()):
        out += _flat(v, f"{prefix}{k}.") if isinstance(v, dict) else [(prefix + k, v)]
    return out


def _reproduce(folder: Path, t: dict[str, Any]) -> tuple[Cell, list[Section]]:
    cols = t["columns"]
    claims = _table("Claims", ["claim", "paper", *cols, "verdict"])
    for r in t["rows"]:
        cells = []
        for c in cols:
            v = (r.get("verdicts") or {}).get(c) or _legacy_verdict(r, c)  # None: the column is not judged
            cells.append(_verdict_cell(v, r["measured"].get(c, "")) if v else Cell(r["measured"].get(c, "")))
        v = r["verdict"]
        cls = ("na" if v == "not a claim" else "fail" if r.get("fails", v != "holds") else
               "known" if r.get("known") else "pass")
        claims.add(r["claim"], r["paper"], *cells, Cell(v, cls))
    held = sum(r["verdict"] == "holds" for r in t["rows"])
    known = sum(bool(r.get("known")) and not r.get("fails") for r in t["rows"])
    judged = sum(r["verdict"] != "not a claim" for r in t["rows"])
    lines = [f"{name}: torques {'bit-identical' if same else 'DIFFER'} over {', '.join(cols[1:])}"
             for name, same in t.get("bit_identical", {}).items()]
    lines += [f"{where}: {err}" for where, err in t.get("errors", {}).items()] + list(t.get("notes", []))
    lines += [f"known deviation: {r['claim']} ({r['known']}): reported, it does not fail the exit status"
              for r in t["rows"] if r.get("known") and not r.get("fails")]
    if has_instructions(t):
        lines.append(INSTRUCTION_NOTE)
    failing = t.get("failing", [r["claim"] for r in t["rows"] if r["verdict"] not in ("holds", "not a claim")])
    verdict = _mark(not failing and not t.get("errors"),
                    f"{held} of {judged} claims hold" + (f", {known} known deviation" + "s" * (known > 1)
                                                         if known else ""))
    return verdict, [Section("Claims", tables=[claims], notes=lines),
                     Section("Figures", figures=_figures([p for p in [folder / "fig4.png"] if p.is_file()]))]


def _legacy_verdict(r: dict[str, Any], column: str) -> str | None:
    """A column's verdict from a reproduction.json written before verdicts were (by ``passed``)."""
    p = r["passed"].get(column)
    return None if p is None else (PASS if p else FAIL)


def _faults(folder: Path, t: dict[str, Any]) -> tuple[Cell, list[Section]]:
    ts = t["transports"]
    measured = t.get("measured_columns") or (sorted(t["rows"][0]["measured"]) if t["rows"] else [])
    # two tables, the verdicts and what was measured: as one (14 columns) it was wider than a laptop's page
    table = _table("Verdicts", ["fault", "expected", *ts, "torques"])
    figures = _table(f"Measured ({ts[0] if ts else '-'} run; the others agree where the torques are bit-identical)",
                    ["fault", *measured])
    for r in t["rows"]:
        same = r.get("bit_identical")
        table.add(r["fault"], r["expected"],
                  *(_mark(str(r["verdict"][x]).startswith("ok"), r["verdict"][x]) for x in ts),
                  _mark(None, "-") if same is None else _mark(same, "bit-identical" if same else "DIFFER"))
        figures.add(r["fault"], *(r["measured"].get(c, "") for c in measured))
    lines = [f"{r['fault']} over {x} failed: {f}" for r in t["rows"] for x, fs in r.get("failed", {}).items()
             for f in fs] + [f"{r['fault']} over {x}: {k}" for r in t["rows"] for x, ks in r.get("known", {}).items()
                             for k in ks] + list(t.get("notes", []))
    verdict = _mark(bool(t.get("all_hold")), "every fault verdict holds" if t.get("all_hold") else
                    "a fault verdict does not hold")
    return verdict, [Section("Faults", tables=[table, figures], notes=lines)]


def _runs(folder: Path, names: list[str] | None) -> list[Section]:
    """The table's run folders (``names`` under ``folder/runs``, default all): outcome, frame counters, link
    budget, figures."""
    if names is None:
        names = sorted(p.parent.name for p in (folder / "runs").glob("*/metrics.json"))
    runs = [(n, _json(folder / "runs" / n / "metrics.json")) for n in names
            if (folder / "runs" / n / "metrics.json").is_file()]
    table = _table("Runs", ["run", "steps", "wall [s]", "checks", "error"])
    ins = _table("Instructions per control step (pil, QEMU -icount)", ["run", "core", "min", "median", "max", "steps"])
    groups = ("counters", "rejects", "sequence")
    counters = _table("Frame counters", ["run", *(f"{g} (non-zero)" for g in groups)])
    names_of: dict[str, set[str]] = {g: set() for g in groups}
    budget = _table("Link budget", ["run", "budget"])
    for name, m in runs:
        verdicts = [record_verdict(c) for c in m.get("checks", [])]
        table.add(name, f"{m.get('steps')}/{m.get('steps_planned')}", _seconds(m.get("wall_s")),
                  _mark(not any(fails(v) for v in verdicts) and not m.get("error"), verdict_counts(verdicts)),
                  Cell(m["error"], "fail") if m.get("error") else "")
        # one cell per group, its non-zero counters: a column per counter made the table wider than the page
        cells = []
        for g in groups:
            values = m.get(f"firmware_{g}") or {}
            names_of[g].update(values)
            cells.append(", ".join(f"{k} {v}" for k, v in sorted(values.items()) if v) or "all 0")
        counters.add(name, *cells)
        for line in m.get("link_budget") or []:
            budget.add(name, line)
        if (i := (m.get("timing") or {}).get("instructions_per_step")):
            ins.add(name, i.get("core"), i.get("min"), i.get("median"), i.get("max"), i.get("steps"))
    figures = _figures([p for n, _ in runs if (p := folder / "runs" / n / "fig4.png").is_file()])
    frames = Section("Frame counters and link budget", tables=[counters, budget],
                     notes=[f"{g}: {', '.join(sorted(n))}" for g, n in names_of.items() if n])
    if frames.notes:
        frames.notes.insert(0, "Each cell lists its group's counters that are not zero; the counters of each group:")
    return [Section("Runs", tables=[table]),
            *([Section("Instruction counts", tables=[ins], notes=[INSTRUCTION_NOTE])] if ins.rows else []),
            frames, *([Section("Figures of each run", figures=figures, folded=True)] if figures else [])]


def _design(d: dict[str, Any] | None, want: str | None) -> Section:
    """The design summary: hash, rates, limits, K, the PID coefficients, the sampled loops, the formats."""
    s = Section("Design")
    if d is None:
        s.lines.append(f"design {want or 'unknown'}: its design.json was not found beside this folder "
                       "(`pipebot report DIR --design FILE` names it)")
        return s
    cfg = d.get("inputs", {}).get("config", {})
    facts = _table("Summary", ["what", "value"])
    for k, v in (("design hash", d.get("design_hash")), ("source", d.get("inputs", {}).get("source")),
                 ("generator", d.get("generator")), ("control rate [Hz]", d.get("sampled", {}).get("rate_hz")),
                 ("torque limit [N*m]", cfg.get("control", {}).get("torque_limit_Nm")),
                 ("watchdog [periods]", cfg.get("firmware", {}).get("watchdog_periods")),
                 ("LQR", d.get("lqr", {}).get("method"))):
        facts.add(k, v)
    k_table = _table("LQR gain K (u = -K x)", ["", *STATES])
    for i, row in enumerate(d.get("lqr", {}).get("K", [])):
        k_table.add(f"tau{i + 1}", *row)
    pid = d.get("pid", {})
    pid_table = _table(f"PID ({pid.get('method', '?')}, T_s = {_text(pid.get('ts_s'))} s)", ["coefficient", "value",
                                                                                          "formula"])
    for name, formula in sorted(pid.get("formulas", {}).items()):
        pid_table.add(name, pid.get(name), formula)
    loops = _table("Sampled loops", ["loop", "spectral radius", "lowest stable rate [Hz]"])
    for name in ("stabilizer", "velocity"):
        loop = d.get("sampled", {}).get(name, {})
        loops.add(name, loop.get("spectral_radius"), loop.get("lowest_stable_rate_hz"))
    formats = _table("Fixed-point formats", ["signal", "format", "word bits", "fraction bits", "lsb", "max"])
    for name, f in sorted(d.get("fixed_point", {}).get("formats", {}).items()):
        formats.add(name, f.get("name"), f.get("word_bits"), f.get("frac_bits"), f.get("lsb"), f.get("max"))
    s.tables = [facts, k_table, pid_table, loops, formats]
    return s

