"""What ``pipebot compare`` writes: the table (compare.md, and the terminal), compare.json and the figure.

One run pair is shown whole: every signal, metric, check and the frames. Many pairs (a reproduce, faults or
sweep folder) are shown as one line each, then the rows that differ of each pair that differs (at most
:data:`MAX_DETAILED` pairs: compare.json has every row of every pair).
"""
from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any, Sequence

from pipebot.hil.results.compare_runs import Comparison, Pair
from pipebot.hil.results.markdown_table import md_row
from pipebot.hil.results.run_folder import safe_slug
from pipebot.common.fileio import write_atomic

MAX_DETAILED = 50
"""Pairs whose differing rows the table lists; the others are counted (compare.json has them all)."""
MAX_FIGURES = 12
"""Figures drawn at most (one per pair with differing signals)."""
MAX_PANELS = 6
"""Signals drawn at most in one figure: those that differ most (relative to their tolerance) first."""


def _g(v: Any) -> str:
    if v is None:
        return "none"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return "inf" if math.isinf(v) else f"{v:.6g}"
    return str(v)


def _mark(ok: bool) -> str:
    return "ok" if ok else "DIFFERS"


def _table(head: Sequence[str], rows: list[Sequence[Any]]) -> list[str]:
    if not rows:
        return []
    return [md_row(head), md_row(["---"] * len(head)), *(md_row(r) for r in rows), ""]


