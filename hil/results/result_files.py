"""The files that give a run's verdict: its metrics.json and junit.xml, and the combined junit.xml of many runs."""
from __future__ import annotations

import io
import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from pipebot.common.fileio import cannot_write, write_atomic
from pipebot.hil.contract.checks import KNOWN, XPASS
from pipebot.hil.results.metrics import CheckResult


def _write(path: Path, data: str | bytes) -> Path:
    """``path`` replaced whole (a link placed at the name is replaced, not followed: common/fileio.py); an
    output that cannot be written is one line (UserError), not a traceback."""
    try:
        write_atomic(path, data)
    except OSError as exc:
        raise cannot_write(path, exc, "the result file") from None
    return path


def _xml(root: ET.Element) -> bytes:
    buf = io.BytesIO()
    ET.ElementTree(root).write(buf, encoding="utf-8", xml_declaration=True)
    return buf.getvalue()


def write_metrics(folder: Path, doc: dict[str, Any]) -> Path:
    """metrics.json with sorted keys."""
    return _write(folder / "metrics.json", json.dumps(doc, sort_keys=True, indent=2, default=float) + "\n")


@dataclass
class SuiteRun:
    """What one run's ``<testsuite>`` is made of (see :func:`junit_suite`)."""

    suite: str
    results: list[CheckResult]
    error: str | None
    wall_s: float
    not_valid: str | None = None
    properties: dict[str, str] = field(default_factory=dict)


def junit_suite(run: SuiteRun, always_run_case: bool = False) -> ET.Element:
    """One ``<testsuite>``: a test case per check of the scenario.

    A run that did not complete (``error``: the firmware died, the link broke,
    a stop signal) is one more case, ``run completes``, with an ``<error>``:
    the harness could not judge, which is not the firmware failing a check.
    A realtime run whose host missed its own schedule (``not_valid``) is a
    case ``host kept the real-time schedule`` with an ``<error>``. In both,
    the checks are ``<skipped>`` (their values stay in metrics.json): figures
    of a partial or invalid run say nothing about the claim.

    A check declared ``known`` that fails (``KNOWN``) is ``<skipped type="pytest.xfail" message="known
    deviation: docs/errata.md E9: ...">``, as pytest writes an xfail; one that holds (``XPASS``) is a
    ``<failure message="unexpected pass, remove `known` ...">``, as pytest's strict xfail fails.

    Every case has a ``time``: the checks take 0 s (they are judged on the
    recording after the run) and the run's wall time is on ``run completes``;
    with ``always_run_case`` that case is in every suite (passing when the run
    completed), so that the cases add up to the suite's time, as CI tools sum them.
    """
    judged = run.error is None and run.not_valid is None
    extra = [(name, why) for name, why in (("run completes", run.error),
                                           ("host kept the real-time schedule", run.not_valid)) if why]
    if always_run_case and run.error is None:
        extra.insert(0, ("run completes", None))
    failures = sum(r.fails for r in run.results) if judged else 0
    known = sum(r.verdict == KNOWN for r in run.results) if judged else 0
    ts = ET.Element("testsuite", name=run.suite, tests=str(len(run.results) + len(extra)), failures=str(failures),
                    errors=str(sum(why is not None for _, why in extra)),
                    skipped=str(known if judged else len(run.results)), time=f"{run.wall_s:.3f}")
    if run.properties:
        props = ET.SubElement(ts, "properties")
        for k, v in run.properties.items():
            ET.SubElement(props, "property", name=k, value=str(v))
    run_case_timed = any(name == "run completes" for name, _ in extra)
    for r in run.results:
        case = ET.SubElement(ts, "testcase", classname=run.suite, name=r.name, time="0.000")
        ET.SubElement(case, "system-out").text = f"{r.claim}\nmeasured {r.metric} = {r.measured}"
        measured = f"{r.metric} = {r.measured}, needs {r.compare} {r.threshold}"
        if not judged:
            ET.SubElement(case, "skipped", message=f"not judged: {run.error or run.not_valid}")
        elif r.verdict == KNOWN:  # pytest's xfail as JUnit has it: skipped, with the reason
            ET.SubElement(case, "skipped", type="pytest.xfail", message=f"{r.note}: {measured}")
        elif r.verdict == XPASS:  # strict xfail: the declaration is out of date, which fails
            ET.SubElement(case, "failure", message=f"{r.note}: {measured}")
        elif r.fails:
            ET.SubElement(case, "failure", message=measured)
    for name, why in extra:
        timed = name == "run completes" or not run_case_timed
        case = ET.SubElement(ts, "testcase", classname=run.suite, name=name,
                             time=f"{run.wall_s:.3f}" if timed else "0.000")
        if why is not None:
            ET.SubElement(case, "error", message=why)
    return ts


def write_junit(folder: Path, suite: str, results: list[CheckResult], error: str | None, wall_s: float,
                not_valid: str | None = None) -> Path:
    """``folder/junit.xml``: the run's :func:`junit_suite`."""
    return _write(folder / "junit.xml", _xml(junit_suite(SuiteRun(suite, results, error, wall_s, not_valid))))


def write_junit_suites(path: Path, name: str, runs: Iterable[SuiteRun]) -> Path:
    """``path``: one ``<testsuites>`` with a :func:`junit_suite` per run (each with its ``run completes`` case)."""
    suites = [junit_suite(r, always_run_case=True) for r in runs]
    root = ET.Element("testsuites", name=name, tests=str(sum(int(s.get("tests")) for s in suites)),
                      failures=str(sum(int(s.get("failures")) for s in suites)),
                      errors=str(sum(int(s.get("errors")) for s in suites)),
                      skipped=str(sum(int(s.get("skipped")) for s in suites)),
                      time=f"{sum(float(s.get('time')) for s in suites):.3f}")
    root.extend(suites)
    return _write(path, _xml(root))
