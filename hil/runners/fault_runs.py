"""``pipebot faults``: every built-in fault scenario over each transport, one table.

Design from the ``paper`` preset, generate, build, then run each fault
scenario (hil/robot/scenarios/*.toml with ``[[faults]]``) over each
transport in lockstep, in worker processes (:class:`pipebot.hil.runners.run_pool.RunPool`,
the same pool as ``pipebot reproduce``). Each row: the fault, the behaviour
its checks expect, what was measured (periods to the safe state and its
reason, time to recover, frames rejected by reason, corrupted frames
accepted), the verdict per transport, and whether the torques were
bit-identical over the transports.

A fault that is one transport's own (``serial_ber``: the serial byte
stream) runs on the others as that transport's model (the same bits flipped
in the same frames, one deframer); its verdict there says ``(model)``.
"""
from __future__ import annotations

import json
import textwrap
from pathlib import Path
from typing import Any, Callable

from pipebot.common.fileio import writable_folder, write_atomic
from pipebot.designer.wire import REASONS
from pipebot.hil.contract.checks import KNOWN, progress_text
from pipebot.hil.faults.doc import EXPLAINED
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.results.markdown_table import md_row
from pipebot.hil.runners.paper_build import prepare
from pipebot.hil.runners.run_folders import clear_stale_runs, run_folder_name, same_torques, write_combined_junit
from pipebot.hil.runners.run_pool import RunPool, default_jobs, run_cost
from pipebot.hil.runners.session import RunResult

OWN_FAULTS = {"serial_ber": ("serial", "pil"), "can_corrupt": ("can",)}
"""Fault kinds that are a transport's own; on the other transports they run as its model."""


def fault_scenarios() -> list[str]:
    """The built-in scenarios that declare faults, by name."""
    return [n for n in scenarios.builtin_names() if scenarios.load(n).faults]


def _model_on(sc: Any, transport: str) -> bool:
    kinds = {f.kind for f in sc.faults.faults}
    return any(k in OWN_FAULTS and transport not in OWN_FAULTS[k] for k in kinds)


def _num(v: float | None, fmt: str = "{:g}") -> str:
    return "-" if v is None else fmt.format(v)


def measured(r: RunResult) -> dict[str, str]:
    """The measured columns of one run."""
    m = r.metrics
    safe = m.get("fault_periods_to_safe")
    reason = m.get("fault_safe_reason")
    why = f" {REASONS[int(reason)]}" if reason is not None and 0 <= int(reason) < len(REASONS) else ""
    rejected = []
    for key, label in (("fault_rejects_bad_frame", "BAD_FRAME"), ("fault_rejects_out_of_range", "OUT_OF_RANGE"),
                       ("fault_rejects_bad_length", "BAD_LENGTH"), ("fault_rejects_unknown_id", "UNKNOWN_ID"),
                       ("fault_duplicates_dropped", "DUPLICATES"),
                       ("fault_frames_crc_rejected", "deframer model, both ways"),
                       ("fault_far_step_rejected", "FAR_STEP"), ("fault_refused_answers", "harness refused")):
        if m.get(key):
            rejected.append(f"{label} {m[key]:g}")
    zero = m.get("fault_periods_to_zero_torque")
    rec = m.get("fault_recover_s")
    return {
        "periods to safe": (_num(safe) + why) if safe is not None else "-",
        "periods to zero torque": _num(zero),
        "recover": "-" if rec is None else f"{rec * 1e3:g} ms",
        "rejected": ", ".join(rejected) or "0",
        "corrupt accepted": _num(m.get("fault_corrupt_accepted")),
        "missed/late": f"{_num(m.get('fault_missed_steps'))}/{_num(m.get('fault_late_answers'))}",
        "torque jump": _num(m.get("fault_torque_jump_Nm"), "{:.3g} N*m"),  # restart: last answer before, first after
    }


MEASURED = ("periods to safe", "periods to zero torque", "recover", "rejected", "corrupt accepted", "missed/late",
            "torque jump")