def pair_lines(p: Pair, only_differing: bool = False) -> list[str]:
    """The tables of one pair (its rows that differ only, with ``only_differing``)."""
    if p.only_in:
        return [f"only in {p.only_in.upper()}: {p.a or p.b}", ""]

    def keep(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return [r for r in rows if not (only_differing and r.get("ok", True))]

    lines = _table(("", "A", "B", ""), [(r["name"], _g(r["a"]), _g(r["b"]), _mark(r["ok"]) if not r["ok"] else "")
                                        for r in keep(p.info)])
    sig = []
    for r in keep(p.signals):
        length = "" if r["length_a"] == r["length_b"] else f" (A {r['length_a']}, B {r['length_b']} samples)"
        sig.append((r["signal"], _g(r.get("max_abs")), _g(r.get("max_abs_t_s")), _g(r.get("max_rel")),
                    _g(r.get("max_rel_t_s")), r["tolerance"], f"{r['beyond']} of {r['samples']}{length}",
                    _g(r["first_beyond_t_s"]), _mark(r["ok"])))
    lines += _table(("signal", "max abs diff", "at t (s)", "max rel diff", "at t (s)", "tolerance", "samples beyond",
                     "first beyond (s)", ""), sig)
    lines += _table(("metric", "A", "B", "A - B", "tolerance", ""),
                    [(r["name"], _g(r["a"]), _g(r["b"]), _g(r["diff"]), r["tolerance"],
                      _mark(r["ok"]) + (f" (only in {r['only_in'].upper()})" if r.get("only_in") else ""))
                     for r in keep(p.metrics)])
    lines += _table(("check", "A", "B", "A measured", "B measured", ""),
                    [(r["name"], r["a"], r["b"], _g(r["measured_a"]), _g(r["measured_b"]), _mark(r["ok"]))
                     for r in keep(p.checks)])
    f = p.frames
    if f is not None and not (only_differing and f["ok"]):
        if f["frames_a"] is None:
            lines += [f"frames: {f['note']}: {_mark(f['ok'])}", ""]
        else:
            first = ("none" if f["first_index"] is None else
                     f"#{f['first_index']}: A {f['first_a'] or 'none'}; B {f['first_b'] or 'none'}")
            lines += _table(("frames (can.log)", "A", "B", "differing", "first differing frame", ""),
                            [("frames", f["frames_a"], f["frames_b"], f["differing"], first, _mark(f["ok"]))])
    return lines


def _count(rows: list[dict[str, Any]]) -> int:
    return sum(1 for r in rows if not r.get("ok", True))


def lines(c: Comparison) -> list[str]:
    """The whole table as Markdown lines: the verdict, the folders, the tolerances, the pairs."""
    verdict = "within tolerance" if c.ok else f"beyond tolerance: {c.differences} difference(s)"
    out = [f"# pipebot compare: {verdict}", "",
           f"- A: {c.a}", f"- B (baseline): {c.b}", f"- kind: {c.kind}", f"- tolerances: {c.tolerances.source}",
           "- a sample passes when |a - b| <= max(abs, rel * |b|)", ""]
    if not c.ok:
        out[-1:-1] = [f"- differing: {_what_differs(c)}"]
    out += [f"note: {n}" for n in c.notes] + ([""] if c.notes else [])
    if c.kind == "run":
        return out + pair_lines(c.pairs[0])
    sweep = c.kind == "sweep"  # a sweep's rows hold numbers and verdicts, no trajectory, no frames
    head = ("grid point", "info", "metrics beyond", "checks differing", "") if sweep else \
        ("run", "info", "signals beyond", "metrics beyond", "checks differing", "frames differing", "")
    rows = []
    for p in c.pairs:
        if p.only_in:
            rows.append((p.name, f"only in {p.only_in.upper()}", *[""] * (len(head) - 3), _mark(False)))
            continue
        frames = "" if p.frames is None else _g(p.frames.get("differing"))
        counts = (_count(p.metrics), _count(p.checks)) if sweep else \
            (_count(p.signals), _count(p.metrics), _count(p.checks), frames)
        rows.append((p.name, _count(p.info), *counts, _mark(not p.differences)))
    out += _table(head, rows)
    differing = [p for p in c.pairs if p.differences and not p.only_in]
    for p in differing[:MAX_DETAILED]:
        out += [f"## {p.name}: what differs", ""] + pair_lines(p, only_differing=True)
    if len(differing) > MAX_DETAILED:
        out += [f"... and {len(differing) - MAX_DETAILED} more pairs that differ (every row is in compare.json)", ""]
    return out


def _names(rows: list[dict[str, Any]], key: str = "name", limit: int = 8) -> list[str]:
    bad = [str(r.get(key)) for r in rows if not r.get("ok", True)]
    return bad[:limit] + ([f"... {len(bad) - limit} more"] if len(bad) > limit else [])


def _what_differs(c: Comparison) -> str:
    """One line: the signals, metrics, checks that differ (of a single pair), or the pairs that do."""
    if c.kind != "run":
        bad = [p.name + (f" (only in {p.only_in.upper()})" if p.only_in else "") for p in c.pairs if p.differences]
        return f"{len(bad)} of {len(c.pairs)}: " + "; ".join(bad[:8]) + (f"; ... {len(bad) - 8} more" if len(bad) > 8
                                                                           else "")
    p = c.pairs[0]
    parts = [(what, _names(rows, key)) for what, rows, key in (
        ("run", p.info, "name"), ("signals", p.signals, "signal"), ("metrics", p.metrics, "name"),
        ("checks", p.checks, "name"))]
    if p.frames is not None and not p.frames["ok"]:
        parts.append(("frames", [f"{_g(p.frames['differing'])} differ"]))
    return "; ".join(f"{what} {', '.join(names)}" for what, names in parts if names)


def text(c: Comparison) -> str:
    """The table as one string (what the terminal shows, and compare.md)."""
    return "\n".join(lines(c)).rstrip() + "\n"


def _clean(v: Any) -> Any:
    """JSON without NaN or infinity (compare.json is read by strict parsers): those as their names."""
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


def _write(path: Path, data: bytes) -> Path:
    """``data`` into ``path`` whole, never through a link planted in the output folder (common/fileio.py)."""
    write_atomic(path, data)
    return path


def write(c: Comparison, out: Path) -> list[Path]:
    """compare.json, compare.md and the figures of the differing signals into ``out``; returns what it wrote."""
    out.mkdir(parents=True, exist_ok=True)
    doc = json.dumps(_clean(c.to_dict()), indent=2, sort_keys=True, allow_nan=False, default=str) + "\n"
    written = [_write(out / "compare.json", doc.encode()), _write(out / "compare.md", text(c).encode())]
    drawn = 0
    for p in c.pairs:
        bad = [r for r in p.signals if not r["ok"] and "max_abs" in r and r["signal"] != "t_s"]
        if not bad or p.arrays is None or drawn >= MAX_FIGURES:
            continue
        name = "compare.png" if c.kind == "run" else f"compare-{safe_slug(p.name)}.png"
        written.append(_write(out / name, figure(p, bad)))
        drawn += 1
    return written


def figure(p: Pair, bad: list[dict[str, Any]]) -> bytes:
    """Each differing signal (at most :data:`MAX_PANELS`, most beyond first): A and B above, A - B below with the
    tolerance band; a PNG (matplotlib's Agg canvas, no display)."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from pipebot.hil.results.compare_signals import allowed
    from pipebot.hil.results.compare_tolerance import Tol

    bad = sorted(bad, key=lambda r: -r["beyond"])[:MAX_PANELS]
    ta, tb = p.arrays
    cols = min(3, len(bad))
    rows = -(-len(bad) // cols)  # each signal: its traces above, its difference below, a gap below them
    height = 4.4 * rows + 0.5
    fig = Figure(figsize=(5.0 * cols, height))
    FigureCanvasAgg(fig)
    fig.suptitle(f"{p.name}: A {Path(p.a).name} against B (baseline) {Path(p.b).name}", fontsize=10,
                 y=1 - 0.15 / height)
    grid = fig.add_gridspec(3 * rows - 1, cols, height_ratios=([1.0, 1.0, 0.45] * rows)[:-1], hspace=0.12,
                            wspace=0.28, left=0.07, right=0.98, bottom=0.5 / height, top=1 - 0.75 / height)
    for k, r in enumerate(bad):
        s, n = r["signal"], r["samples"]
        t, a, b = ta["t_s"], ta[s], tb[s]
        row, col = 3 * (k // cols), k % cols
        bottom = fig.add_subplot(grid[row + 1, col])
        top = fig.add_subplot(grid[row, col], sharex=bottom)
        top.plot(tb["t_s"], b, color="0.2", lw=1.6, label="B (baseline)")
        top.plot(t, a, color="tab:red", lw=0.9, ls="--", label="A")
        top.set_title(f"{s}: {r['beyond']} of {n} samples beyond ({r['tolerance']})", fontsize=9)
        top.legend(fontsize=7, loc="best")
        top.tick_params(labelbottom=False)
        d = a[:n] - b[:n]
        band = allowed(Tol(r["abs"], r["rel"]), b[:n])
        bottom.fill_between(t[:n], -band, band, color="tab:green", alpha=0.25, lw=0, label="tolerance")
        bottom.plot(t[:n], d, color="tab:red", lw=0.9, label="A - B")
        if r["first_beyond_t_s"] is not None:
            bottom.axvline(r["first_beyond_t_s"], color="0.4", lw=0.7, ls=":", label="first beyond")
        bottom.set_xlabel("t (s)", fontsize=8)
        bottom.legend(fontsize=7, loc="best")
        for ax in (top, bottom):
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
        bottom.set_ylim(*_limits(np.concatenate([d, band, -band])))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


def _limits(values) -> tuple[float, float]:
    import numpy as np

    v = values[np.isfinite(values)]
    if not len(v):
        return -1.0, 1.0
    lo, hi = float(v.min()), float(v.max())
    pad = 0.08 * (hi - lo) or max(abs(hi), 1e-12)
    return lo - pad, hi + pad
