"""What ``pipebot_hil(...)`` returns: one run, read back from its run folder.

The run folder is the record (the same files as ``pipebot hil -o DIR`` writes); this object is a view of it
for assertions: the trajectory as numpy arrays with units, the metrics and checks, and the wire messages of
``can.log`` decoded with cantools against the design's generated DBC.
"""
from __future__ import annotations

import csv
import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipebot.hil.results.metrics import CheckResult
from pipebot.hil.robot.scenario import Scenario
from pipebot.hil.runners.session import RunResult

UNITS = {"s": "s", "mps": "m/s", "rad": "rad", "radps": "rad/s", "Nm": "N*m"}
"""Unit of a trajectories.csv column by its suffix (``phi_rad`` is in rad); the DBC's spelling (N*m)."""
TEXT_COLUMNS = ("firmware_state", "firmware_reason")


@dataclass(frozen=True)
class Frame:
    """One wire message the harness logged (``can.log``), decoded.

    ``t_s`` counts from the log's first message, which is the set-point sent at step 0 (so it is the run's
    time, as ``trajectory["t"]``); ``timestamp`` is the log's own. ``signals`` are physical values (cantools
    ``decode_message``; enumerated signals such as ``STATUS.STATE`` as their names); None, with ``error``
    saying why, for a message the DBC cannot decode (a corrupted frame of a fault scenario).
    """

    t_s: float
    timestamp: float
    can_id: int
    name: str | None
    direction: str
    """``to_firmware`` (the harness sent it) or ``from_firmware``."""
    data: bytes
    signals: dict[str, Any] | None
    error: str | None = None


def read_trajectory(folder: Path) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """``trajectories.csv`` as arrays keyed by signal (``t``, ``v``, ``phi``, ..., ``tau1``, ``v_ref``) and units.

    The numeric columns are float arrays named without their unit suffix (``phi_rad`` -> ``phi``, unit
    ``rad``); the firmware's state and reason are string arrays (unit ``""``).
    """
    with open(folder / "trajectories.csv", newline="") as f:
        rows = list(csv.reader(f))
    head, body = rows[0], rows[1:]
    traj: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    for i, col in enumerate(head):
        if col in TEXT_COLUMNS:
            traj[col], units[col] = np.array([r[i] for r in body], dtype=str), ""
            continue
        name, _, suffix = col.rpartition("_")
        if suffix not in UNITS:  # a column this version does not know: kept whole, unit unknown
            name, suffix = col, ""
        traj[name] = np.array([float(r[i]) for r in body], dtype=float)
        units[name] = UNITS.get(suffix, "")
    return traj, units


def read_frames(log: Path, dbc: Path) -> list[Frame]:
    """Every message of a candump log, decoded against ``dbc``; [] when there is no log."""
    if not log.exists():
        return []
    import can
    import cantools

    db = cantools.database.load_file(str(dbc))
    frames: list[Frame] = []
    t0 = None
    for m in can.CanutilsLogReader(str(log)):
        t0 = m.timestamp if t0 is None else t0
        data = bytes(m.data)
        name, signals, error = None, None, None
        try:
            message = db.get_message_by_frame_id(m.arbitration_id)
            name = message.name
            signals = dict(message.decode(data))
        except KeyError:
            error = f"id 0x{m.arbitration_id:X} is not in {dbc.name}"
        except (cantools.database.DecodeError, ValueError) as exc:
            error = f"{name}: {exc}"
        frames.append(Frame(round(m.timestamp - t0, 6), m.timestamp, m.arbitration_id, name,
                            "from_firmware" if m.is_rx else "to_firmware", data, signals, error))
    return frames


