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


def write_junit(folder: Path, suite: str, results: list[CheckResult], error: str | None, wall_s: float) -> Path:
    """junit.xml: one test case per check of the scenario; a run error is one more, failed."""
    failures = sum(not r.passed for r in results) + (1 if error else 0)
    ts = ET.Element("testsuite", name=suite, tests=str(len(results) + (1 if error else 0)),
                    failures=str(failures), errors="0", time=f"{wall_s:.3f}")
    for r in results:
        case = ET.SubElement(ts, "testcase", classname=suite, name=r.name)
        ET.SubElement(case, "system-out").text = f"{r.claim}\nmeasured {r.metric} = {r.measured}"
        if not r.passed:
            ET.SubElement(case, "failure", message=f"{r.metric} = {r.measured}, needs {r.compare} {r.threshold}")
    if error:
        case = ET.SubElement(ts, "testcase", classname=suite, name="run completes")
        ET.SubElement(case, "failure", message=error)
    path = folder / "junit.xml"
    ET.ElementTree(ts).write(path, encoding="utf-8", xml_declaration=True)
    return path
