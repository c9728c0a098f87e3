"""``pipebot reproduce``: the paper's Section 5, claim by claim, on the whole chain.

Design from the ``paper`` preset, generate, build, run paper-1..3 over each
transport in lockstep, and the floating-point reference beside them. Each
claim is a check of a scenario (hil/robot/scenarios/*.toml), plus the gain matrix;
nothing here is tuned to make a claim hold.

The runs are independent (each has its own firmware process and ports), so
they go one per core in worker processes (:class:`RunPool`); the table, the
progress lines and the summary figure do not depend on which finished first.
"""
from __future__ import annotations

import contextlib
import importlib.resources
import json
import multiprocessing
import os
import sys
import threading
import tomllib
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, ThreadPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from pipebot.designer import config
from pipebot.designer.codegen import generate
from pipebot.designer.design import Design, make_design
from pipebot.designer.design_file import canonical_json
from pipebot.common.errors import UserError
from pipebot.common.fileio import write_atomic
from pipebot.designer.firmware_build import Artifacts, build_firmware
from pipebot.hil.runners import float_model, interrupt, socketcan_runs
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.results.metrics import Trajectory, compute, evaluate
from pipebot.hil.results.recorder import read_numeric_columns
from pipebot.hil.results.plots import PLOT_CHOICES, fig4, start_method
from pipebot.hil.results.report import SuiteRun, md_row, write_junit_suites
from pipebot.hil.results.run_folder import safe_slug
from pipebot.hil.runners.session import RunResult, TransportOptions, run

PAPER_SCENARIOS = ("paper-1", "paper-2", "paper-3")
PIL_CORE = "cortex-m3"
DEFAULT_PLOTS = "summary"
"""``--plots`` of ``pipebot reproduce``: the summary figure only; every run's figure with ``all``."""
RUN_TIMEOUT_S = 600.0
"""The longest wait for the next of the runs to finish (each run bounds its own waits far below this)."""
# Relative cost of a run by transport, to start the longest first (2,000 steps: pil ~3 s, can ~1.2 s, ...).
_COST = {"pil": 4, "can": 3, "serial": 2, "sil": 1, "socketcan": 0}


@dataclass
class Row:
    """One claim: the paper's figure, and what each column measured."""

    claim: str
    paper: str
    measured: dict[str, str] = field(default_factory=dict)
    passed: dict[str, bool | None] = field(default_factory=dict)

    @property
    def verdict(self) -> str:
        vals = [v for v in self.passed.values() if v is not None]
        if vals and all(vals):
            return "holds"
        if vals and not any(vals):
            return "does not hold"
        failing = [k for k, v in self.passed.items() if v is False]
        return "partly (not: " + ", ".join(failing) + ")" if vals else "not a claim"


def published_gain() -> np.ndarray:
    text = importlib.resources.files("pipebot.hil.runners").joinpath("paper_gain.toml").read_text()
    return np.array(tomllib.loads(text)["K"])


def _fmt(v: Any) -> str:
    if v is None:
        return "none"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _threshold(c) -> str:
    th = c.threshold
    unit = " s" if c.metric.endswith("_s") else " N*m" if c.metric.endswith("_Nm") else ""
    return (f"{c.compare} {th[0]:g}..{th[1]:g}" if isinstance(th, tuple) else f"{c.compare} {th:g}") + unit


def gain_row(design: Design, transports: list[str]) -> Row:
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



