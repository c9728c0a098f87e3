"""The table of ``pipebot reproduce`` after a stop signal: what ran, and "not run: interrupted" for the rest.

A Ctrl-C (or SIGTERM, SIGHUP) stops the run pool at once (hil/runners/run_pool.py): nothing more starts,
the runs under way stop and write their folders. The table is then written with the runs that finished; a
cell whose run did not run to the end says :data:`NOT_RUN`, and a claim no firmware column could judge has
that as its verdict (the float model alone does not make a verdict of the firmware's claims).
"""
from __future__ import annotations

from typing import Any, Callable

from pipebot.common.errors import UserError
from pipebot.hil.contract.interrupt import Interrupted
from pipebot.hil.runners.claim_rows import Row
from pipebot.hil.runners.run_pool import RunPool
from pipebot.hil.runners.session import RunResult

NOT_RUN = "not run: interrupted"
"""A cell of the table whose run a stop signal kept from running to the end (or from starting)."""
FLOAT_COLUMN = "float model"


def after_stop(pool: RunPool, order: list[tuple[str, str]], done_keys: list[tuple[str, str]],
               finished: Callable[[str, str, RunResult], None], errors: dict[str, str]) -> list[str]:
    """The runs once the pool is stopped: each finished one goes to ``finished`` (the table takes it), each
    other is named in ``errors`` with how far it got.

    Parameters
    ----------
    pool : RunPool
        The stopped pool (left: its workers have ended).
    order : list of (scenario, transport)
        Every run, in the table's order.
    done_keys : list of (scenario, transport)
        The runs already given to ``finished``.
    finished : callable
        ``finished(scenario, transport, result)`` for a run that ran to the end.
    errors : dict
        The table's errors, by ``"<scenario> over <transport>"``; the runs not run to the end are added.

    Returns
    -------
    list of str
        ``"<scenario> over <transport>"`` of each run not run to the end.
    """
    not_run = []
    for key in order:
        if key in done_keys:
            continue
        try:
            result, complete = pool.after_stop(key)
        except UserError as exc:  # what the stop did to it (the socketcan batch's box killed, a worker gone)
            result, complete, why = None, False, f"stopped: {exc}"
        else:
            why = (result.outcome.error if result is not None and result.outcome.error
                   else "not started: interrupted")
        if complete and result is not None:
            finished(*key, result)
            continue
        not_run.append(f"{key[0]} over {key[1]}")
        errors[not_run[-1]] = why
    return not_run


def mark_not_run(row: Row, rows: list[Row], columns: list[str]) -> None:
    """A row spanning the scenarios (the Abstract's range of angles): a column where one was not run says so."""
    for col in columns:
        if any(r.measured.get(col) == NOT_RUN for r in rows):
            row.measured[col], row.passed[col] = NOT_RUN, None


def verdict_after_stop(row: dict[str, Any]) -> str:
    """A row's verdict in an interrupted table: :data:`NOT_RUN` when no firmware column ran its claim, else the
    verdict of the columns that ran, naming those that did not."""
    measured = row["measured"]
    missing = [c for c, m in measured.items() if m == NOT_RUN]
    if not missing:
        return row["verdict"]
    if not any(c != FLOAT_COLUMN and m != NOT_RUN for c, m in measured.items()):
        return NOT_RUN
    return f"{row['verdict']} ({NOT_RUN}: {', '.join(missing)})"


def stopped_rows(table: dict[str, Any], stopped: Interrupted, drawn: bool) -> None:
    """The table (as reproduction.json holds it) after ``stopped``: each row's verdict, the figure's line."""
    for row in table["rows"]:
        row["verdict"] = verdict_after_stop(row)
        if row["verdict"] == NOT_RUN:
            row["fails"] = False
    table["failing"] = [r["claim"] for r in table["rows"] if r.get("fails")]
    if not drawn:
        table["no_figure"] = f"(no figure: interrupted by {stopped.name} before its runs had finished)"