def run_all(out: Path, transports: list[str], cc: str = "gcc", progress: Callable[[str], None] = print,
            jobs: int | None = None, names: list[str] | None = None, named: bool = True) -> dict[str, Any]:
    """Run every fault scenario over ``transports`` into ``out``; returns the table as a dict.

    Parameters
    ----------
    out : Path
        ``faults.md``, ``faults.json``, ``build/`` and ``runs/`` go here.
    transports : list of str
        The columns, in order (the first gives the measured figures).
    cc : str
        The host compiler.
    progress : callable
        One line per stage and per run, in the table's order.
    jobs : int, optional
        Runs at once (default one per core).
    names : list of str, optional
        The scenarios (default: every built-in fault scenario).
    named : bool
        Whether the user named ``transports``: one that cannot run here is then an error, not a column left
        out (hil/contract/transports.py ``choose``).
    """
    writable_folder(out, "the output folder")  # read-only, or under a file: one line, exit 2, before any work
    design, transports, notes, art = prepare(out, transports, cc, progress, named=named)
    progress(f"watchdog {design.doc['inputs']['config']['firmware']['watchdog_periods']} period(s)")
    names = names or fault_scenarios()
    order = [(n, t) for n in names for t in transports]
    clear_stale_runs(out / "runs", fault_scenarios(), order, progress)
    results: dict[tuple[str, str], RunResult] = {}
    with RunPool(jobs or default_jobs(), design.doc, art, out / "runs", False) as pool:
        for key in sorted(order, key=lambda k: -run_cost(k[1])):
            pool.submit(*key)
        shown = 0
        while shown < len(order):
            while shown < len(order) and pool.done(order[shown]):
                key = order[shown]
                r = results[key] = pool.result(key)
                progress(f"{key[0]} over {key[1]}: {r.outcome.steps_done} steps, "
                         f"{progress_text([c.verdict for c in r.checks])}"
                         + (f", ERROR {r.outcome.error}" if r.outcome.error else ""))
                shown += 1
            if shown < len(order):
                pool.wait_any()
    rows = []
    for name in names:
        sc = scenarios.load(name)
        runs = {t: results[(name, t)] for t in transports}
        ref = runs[transports[0]]
        row = {"fault": name, "description": sc.description,
               "expected": "; ".join(c.name for c in sc.checks),
               "measured": measured(ref),
               "measured_by_transport": {t: measured(r) for t, r in runs.items()},
               "verdict": {}, "failed": {}, "bit_identical": same_torques(list(runs.values()))}
        row["known"] = {}
        for t, r in runs.items():
            ok = r.passed  # the one rule (hil/contract/checks.py): a KNOWN check does not fail, an XPASS does
            row["verdict"][t] = ("ok" if ok else "NO") + (" (model)" if _model_on(sc, t) else "")
            row["failed"][t] = ([f"{c.name}: {c.measured}" + (f" ({c.note})" if c.note else "")
                                 for c in r.checks if c.fails] + ([r.outcome.error] if r.outcome.error else []))
            row["known"][t] = [f"{c.name}: {c.measured} ({c.note})" for c in r.checks if c.verdict == KNOWN]
        rows.append(row)
    table = {"design_hash": design.hash, "transports": transports, "rows": rows, "notes": notes,
             "watchdog_periods": design.doc["inputs"]["config"]["firmware"]["watchdog_periods"],
             "measured_columns": list(MEASURED), "runs": [run_folder_name(*k) for k in order],
             "all_hold": all(v.startswith("ok") for r in rows for v in r["verdict"].values())}
    write_atomic(out / "faults.json", json.dumps(table, indent=2, sort_keys=True) + "\n")
    write_atomic(out / "faults.md", markdown(table))
    write_combined_junit(out / "junit.xml", "pipebot faults", design.hash, [(k, results[k]) for k in order])
    from pipebot.hil.results.html_report import write_report  # Jinja2: imported by the commands that write a report

    write_report(out, design.doc)
    return table


TERMINAL_WIDTH = 100
"""The widest line of ``pipebot faults``' terminal table (faults.md and report.html have every column)."""
# The terminal table: (heading, the measured column it shows, the widest its cells may be before they wrap)
_TERMINAL = (("fault", None, 20), ("safe after", "periods to safe", 16), ("recover", "recover", 7),
             ("rejected", "rejected", 10), ("corrupt", "corrupt accepted", 7), ("miss/late", "missed/late", 9),
             ("verdict", None, 10), ("torques", None, 7))  # 86 + 7 gaps of 2 = 100
# the firmware's reject counters by a shorter name (the terminal only; faults.md keeps the counters' names)
_SHORT = {"BAD_FRAME": "frame", "OUT_OF_RANGE": "range", "BAD_LENGTH": "length", "UNKNOWN_ID": "id",
          "DUPLICATES": "dup", "deframer model, both ways": "crc", "FAR_STEP": "far", "harness refused": "refused"}
TERMINAL_KEY = ("safe after: periods from the fault's start to SAFE, and its reason; rejected: frame = BAD_FRAME, "
                "range = OUT_OF_RANGE, length = BAD_LENGTH, id = UNKNOWN_ID, dup = duplicates dropped, crc = the "
                "deframer model's CRC rejects (both ways), far = FAR_STEP stamps, refused = answers the harness "
                "refused; verdict: ok when every transport's checks hold, else the transports that fail; * a "
                "transport's own fault run on another as its model. Every column (expected checks, periods to zero torque, torque jump, each transport's verdict): faults.md.")