def prepare(out: Path, transports: list[str], cc: str, progress: Callable[[str], None],
            while_compiling: Callable[[Design], None] | None = None) -> tuple[Design, list[str], list[str], Artifacts]:
    """Design the ``paper`` preset, generate and build into ``out/build``: what ``reproduce`` and ``faults`` share.

    Returns the design, the transports that can run (pil is left out, with a
    note, where its toolchain or QEMU is missing), the notes, and the
    firmware. ``while_compiling(design)`` runs while the compilers do.
    """
    design = make_design(config.load(preset="paper"))
    write_atomic(out / "build" / "design.json", canonical_json(design.doc))
    smp = design.doc["sampled"]
    progress(f"design {design.hash[:16]}: K computed; loops sampled at {smp['rate_hz']:g} Hz have spectral radius "
             f"{smp['stabilizer']['spectral_radius']:.4f} (stabilizer) and {smp['velocity']['spectral_radius']:.4f} (velocity)")
    generate(design.doc, out / "build" / "generated")
    notes: list[str] = []
    missing = pil_missing() if "pil" in transports else None
    if missing:
        transports = [t for t in transports if t != "pil"]
        notes.append(f"pil column left out: {missing}")
    if socketcan_runs.TRANSPORT in transports:
        how, why = socketcan_runs.way()
        if how is None:
            transports = [t for t in transports if t != socketcan_runs.TRANSPORT]
            notes.append(f"socketcan column left out: {why}")
            progress(notes[-1])
        else:
            progress(f"socketcan column: {why}")
    # three make runs at once, each waiting on its compiler: the host program and the SIL library are one
    # compiler call each into fw-CC/ (firmware/Makefile: no object shared between them), the image its own folder
    with ThreadPoolExecutor(3) as ex:
        host = [ex.submit(build_firmware, design.doc, out / "build", cc, (t,)) for t in ("host", "sil")]
        elf = ex.submit(build_firmware, design.doc, out / "build", target=PIL_CORE) if "pil" in transports else None
        if while_compiling is not None:
            while_compiling(design)
        art = [f.result() for f in host][0]  # fw-CC/ holds both the host program and the SIL library
        art = replace(art, elf=elf.result().elf) if elf else art
    progress(f"firmware built with {cc}: {_shown(art.host_program)}")
    if missing:
        progress(notes[-1])
    elif art.elf is not None:
        progress(f"{PIL_CORE} image built: {_shown(art.elf)}")
    return design, transports, notes, art

