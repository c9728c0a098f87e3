"""``pipebot reproduce``: the paper's Section 5, claim by claim, on the whole chain.

Design from the ``paper`` preset, generate, build (hil/runners/paper_build.py), run paper-1..3 over each
transport in lockstep (hil/runners/run_pool.py: one run per core), and the floating-point reference beside
them. Each claim is a check of a scenario (hil/robot/scenarios/*.toml), plus the gain matrix
(hil/runners/claim_rows.py); nothing here is tuned to make a claim hold. The table, the progress lines and
the summary figure do not depend on which run finished first.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from pipebot.common.errors import UserError
from pipebot.common.fileio import writable_folder, write_atomic
from pipebot.designer.design import Design
from pipebot.hil.contract.checks import progress_text
from pipebot.hil.contract import interrupt
from pipebot.hil.contract.interrupt import Interrupted
from pipebot.hil.results.metrics import Trajectory, compute, evaluate
from pipebot.hil.results.plots import PLOT_CHOICES, fig4
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.runners import float_model
from pipebot.hil.runners.claim_rows import (Row, gain_row, initial_range_row, instructions_row, markdown,
                                            measured_text, threshold_text)
from pipebot.hil.runners.paper_build import PAPER_SCENARIOS, prepare
from pipebot.hil.runners.run_folders import (clear_stale_runs, run_arrays, run_folder_name, same_torques,
                                             write_combined_junit)
from pipebot.hil.runners.run_pool import RunPool, default_jobs, run_cost
from pipebot.hil.runners.run_stop import NOT_RUN, after_stop, mark_not_run, stopped_rows
from pipebot.hil.runners.session import RunResult

DEFAULT_PLOTS = "summary"
"""``--plots`` of ``pipebot reproduce``: the summary figure only; every run's figure with ``all``."""


