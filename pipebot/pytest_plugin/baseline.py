"""Baselines in a pytest test: a run against a baseline folder, or two runs (two transports) against each other.

What ``pipebot compare`` does (pipebot.hil.results.compare_runs), as an assertion::

    def test_matches_the_baseline(pipebot_hil):
        result = pipebot_hil("paper-1", duration_s=0.5)
        result.assert_matches("tests/baselines/paper-1")          # exact, or tol="tol.toml"

    def test_serial_gives_the_torques_of_sil(pipebot_hil):
        sil = pipebot_hil("paper-1", duration_s=0.5, transport="sil")
        serial = pipebot_hil("paper-1", duration_s=0.5, transport="serial")
        sil.assert_matches(serial)

A baseline is a run folder: make one by copying a run's folder (``result.folder``, or ``pipebot hil -o DIR``).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Protocol, Union

from pipebot.hil.results import compare_report
from pipebot.hil.results.compare_runs import Comparison, compare
from pipebot.hil.results.compare_tolerance import Tolerances, given



class HasFolder(Protocol):
    """A run with a folder: a :class:`pipebot.pytest_plugin.result.HilResult` (not imported: it imports this)."""

    folder: Path


Run = Union[HasFolder, str, Path]
"""A run to compare: a result of ``pipebot_hil``, or a run folder."""
Tol = Tolerances | str | Path | Mapping[str, Any] | None
"""What ``tol=`` takes: None (exact), a TOML file's path, its tables as a dict, or :class:`Tolerances`."""
MAX_MESSAGE_LINES = 60
"""An assertion's message shows at most this many lines of the table (its differing rows)."""


def _folder(x: Run) -> Path:
    return Path(getattr(x, "folder", x))


def compare_results(result: Run, baseline: Run, tol: Tol = None) -> Comparison:
    """``pipebot compare`` of two runs (results of ``pipebot_hil`` or run folders), ``baseline`` the second.

    Raises
    ------
    pipebot.common.errors.UserError
        A folder that is not a run folder, or a bad ``tol``: one line.
    """
    return compare(_folder(result), _folder(baseline), given(tol))


def differences(c: Comparison) -> str:
    """The rows that differ, as the table shows them (for an assertion's message)."""
    head = [f"{c.differences} difference(s) beyond tolerance ({c.tolerances.source}); "
            f"A {c.a}, B (baseline) {c.b}"]
    body = []
    for p in c.pairs:
        if p.differences:
            body += ([f"{p.name}:"] if len(c.pairs) > 1 else []) + compare_report.pair_lines(p, only_differing=True)
    body = [line for line in body if line]
    if len(body) > MAX_MESSAGE_LINES:
        body = body[:MAX_MESSAGE_LINES] + [f"... {len(body) - MAX_MESSAGE_LINES} more lines: "
                                           f"pipebot compare {c.a} {c.b}"]
    return "\n".join(head + body)


def assert_matches(result: Run, baseline: Run, tol: Tol = None) -> Comparison:
    """Assert that ``result`` matches ``baseline`` within ``tol``; AssertionError with the differing rows if not.

    A ``baseline`` folder that does not exist fails with how to make one (copy the run's folder there).
    Returns the :class:`Comparison` (its ``to_dict()`` is compare.json) when it matches.
    """
    __tracebackhide__ = True  # pytest shows the test's line and the message, not this function
    import pytest

    from pipebot.common.errors import UserError

    base = _folder(baseline)
    if not base.exists():
        raise AssertionError(f"no baseline at {base}: to make this run the baseline, copy its folder there "
                             f"(cp -r {_folder(result)} {base})")
    try:
        c = compare_results(result, baseline, tol)
    except UserError as exc:
        mistake = str(exc)
    else:
        mistake = None
    if mistake is not None:  # a bad tol or not a run folder: the test's one line, outside the except block
        pytest.fail(mistake, pytrace=False)
    if not c.ok:
        raise AssertionError(differences(c))
    return c