def run_all(out: Path, transports: list[str], cc: str = "gcc", plots: str = DEFAULT_PLOTS,
            progress=print, jobs: int | None = None) -> dict[str, Any]:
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
    """
    if plots not in PLOT_CHOICES:
        raise UserError(f"--plots {plots}: choose one of {', '.join(PLOT_CHOICES)}")
    out.mkdir(parents=True, exist_ok=True)
    float_arrays: dict[str, dict[str, np.ndarray]] = {}

    def float_runs(design: Design) -> None:  # the floating-point reference, while the firmware compiles
        for name in PAPER_SCENARIOS:
            float_arrays[name] = float_model.run(scenarios.load(name), design)
    design, transports, notes, art = prepare(out, transports, cc, progress, while_compiling=float_runs)

    columns = ["float model", *transports]
    instructions: dict[str, Any] = {}
    rows: list[Row] = [gain_row(design, transports)]
    runs: dict[str, dict[str, Any]] = {}
    errors: dict[str, str] = {}
    order = [(name, t) for name in PAPER_SCENARIOS for t in transports]
    ref = transports[0] if transports else None
    clear_stale_runs(out / "runs", PAPER_SCENARIOS, order, progress)

    def draw_summary() -> None:
        ref_arrays = {n: _arrays(pool.result((n, ref)).folder) for n in PAPER_SCENARIOS} if ref else {}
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
                 f"{sum(c.passed for c in r.checks)}/{len(r.checks)} checks pass"
                 + (f", ERROR {r.outcome.error}" if r.outcome.error else ""))

    with RunPool(jobs or default_jobs(), design.doc, art, out / "runs", plots == "all", cc) as pool:
        # the summary figure's runs first, then the longest (pil) first, so that the cores finish together
        for key in sorted(order, key=lambda k: (k[1] != ref, -_COST.get(k[1], 0))):
            pool.submit(*key)
        pool.start()
        shown, drawn = 0, plots == "none"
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

    for name in PAPER_SCENARIOS:
        sc = scenarios.load(name)
        arrays = float_arrays[name]
        traj = Trajectory.from_arrays(*(arrays[c] for c in ("t_s", "v_mps", "phi_rad", "phidot_radps", "psi_rad",
                                                           "psidot_radps", "tau1_Nm", "tau2_Nm", "tau3_Nm",
                                                           "v_ref_mps")))
        results = {"float model": evaluate(sc.checks, compute(traj, sc.metric_options))}
        results.update({t: r.checks for t, r in runs.get(name, {}).items()})
        for i, check in enumerate(sc.checks):
            row = Row(f"{name}: {check.name}", _threshold(check))
            for col in columns:
                res = results.get(col)
                if res and i < len(res):
                    row.measured[col] = _fmt(res[i].measured)
                    row.passed[col] = res[i].passed
                else:
                    row.measured[col], row.passed[col] = "no run", False
            rows.append(row)
    rows.append(_initial_range_row(rows, columns))
    if instructions:
        rows.append(_instructions_row(instructions, columns))
    bitexact = _bit_identical(runs, transports)
    table = {"design_hash": design.hash, "columns": columns, "errors": errors, "bit_identical": bitexact,
             "notes": notes, "instructions_per_step": instructions, "runs": [run_folder_name(*k) for k in order],
             "rows": [{"claim": r.claim, "paper": r.paper, "measured": r.measured, "passed": r.passed,
                       "verdict": r.verdict} for r in rows]}
    (out / "reproduction.json").write_text(json.dumps(table, indent=2, sort_keys=True) + "\n")
    write_atomic(out / "reproduction.md", markdown(table, design, plots != "none"))
    write_combined_junit(out / "junit.xml", "pipebot reproduce", design.hash,
                         [(k, runs[k[0]][k[1]]) for k in order if k[1] in runs.get(k[0], {})])
    from pipebot.hil.results.html_report import write_report  # Jinja2: imported by the commands that write a report

    write_report(out, design.doc)
    return table


def run_folder_name(scenario: str, transport: str) -> str:
    """The folder under ``runs/`` of one run of ``reproduce`` or ``faults``: ``<scenario>-<transport>``."""
    return f"{safe_slug(scenario)}-{safe_slug(transport)}"


RUN_FILES = ("metrics.json", "junit.xml", "trajectories.csv")
"""A folder holding one of these is a run folder (hil/runners/session.py writes all three)."""


def clear_stale_runs(runs_dir: Path, scenarios_owned: Sequence[str], keep: Sequence[tuple[str, str]],
                     progress: Callable[[str], None]) -> list[str]:
    """Remove the run folders an earlier call left that this one will not write again; say which, in one line.

    Only folders this command recognises as its own are removed: named
    :func:`run_folder_name` of one of ``scenarios_owned`` and a known transport
    (:data:`hil.runners.session.TRANSPORTS`), and holding a run's files
    (:data:`RUN_FILES`). Anything else under ``runs/`` is left as it is, and
    said so in one line. Returns the names removed.
    """
    import shutil

    from pipebot.hil.runners.session import TRANSPORTS

    transports = (*TRANSPORTS, socketcan_runs.TRANSPORT)
    if not runs_dir.is_dir():
        return []
    owned = {run_folder_name(n, t) for n in scenarios_owned for t in transports}
    wanted = {run_folder_name(*k) for k in keep}
    removed, foreign = [], []
    for p in sorted(runs_dir.iterdir()):
        if p.name in wanted:
            continue
        if p.name in owned and p.is_dir() and not p.is_symlink() and any((p / f).is_file() for f in RUN_FILES):
            shutil.rmtree(p)
            removed.append(p.name)
        else:
            foreign.append(p.name)
    if removed:
        progress(f"removed {len(removed)} run folder(s) of an earlier call from {_shown(runs_dir)}/: "
                 + ", ".join(removed))
    if foreign:
        progress(f"left {len(foreign)} entr{'y' if len(foreign) == 1 else 'ies'} in {_shown(runs_dir)}/ that are "
                 "not this command's runs: " + ", ".join(foreign))
    return removed


def write_combined_junit(path: Path, name: str, design_hash: str,
                         runs: Sequence[tuple[tuple[str, str], RunResult]]) -> Path:
    """``path``: one ``<testsuites>``, a ``<testsuite>`` per run (scenario x transport), in the table's order."""
    return write_junit_suites(path, name, [
        SuiteRun(f"{scenario}.{t}", r.checks, r.outcome.error, r.outcome.wall_s, r.not_valid,
                 {"scenario": scenario, "transport": t, "design_hash": design_hash, "run_folder": r.folder.name})
        for (scenario, t), r in runs])


