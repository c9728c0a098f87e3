"""The files that give a run's verdict: its metrics.json and junit.xml, and the combined junit.xml of many runs."""
from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from pipebot.hil.results.metrics import CheckResult


def write_metrics(folder: Path, doc: dict[str, Any]) -> Path:
    """metrics.json with sorted keys."""
    path = folder / "metrics.json"
    path.write_text(json.dumps(doc, sort_keys=True, indent=2, default=float) + "\n")
    return path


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
    failures = sum(not r.passed for r in run.results) if judged else 0
    ts = ET.Element("testsuite", name=run.suite, tests=str(len(run.results) + len(extra)), failures=str(failures),
                    errors=str(sum(why is not None for _, why in extra)),
                    skipped=str(0 if judged else len(run.results)), time=f"{run.wall_s:.3f}")
    if run.properties:
        props = ET.SubElement(ts, "properties")
        for k, v in run.properties.items():
            ET.SubElement(props, "property", name=k, value=str(v))
    run_case_timed = any(name == "run completes" for name, _ in extra)
    for r in run.results:
        case = ET.SubElement(ts, "testcase", classname=run.suite, name=r.name, time="0.000")
        ET.SubElement(case, "system-out").text = f"{r.claim}\nmeasured {r.metric} = {r.measured}"
        if not judged:
            ET.SubElement(case, "skipped", message=f"not judged: {run.error or run.not_valid}")
        elif not r.passed:
            ET.SubElement(case, "failure", message=f"{r.metric} = {r.measured}, needs {r.compare} {r.threshold}")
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
    path = folder / "junit.xml"
    ET.ElementTree(junit_suite(SuiteRun(suite, results, error, wall_s, not_valid))).write(
        path, encoding="utf-8", xml_declaration=True)
    return path


def write_junit_suites(path: Path, name: str, runs: Iterable[SuiteRun]) -> Path:
    """``path``: one ``<testsuites>`` with a :func:`junit_suite` per run (each with its ``run completes`` case)."""
    suites = [junit_suite(r, always_run_case=True) for r in runs]
    root = ET.Element("testsuites", name=name, tests=str(sum(int(s.get("tests")) for s in suites)),
                      failures=str(sum(int(s.get("failures")) for s in suites)),
                      errors=str(sum(int(s.get("errors")) for s in suites)),
                      skipped=str(sum(int(s.get("skipped")) for s in suites)),
                      time=f"{sum(float(s.get('time')) for s in suites):.3f}")
    root.extend(suites)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return path
