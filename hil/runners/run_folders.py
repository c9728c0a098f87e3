"""The ``runs/`` folder of ``pipebot reproduce`` and ``pipebot faults``: one folder per run, and what spans them.

A run's folder is ``<scenario>-<transport>`` (:func:`run_folder_name`); what an earlier call left that
this one will not write again is removed (:func:`clear_stale_runs`), only when it is recognisably this
command's own; the runs' results go into one junit.xml (:func:`write_combined_junit`); a run's numeric
columns are read back from its trajectories.csv (:func:`run_arrays`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from pipebot.hil.contract.transports import ALL_TRANSPORTS
from pipebot.hil.results.recorder import read_numeric_columns
from pipebot.hil.results.result_files import SuiteRun, write_junit_suites
from pipebot.hil.results.run_folder import safe_slug
from pipebot.hil.runners.session import RunResult

RUN_FILES = ("metrics.json", "junit.xml", "trajectories.csv")
"""A folder holding one of these is a run folder (hil/runners/session.py writes all three)."""


def run_folder_name(scenario: str, transport: str) -> str:
    """The folder under ``runs/`` of one run of ``reproduce`` or ``faults``: ``<scenario>-<transport>``."""
    return f"{safe_slug(scenario)}-{safe_slug(transport)}"


def clear_stale_runs(runs_dir: Path, scenarios_owned: Sequence[str], keep: Sequence[tuple[str, str]],
                     progress: Callable[[str], None]) -> list[str]:
    """Remove the run folders an earlier call left that this one will not write again; say which, in one line.

    Only folders this command recognises as its own are removed: named
    :func:`run_folder_name` of one of ``scenarios_owned`` and a known transport
    (:data:`pipebot.hil.contract.transports.ALL_TRANSPORTS`), and holding a run's files
    (:data:`RUN_FILES`). Anything else under ``runs/`` is left as it is, and
    said so in one line. Returns the names removed.
    """
    import shutil

    if not runs_dir.is_dir():
        return []
    owned = {run_folder_name(n, t) for n in scenarios_owned for t in ALL_TRANSPORTS}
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
        progress(f"removed {len(removed)} run folder(s) of an earlier call from {shown_path(runs_dir)}/: "
                 + ", ".join(removed))
    if foreign:
        progress(f"left {len(foreign)} entr{'y' if len(foreign) == 1 else 'ies'} in {shown_path(runs_dir)}/ that are "
                 "not this command's runs: " + ", ".join(foreign))
    return removed


def write_combined_junit(path: Path, name: str, design_hash: str,
                         runs: Sequence[tuple[tuple[str, str], RunResult]]) -> Path:
    """``path``: one ``<testsuites>``, a ``<testsuite>`` per run (scenario x transport), in the table's order."""
    return write_junit_suites(path, name, [
        SuiteRun(f"{scenario}.{t}", r.checks, r.outcome.error, r.outcome.wall_s, r.not_valid,
                 {"scenario": scenario, "transport": t, "design_hash": design_hash, "run_folder": r.folder.name})
        for (scenario, t), r in runs])


def run_arrays(folder: Path) -> dict[str, np.ndarray]:
    """The numeric columns of a run folder's trajectories.csv, by name."""
    return read_numeric_columns(folder / "trajectories.csv")


def same_torques(runs: Sequence[RunResult]) -> bool | None:
    """Whether the runs that completed recorded the same torques, bit for bit and step for step.

    None when fewer than two completed: nothing to compare. ``np.array_equal`` is False for columns of
    different lengths, so a run that stopped early differs.
    """
    arrays = [run_arrays(r.folder) for r in runs if not r.outcome.error]
    if len(arrays) < 2:
        return None
    ref = arrays[0]
    return all(all(np.array_equal(ref[f"tau{i}_Nm"], a[f"tau{i}_Nm"]) for i in (1, 2, 3)) for a in arrays)


def shown_path(path: Path) -> str:
    """``path`` relative to the working folder where it is inside it (as the user named the output), else whole."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)