def summary_checks() -> list:
    """The checks of paper-1..3, which the summary figure draws (each threshold once: hil/results/plots.py);
    the torque checks are iteration 3's, whose torques panel (d) shows."""
    return [c for name in PAPER_SCENARIOS for c in scenarios.load(name).checks]


def default_jobs() -> int:
    """Runs at once: one per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _run_one(doc: dict[str, Any], name: str, transport: str, art: Artifacts, folder: Path,
             plot: bool, progress: bool = True) -> RunResult:
    """One paper run (in a worker process): the scenario is loaded there, by name."""
    return run(doc, scenarios.load(name), art, TransportOptions(transport=transport), folder, plot=plot,
               progress=progress)


class RunPool:
    """The paper runs, ``jobs`` at once in worker processes (or one after another here for 1).

    Each run starts its own firmware (host program, hub, QEMU) on its own
    ports and writes its own folder, so runs share nothing but the built
    firmware. Leaving the block cancels what has not started and waits for
    what has (every run bounds its own waits).
    """

    def __init__(self, jobs: int, doc: dict[str, Any], art: Artifacts, runs_dir: Path, plot: bool,
                 cc: str = "gcc") -> None:
        self.jobs, self.doc, self.art, self.runs_dir, self.plot, self.cc = jobs, doc, art, runs_dir, plot, cc
        self._pool: ProcessPoolExecutor | None = None
        self._futures: dict[tuple[str, str], Future] = {}
        self._queue: list[tuple[str, str]] = []  # jobs == 1: what is left to run here, in order
        self._socketcan: list[str] = []          # socketcan runs: one batch (one vcan box), started by start()
        self._socketcan_thread: threading.Thread | None = None
        self.design_json = art.generated.parent / "design.json"

    def __enter__(self) -> RunPool:
        if self.jobs > 1:
            for stream in (sys.stdout, sys.stderr):  # forked workers would flush their copies again
                stream.flush()
            # each worker stops its run in order on a stop signal and writes its folder (hil/runners/interrupt.py)
            self._pool = ProcessPoolExecutor(self.jobs, mp_context=multiprocessing.get_context(start_method()),
                                             initializer=interrupt.install_in_worker)
        return self

    def _args(self, key: tuple[str, str]) -> tuple:
        name, transport = key
        return self.doc, name, transport, self.art, self.runs_dir / run_folder_name(name, transport), self.plot

    def submit(self, name: str, transport: str) -> None:
        """Queue ``name`` over ``transport`` (runs start in the order queued)."""
        key = (name, transport)
        if transport == socketcan_runs.TRANSPORT:  # batched: see start()
            self._futures[key] = Future()
            self._socketcan.append(name)
        elif self._pool is not None:  # no step counts from runs in parallel: they would overwrite each other
            self._futures[key] = self._pool.submit(_run_one, *self._args(key), False)
        else:
            self._futures[key] = Future()
            self._queue.append(key)

    def start(self) -> None:
        """Start the socketcan runs queued, all in one go on a thread (in one vcan box where the kernel has no
        SocketCAN: hil/runners/socketcan_runs.py), beside the worker processes."""
        if not self._socketcan or self._socketcan_thread is not None:
            return
        names = list(self._socketcan)

        def batch() -> None:
            futures = [self._futures[(n, socketcan_runs.TRANSPORT)] for n in names]
            try:
                got = socketcan_runs.run_all(self.design_json, self.art.generated.parent,
                                             [(n, self.runs_dir / run_folder_name(n, socketcan_runs.TRANSPORT))
                                              for n in names], self.plot, cc=self.cc)
            except Exception as exc:  # noqa: BLE001 - raised again by result(), for each run of the batch
                for f in futures:
                    f.set_exception(exc)
                return
            for n, f in zip(names, futures):
                f.set_result(got[n])

        self._socketcan_thread = threading.Thread(target=batch, name="socketcan-runs", daemon=True)
        self._socketcan_thread.start()

    def done(self, key: tuple[str, str]) -> bool:
        """Whether run ``key`` has finished (or failed)."""
        return self._futures[key].done()

    def result(self, key: tuple[str, str]) -> RunResult:
        """The finished run ``key``; re-raises what stopped it, a worker's death as one line."""
        try:
            return self._futures[key].result(timeout=0)
        except BrokenProcessPool as exc:
            raise UserError(f"{key[0]} over {key[1]}: the run's process died ({exc})") from None

    def wait_any(self) -> None:
        """Until one more run has finished, at most :data:`RUN_TIMEOUT_S`."""
        self.start()
        if self._pool is None and self._queue:
            key = self._queue.pop(0)
            try:
                self._futures[key].set_result(_run_one(*self._args(key)))
            except Exception as exc:  # noqa: BLE001 - raised again by result(), as from a worker
                self._futures[key].set_exception(exc)
            return
        pending = [f for f in self._futures.values() if not f.done()]
        if pending and not wait(pending, timeout=RUN_TIMEOUT_S, return_when=FIRST_COMPLETED)[0]:
            raise UserError(f"no run finished within {RUN_TIMEOUT_S:g} s")

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if self._socketcan_thread is not None:  # the box bounds its own run (socketcan_runs.BOX_TIMEOUT_S)
            self._socketcan_thread.join(timeout=socketcan_runs.BOX_TIMEOUT_S)
        if self._pool is not None:
            if isinstance(exc, interrupt.Interrupted):  # stopped: pass the signal on (a SIGTERM reached only us)
                for proc in list(self._pool._processes.values()):  # noqa: SLF001 - the pool keeps no public list
                    with contextlib.suppress(OSError):
                        os.kill(proc.pid, exc.signum)
            self._pool.shutdown(wait=True, cancel_futures=True)


