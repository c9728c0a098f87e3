"""The paper's claims as the rows of ``pipebot reproduce``'s table, and the table as reproduction.md.

A :class:`Row` is one claim: the paper's figure, what each column (the float model, then each
transport) measured, and whether it held there; its verdict follows from those. Besides the scenarios'
checks (one row each, built in hil/runners/reproduce.py) come the gain matrix K against the printed one
(:func:`gain_row`), the Abstract's range of initial angles (:func:`initial_range_row`) and the cost of a
control step on the emulated Cortex-M (:func:`instructions_row`, not a claim).
"""
from __future__ import annotations

import importlib.resources
import tomllib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipebot.designer.design import Design
from pipebot.hil.contract.checks import fails, verdict
from pipebot.hil.results.claims_table import INSTRUCTION_NOTE, cell_mark, has_instructions, known_lines
from pipebot.hil.results.markdown_table import md_row
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.runners.paper_build import PAPER_SCENARIOS, PIL_CORE


@dataclass
class Row:
    """One claim: the paper's figure, and what each column measured.

    ``passed`` per column: whether the check held there (None: not judged there); ``known``: the check's
    declared known deviation (its reason), which turns a failure into ``KNOWN`` and a pass into ``XPASS``
    (hil/contract/checks.py's one rule, as ``pipebot hil`` applies it).
    """

    claim: str
    paper: str
    measured: dict[str, str] = field(default_factory=dict)
    passed: dict[str, bool | None] = field(default_factory=dict)
    known: str = ""

    def verdicts(self) -> dict[str, str]:
        """The verdict of each judged column (``PASS``, ``FAIL``, ``KNOWN``, ``XPASS``)."""
        return {c: verdict(p, self.known) for c, p in self.passed.items() if p is not None}

    @property
    def fails(self) -> bool:
        """A column fails the claim: ``FAIL``, or ``XPASS`` (declared known, but it holds)."""
        return any(fails(v) for v in self.verdicts().values())

    @property
    def verdict(self) -> str:
        vals = [v for v in self.passed.values() if v is not None]
        if not vals:
            return "not a claim"
        failing = [k for k, v in self.passed.items() if v is False]
        text = ("holds" if all(vals) else "does not hold" if not any(vals)
                else "partly (not: " + ", ".join(failing) + ")")
        if not self.known:  # the reason of a known one is in the row's "known" and the lines under the table
            return text
        return "known deviation" if not any(vals) else "unexpected pass" if all(vals) else f"{text}, unexpected pass"

    def as_dict(self) -> dict[str, Any]:
        """As reproduction.json holds the row."""
        return {"claim": self.claim, "paper": self.paper, "measured": self.measured, "passed": self.passed,
                "verdict": self.verdict, "known": self.known, "verdicts": self.verdicts(), "fails": self.fails}


def published_gain() -> np.ndarray:
    """The gain matrix K as the paper prints it (Section 5; hil/runners/paper_gain.toml)."""
    text = importlib.resources.files("pipebot.hil.runners").joinpath("paper_gain.toml").read_text()
    return np.array(tomllib.loads(text)["K"])


def measured_text(v: Any) -> str:
    """A measured value as its cell shows it: 4 significant digits for a float, ``none`` for no value."""
    if v is None:
        return "none"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def threshold_text(c: Any) -> str:
    """A check's threshold as the paper column shows it (``<= 0.5 s``, ``within 0..2 N*m``)."""
    th = c.threshold
    unit = " s" if c.metric.endswith("_s") else " N*m" if c.metric.endswith("_Nm") else ""
    return (f"{c.compare} {th[0]:g}..{th[1]:g}" if isinstance(th, tuple) else f"{c.compare} {th:g}") + unit