def run_all(out: Path, transports: list[str], cc: str = "gcc", plots: str = DEFAULT_PLOTS,
            progress=print, jobs: int | None = None, named: bool = True) -> dict[str, Any]:
    """Run the whole reproduction into ``out``; returns the table as a dict.

    Parameters
    ----------
    out : Path
        The folder for ``reproduction.md``/``.json``, ``fig4.png``, ``build/`` and ``runs/``.
    transports : list of str
        The firmware's columns, in order (the first is the summary figure's).
    cc : str
        The host compiler.
    plots : {"all", "summary", "none"}
        Which figures to draw: every run's ``fig4.png`` and the summary
        ``out/fig4.png``, the summary only (the default), or none.
    progress : callable
        Receives one line per stage and per run, in the table's order.
    jobs : int, optional
        Runs at once, each in its own process (default: one per core); 1 runs
        them one after another in this process.
    named : bool
        Whether the user named ``transports``: one that cannot run here is then an error, not a column left
        out (hil/contract/transports.py ``choose``).

    Raises
    ------
    Interrupted
        A stop signal (Ctrl-C, SIGTERM, SIGHUP): the pool is stopped at once (nothing more starts, the runs
        under way stop and write their folders), the table of what ran is written (reproduction.md, .json,
        junit.xml; "not run: interrupted" for the rest; no report.html) and is the exception's ``result``.
        Before the runs started (design, build), ``result`` is None and no table is written.
    """
    if plots not in PLOT_CHOICES:
        raise UserError(f"--plots {plots}: choose one of {', '.join(PLOT_CHOICES)}")
    writable_folder(out, "the output folder")  # read-only, or under a file: one line, exit 2, before any work
    float_arrays: dict[str, dict[str, np.ndarray]] = {}

    def float_runs(design: Design) -> None:  # the floating-point reference, while the firmware compiles
        for name in PAPER_SCENARIOS:
            float_arrays[name] = float_model.run(scenarios.load(name), design, build_dir=out / "build")
    design, transports, notes, art = prepare(out, transports, cc, progress, while_compiling=float_runs,
                                            named=named)

    columns = ["float model", *transports]
    instructions: dict[str, Any] = {}
    rows: list[Row] = [gain_row(design, transports)]
    runs: dict[str, dict[str, Any]] = {}
    errors: dict[str, str] = {}
    order = [(name, t) for name in PAPER_SCENARIOS for t in transports]
    ref = transports[0] if transports else None
    clear_stale_runs(out / "runs", PAPER_SCENARIOS, order, progress)

    def draw_summary() -> None:
        ref_arrays = {n: run_arrays(pool.result((n, ref)).folder) for n in PAPER_SCENARIOS} if ref else {}
        series = [(f"iteration {n[-1]} ({ref})", a) for n, a in ref_arrays.items()]
        series += [(f"iteration {n[-1]} (float)", float_arrays[n]) for n in PAPER_SCENARIOS]
        fig4(series, ref_arrays.get("paper-3", float_arrays["paper-3"]), out / "fig4.png",
             "pipebot reproduce: Fig. 4 (torques: iteration 3)", summary_checks())

    def finished(name: str, t: str, r: RunResult) -> None:
        runs.setdefault(name, {})[t] = r
        if "instructions_per_step" in r.timing:
            instructions[name] = r.timing["instructions_per_step"]
        if r.outcome.error:
            errors[f"{name} over {t}"] = r.outcome.error
        progress(f"{name} over {t}: {r.outcome.steps_done} steps, "
                 f"{progress_text([c.verdict for c in r.checks])}"
                 + (f", ERROR {r.outcome.error}" if r.outcome.error else "")
                 + f" (run {len(done_keys) + 1} of {len(order)})")
        done_keys.append((name, t))

    done_keys: list[tuple[str, str]] = []
    stopped: Interrupted | None = None
    drawn = plots == "none"
    n_jobs = jobs or default_jobs()
    pool = RunPool(n_jobs, design.doc, art, out / "runs", plots == "all", cc)
    try:
        with pool:
            # the summary figure's runs first, then the longest (pil) first, so that the cores finish together
            for key in sorted(order, key=lambda k: (k[1] != ref, -run_cost(k[1]))):
                pool.submit(*key)
            pool.start()
            progress(f"running {len(order)} runs ({len(PAPER_SCENARIOS)} scenarios over {', '.join(transports)}), "
                     f"{min(n_jobs, len(order))} at once")
            shown = 0
            if plots == "none":  # out/ holds this reproduction's results only
                (out / "fig4.png").unlink(missing_ok=True)
            while shown < len(order) or not drawn:
                busy = True
                while shown < len(order) and pool.done(order[shown]):  # progress in the table's order
                    finished(*order[shown], pool.result(order[shown]))
                    shown, busy = shown + 1, False
                if not drawn and all(pool.done((n, ref)) for n in PAPER_SCENARIOS if ref):
                    draw_summary()  # while the other runs go on
                    drawn, busy = True, False
                if busy:
                    pool.wait_any()
    except Interrupted as exc:
        # the pool is stopped (hil/runners/run_pool.py): nothing more started, what ran stopped and wrote its
        # folder; the table is written with what ran, and the signal raised again at the end
        stopped = exc
        with interrupt.deferred():
            not_run = after_stop(pool, order, done_keys, finished, errors)
        notes.append(f"interrupted by {exc.name}; not run to the end: {', '.join(not_run) or 'none'}")

    for name in PAPER_SCENARIOS:
        sc = scenarios.load(name)
        arrays = float_arrays[name]
        traj = Trajectory.from_arrays(*(arrays[c] for c in ("t_s", "v_mps", "phi_rad", "phidot_radps", "psi_rad",
                                                           "psidot_radps", "tau1_Nm", "tau2_Nm", "tau3_Nm",
                                                           "v_ref_mps")))
        results = {"float model": evaluate(sc.checks, compute(traj, sc.metric_options))}
        results.update({t: r.checks for t, r in runs.get(name, {}).items()})
        for i, check in enumerate(sc.checks):
            row = Row(f"{name}: {check.name}", threshold_text(check), known=check.known)
            for col in columns:
                res = results.get(col)
                if stopped is not None and col != "float model" and res is None:
                    row.measured[col], row.passed[col] = NOT_RUN, None
                elif res and i < len(res):
                    row.measured[col] = measured_text(res[i].measured)
                    row.passed[col] = res[i].passed
                else:
                    row.measured[col], row.passed[col] = "no run", False
            rows.append(row)
    rows.append(initial_range_row(rows, columns))
    if stopped is not None:
        mark_not_run(rows[-1], rows, columns)
    if instructions:
        rows.append(instructions_row(instructions, columns))
    bitexact = bit_identical(runs)
    table = {"design_hash": design.hash, "columns": columns, "errors": errors, "bit_identical": bitexact,
             "notes": notes, "instructions_per_step": instructions, "runs": [run_folder_name(*k) for k in order],
             "rows": [r.as_dict() for r in rows], "interrupted_by": stopped.name if stopped else None,
             "failing": [r.claim for r in rows if r.fails]}  # FAIL or XPASS somewhere: exit status 1 (checks.py)
    if stopped is not None:
        stopped_rows(table, stopped, drawn)
    with interrupt.deferred():  # a later signal waits for the files (the first one already stopped the runs)
        write_atomic(out / "reproduction.json", json.dumps(table, indent=2, sort_keys=True) + "\n")
        write_atomic(out / "reproduction.md", markdown(table, design, plots != "none" and drawn))
        write_combined_junit(out / "junit.xml", "pipebot reproduce", design.hash,
                             [(k, runs[k[0]][k[1]]) for k in order if k[1] in runs.get(k[0], {})])
    if stopped is not None:  # the report (Jinja2, figures) is left out: the table is what a stopped call owes
        stopped.result = table
        raise stopped
    from pipebot.hil.results.html_report import write_report  # Jinja2: imported by the commands that write a report

    write_report(out, design.doc)
    return table


def summary_checks() -> list:
    """The checks of paper-1..3, which the summary figure draws (each threshold once: hil/results/plots.py);
    the torque checks are iteration 3's, whose torques panel (d) shows."""
    return [c for name in PAPER_SCENARIOS for c in scenarios.load(name).checks]


def bit_identical(runs: dict[str, dict[str, RunResult]]) -> dict[str, bool]:
    """Per scenario with two completed runs or more: whether their torques are the same over every transport."""
    out = {}
    for name, by_t in runs.items():
        same = same_torques(list(by_t.values()))
        if same is not None:
            out[name] = same
    return out
