"""metrics.json and junit.xml of a run."""
from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

from hil.results.metrics import CheckResult


def write_metrics(folder: Path, doc: dict[str, Any]) -> Path:
    """metrics.json with sorted keys."""
    path = folder / "metrics.json"
    path.write_text(json.dumps(doc, sort_keys=True, indent=2, default=float) + "\n")
    return path


def write_junit(folder: Path, suite: str, results: list[CheckResult], error: str | None, wall_s: float,
                not_valid: str | None = None) -> Path:
    """junit.xml: one test case per check of the scenario.

    A run that did not complete (``error``: the firmware died, the link broke,
    a stop signal) is one more case, ``run completes``, with an ``<error>``:
    the harness could not judge, which is not the firmware failing a check.
    A realtime run whose host missed its own schedule (``not_valid``) is a
    case ``host kept the real-time schedule`` with an ``<error>``. In both,
    the checks are ``<skipped>`` (their values stay in metrics.json): figures
    of a partial or invalid run say nothing about the claim.
    """
    judged = error is None and not_valid is None
    extra = [(name, why) for name, why in (("run completes", error), ("host kept the real-time schedule", not_valid))
             if why]
    failures = sum(not r.passed for r in results) if judged else 0
    ts = ET.Element("testsuite", name=suite, tests=str(len(results) + len(extra)), failures=str(failures),
                    errors=str(len(extra)), skipped=str(0 if judged else len(results)), time=f"{wall_s:.3f}")
    for r in results:
        case = ET.SubElement(ts, "testcase", classname=suite, name=r.name)
        ET.SubElement(case, "system-out").text = f"{r.claim}\nmeasured {r.metric} = {r.measured}"
        if not judged:
            ET.SubElement(case, "skipped", message=f"not judged: {error or not_valid}")
        elif not r.passed:
            ET.SubElement(case, "failure", message=f"{r.metric} = {r.measured}, needs {r.compare} {r.threshold}")
    for name, why in extra:
        case = ET.SubElement(ts, "testcase", classname=suite, name=name)
        ET.SubElement(case, "error", message=why)
    path = folder / "junit.xml"
    ET.ElementTree(ts).write(path, encoding="utf-8", xml_declaration=True)
    return path