def _arrays(folder: Path) -> dict[str, np.ndarray]:
    return read_numeric_columns(folder / "trajectories.csv")


def _bit_identical(runs: dict[str, dict[str, RunResult]], transports: list[str]) -> dict[str, bool]:
    out = {}
    for name, by_t in runs.items():
        torques = {t: _arrays(r.folder) for t, r in by_t.items() if not r.outcome.error}
        if len(torques) < 2:
            continue
        ref = next(iter(torques.values()))
        out[name] = all(all(np.array_equal(ref[f"tau{i}_Nm"], a[f"tau{i}_Nm"]) for i in (1, 2, 3))
                        for a in torques.values())
    return out


def pil_missing() -> str | None:
    """Why the pil column cannot run here, or None when it can."""
    import shutil

    for tool, package in (("qemu-system-arm", "qemu-system-arm"), ("arm-none-eabi-gcc", "gcc-arm-none-eabi")):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (apt-get install --no-install-recommends {package})"
    return None


def _instructions_row(instructions: dict[str, Any], columns: list[str]) -> Row:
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


def _initial_range_row(rows: list[Row], columns: list[str]) -> Row:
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
        cells = []
        for c in cols:
            p = r["passed"].get(c)
            mark = "" if p is None else (" ✓" if p else " ✗")
            cells.append(r["measured"].get(c, "") + mark)
        lines.append(md_row([r["claim"], r["paper"], *cells, r["verdict"]]))
    lines += ["", "![Fig. 4 as reproduced](fig4.png)" if figure else "(no figure: `--plots none`)", ""]
    if table["bit_identical"]:
        same = all(table["bit_identical"].values())
        lines.append("Torques over " + ", ".join(cols[1:]) + ": "
                     + ("bit-identical in every scenario." if same else
                        "NOT bit-identical: " + ", ".join(k for k, v in table["bit_identical"].items() if not v)))
    for where, err in table["errors"].items():
        lines.append(f"- {where}: {err}")
    for note in table["notes"]:
        lines.append(f"- {note}")
    lines += ["", "Metric definitions: hil/results/metrics.py; the claims as checks: hil/robot/scenarios/paper-*.toml;",
              "the paper's inconsistencies and the readings implemented: docs/errata.md.", ""]
    return "\n".join(lines)


def _shown(path: Path) -> str:
    """``path`` relative to the working folder where it is inside it (as the user named the output), else whole."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)