@dataclass(frozen=True)
class HilResult:
    """One ``pipebot_hil`` run.

    Attributes
    ----------
    trajectory : dict of str to ndarray
        One array per signal, one sample per control step: ``t`` (s), ``v``, ``v_ref`` (m/s), ``phi``,
        ``psi`` (rad), ``phidot``, ``psidot`` (rad/s), ``tau1``..``tau3`` (N*m, the command held from
        ``t`` on), ``firmware_state``, ``firmware_reason`` (names).
    units : dict of str to str
        The unit of each trajectory key (``units["phi"] == "rad"``).
    metrics : dict
        hil/results/metrics.py's metrics (``tau_peak_Nm``, ``v_settle_s``, ...) and, for a scenario with
        faults, hil/faults/fault_metrics.py's (their names: hil/contract/checks.py).
    checks : list of CheckResult
        The scenario's ``[[checks]]``, judged.
    folder : Path
        The run folder (trajectories.csv, can.log, can.asc, metrics.json, junit.xml).
    frames : list of Frame
        The wire messages of ``can.log``, decoded (on first use).
    """

    scenario: Scenario
    transport: str
    design_hash: str
    folder: Path
    trajectory: dict[str, np.ndarray]
    units: dict[str, str]
    metrics: dict[str, Any]
    checks: list[CheckResult]
    error: str | None
    """Why the run stopped early (the firmware died, the link broke); None for a complete run."""
    not_valid: str | None
    """Realtime only: why the host's timing makes the run's figures not stand for the firmware."""
    run: RunResult = field(repr=False)
    """What hil/runners/session.py returned (the firmware's counters, timing, link budget)."""
    dbc: Path = field(repr=False)
    """The generated DBC of the design the firmware was built from (what :attr:`frames` decodes with)."""

    @property
    def passed(self) -> bool:
        """The run completed and no check fails it: each PASS or KNOWN (a known deviation), none FAIL or XPASS
        (declared known, but it holds: remove ``known``), as ``pipebot hil`` judges (hil/contract/checks.py)."""
        return self.run.passed

    @property
    def failed_checks(self) -> list[CheckResult]:
        """The checks that fail the run: FAIL, and XPASS (an unexpected pass); a KNOWN one is not among them."""
        return [c for c in self.checks if c.fails]

    @property
    def known_checks(self) -> list[CheckResult]:
        """The checks that failed as declared ``known`` (KNOWN): reported, not failing."""
        return [c for c in self.checks if c.verdict == "KNOWN"]

    @functools.cached_property
    def frames(self) -> list[Frame]:
        """Every message of the run's ``can.log`` (every transport writes it), decoded; read on first use."""
        return read_frames(self.folder / "can.log", self.dbc)

    def messages(self, name: str) -> list[Frame]:
        """The frames of message ``name`` (``"TORQUE"``, ``"IMU"``, ...), in order."""
        return [f for f in self.frames if f.name == name]

    def compare(self, baseline: "HilResult | str | Path", tol: Any = None) -> Any:
        """``pipebot compare`` of this run against ``baseline`` (another result or a run folder): a
        :class:`pipebot.hil.results.compare_runs.Comparison` (pipebot/pytest_plugin/baseline.py)."""
        from pipebot.pytest_plugin.baseline import compare_results

        return compare_results(self, baseline, tol)

    def assert_matches(self, baseline: "HilResult | str | Path", tol: Any = None) -> Any:
        """Assert this run matches ``baseline`` (a run folder, or another result: another transport) within
        ``tol`` (None: exact; a TOML file as ``pipebot compare --tol``; or its tables as a dict); the
        AssertionError shows what differs (pipebot/pytest_plugin/baseline.py)."""
        __tracebackhide__ = True
        from pipebot.pytest_plugin.baseline import assert_matches

        return assert_matches(self, baseline, tol)

    def summary(self) -> str:
        """One line per failed check (for an assertion's message), or what stopped the run."""
        lines = [f"{self.scenario.name} over {self.transport}: run in {self.folder}"]
        if self.error:
            lines.append(f"  stopped: {self.error}")
        lines += [f"  {c.verdict} {c.name}: {c.metric} = {c.measured} (needs {c.compare} {c.threshold})"
                  + (f"; {c.note}" if c.note else "") for c in self.failed_checks]
        return "\n".join(lines)


def from_run(run: RunResult, scenario: Scenario, design_hash: str, dbc: Path) -> HilResult:
    """The result of a finished (or stopped) run, read from its folder."""
    traj, units = read_trajectory(run.folder)
    return HilResult(scenario, run.transport, design_hash, run.folder, traj, units, run.metrics, run.checks,
                     run.outcome.error, run.not_valid, run, dbc)