def gain_row(design: Design, transports: list[str]) -> Row:
    """K of the float design against the printed one (to 4 decimals); the firmware columns give K_q's error."""
    k = design.lqr.K
    pub = published_gain()
    same = bool(np.array_equal(np.round(k, 4) + 0.0, pub))
    fx = design.doc["quantization"]["coefficients"]
    kq_err = max(v["abs_error"] for n, v in fx.items() if n.startswith("K["))
    row = Row("gain matrix K (Section 5)", "printed to 4 decimals")
    row.measured["float model"] = "equal to 4 decimals" if same else f"differs by {np.abs(k - pub).max():.1e}"
    row.passed["float model"] = same
    for t in transports:  # the firmware runs the quantized gain
        row.measured[t] = f"K_q within {kq_err:.1e}"
        row.passed[t] = None
    return row


def instructions_row(instructions: dict[str, Any], columns: list[str]) -> Row:
    """Not a claim of the paper: the cost of a control step on the emulated Cortex-M."""
    row = Row(f"instructions per control step on {PIL_CORE} (min/median/max; not in the paper)", "-")
    worst = [v for v in instructions.values() if v["steps"]]
    for col in columns:
        row.passed[col] = None
        row.measured[col] = ""
    if worst:
        row.measured["pil"] = (f"{min(v['min'] for v in worst)}/{sorted(v['median'] for v in worst)[len(worst) // 2]:g}/"
                               f"{max(v['max'] for v in worst)}")
    return row


def initial_range_row(rows: list[Row], columns: list[str]) -> Row:
    """Abstract: initial values between -25 and +25 deg are stabilized; measured: the largest initial angle of
    paper-1..3, and whether every scenario's angles were stabilized."""
    largest = max(max(abs(sc.initial.phi_deg), abs(sc.initial.psi_deg))
                  for sc in (scenarios.load(n) for n in PAPER_SCENARIOS))
    row = Row("initial angles within +-25 deg are stabilized (Abstract)", "|phi0|, |psi0| up to 25 deg")
    for col in columns:
        ok = all(r.passed.get(col) for r in rows if "stabilized" in r.claim and r.claim.startswith("paper-"))
        row.measured[col] = f"from up to {largest:g} deg" if ok else "not all"
        row.passed[col] = ok
    return row


def markdown(table: dict[str, Any], design: Design, figure: bool = True) -> str:
    """reproduction.md: the table, the figure (``figure``: fig4.png was drawn), what differs."""
    cols = table["columns"]
    lines = [
        "# Reproduction of Section 5",
        "",
        "Produced by `pipebot reproduce` (design "
        f"`{table['design_hash'][:16]}`, preset `paper`, 1 kHz, lockstep). Each row is a claim of the paper;",
        "the float model is the plant in closed loop with the floating-point controller, the other columns",
        "are the compiled firmware over each transport. Nothing is tuned to make a claim hold.",
        "",
        md_row(["claim", "paper", *cols, "verdict"]),
        "|---|---|" + "---|" * len(cols) + "---|",
    ]
    for r in table["rows"]:
        cells = [r["measured"].get(c, "") + cell_mark(r, c, symbols=True) for c in cols]
        lines.append(md_row([r["claim"], r["paper"], *cells,
                             r["verdict"] + (f" ({r['known']})" if r.get("known") else "")]))
    lines += ["", "![Fig. 4 as reproduced](fig4.png)" if figure
              else table.get("no_figure", "(no figure: `--plots none`)"), ""]
    if table["bit_identical"]:
        same = all(table["bit_identical"].values())
        lines.append("Torques over " + ", ".join(cols[1:]) + ": "
                     + ("bit-identical in every scenario." if same else
                        "NOT bit-identical: " + ", ".join(k for k, v in table["bit_identical"].items() if not v)))
    for where, err in table["errors"].items():
        lines.append(f"- {where}: {err}")
    for note in table["notes"]:
        lines.append(f"- {note}")
    lines += [f"- {line}" for line in known_lines(table)]
    if has_instructions(table):
        lines.append(f"- {INSTRUCTION_NOTE}")
    lines += ["", "Metric definitions: hil/results/metrics.py; the claims as checks: hil/robot/scenarios/paper-*.toml;",
              "the paper's inconsistencies and the readings implemented: docs/errata.md.", ""]
    return "\n".join(lines)