"""What the terminal table's short headings and cells stand for (printed under it)."""


def _verdict_cell(r: dict[str, Any]) -> str:
    bad = [t for t, v in r["verdict"].items() if not str(v).startswith("ok")]
    model = "*" if any("(model)" in str(v) for v in r["verdict"].values()) else ""
    return ("ok" if not bad else "NO: " + ", ".join(bad)) + model


def table_lines(table: dict[str, Any], sep: str = "  ", markdown_table: bool = False) -> list[str]:
    """The table as aligned text lines within :data:`TERMINAL_WIDTH` columns (long cells wrap, continued two
    spaces in; :data:`TERMINAL_KEY` says what the short headings mean), or, with ``markdown_table``, every
    column as Markdown rows (faults.md)."""
    ts = table["transports"]

    def torques(r: dict[str, Any]) -> str:
        same = r["bit_identical"]
        return "-" if same is None else ("bit-identical" if same else "DIFFER")

    if markdown_table:
        head = ["fault", "expected", *MEASURED, *ts, "torques"]
        body = [[r["fault"], r["expected"], *(r["measured"][c] for c in MEASURED), *(r["verdict"][t] for t in ts),
                 torques(r)] for r in table["rows"]]
        return [md_row(head), "|" + "---|" * len(head)] + [md_row(row) for row in body]
    body = []
    for r in table["rows"]:
        rejected = r["measured"]["rejected"]
        for long, short in _SHORT.items():
            rejected = rejected.replace(long, short)
        cells = {"fault": r["fault"], "verdict": _verdict_cell(r),
                 "torques": {"bit-identical": "same"}.get(torques(r), torques(r)), "rejected": rejected}
        body.append([cells.get(key) if col is None or key == "rejected" else r["measured"][col]
                     for key, col, _ in _TERMINAL])
    head = [key for key, _, _ in _TERMINAL]
    widths = [min(cap, max(len(str(x)) for x in col)) for (_, _, cap), col in zip(_TERMINAL, zip(head, *body))]
    lines = []
    for row in [head, ["-" * w for w in widths], *body]:
        wrapped = [textwrap.wrap(str(x), w, subsequent_indent="  ", break_on_hyphens=False) or [""]
                   for x, w in zip(row, widths)]
        for k in range(max(len(w) for w in wrapped)):
            lines.append(sep.join((w[k] if k < len(w) else "").ljust(width)
                                  for w, width in zip(wrapped, widths)).rstrip())
    return lines


def after_lines(table: dict[str, Any]) -> list[str]:
    """What the terminal prints under :func:`table_lines`: the failures and known deviations of each run, the
    notes, and :data:`TERMINAL_KEY`, each wrapped to :data:`TERMINAL_WIDTH` columns."""
    items = [f"{r['fault']} over {t} failed: {f}" for r in table["rows"] for t, fs in r["failed"].items() for f in fs]
    items += [f"{r['fault']} over {t}: {k}" for r in table["rows"] for t, ks in r.get("known", {}).items() for k in ks]
    items += [*table["notes"], TERMINAL_KEY]
    return [line for item in items for line in textwrap.wrap(item, TERMINAL_WIDTH, subsequent_indent="  ",
                                                               break_on_hyphens=False)]


def markdown(table: dict[str, Any]) -> str:
    """faults.md: the table, how to read it, what differs by transport."""
    ts = table["transports"]
    lines = [
        "# Faults",
        "",
        f"Produced by `pipebot faults` (design `{table['design_hash'][:16]}`, preset `paper`, 1 kHz, lockstep, "
        f"watchdog {table['watchdog_periods']} period(s)). Each row is a built-in fault scenario "
        "(hil/robot/scenarios/); *expected* lists its checks, the measured columns are from the "
        f"{ts[0] if ts else '-'} run (the others agree bit for bit where *torques* says so), and each "
        "transport's verdict is whether all its checks held. Periods count the fault's first step as 1.",
        "",
        *table_lines(table, markdown_table=True),
        "",
    ]
    for r in table["rows"]:
        others = {t: m for t, m in r["measured_by_transport"].items() if m != r["measured"]}
        for t, m in others.items():
            diff = ", ".join(f"{k} {v}" for k, v in m.items() if r["measured"].get(k) != v)
            lines.append(f"- {r['fault']} over {t}: {diff}")
        for t, failed in r["failed"].items():
            for f in failed:
                lines.append(f"- {r['fault']} over {t} failed: {f}")
        for t, known in r.get("known", {}).items():
            for k in known:
                lines.append(f"- {r['fault']} over {t}: {k}")
    for n in table["notes"]:
        lines.append(f"- {n}")
    lines += ["", EXPLAINED]
    return "\n".join(lines)
