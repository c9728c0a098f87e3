"""Runs over real SocketCAN (vcan0): in this kernel where it has SocketCAN, else all in one vcan box.

``pipebot reproduce`` uses this for its ``socketcan`` column: the can
transport with python-can's ``socketcan`` interface and the host firmware
program's raw-socket driver. Where the kernel has no SocketCAN, the runs go
to one user-mode Linux box (hil/vcan/box.py), which sees the host's files:
it runs this module's ``main`` on the design and firmware already built,
writes ordinary run folders, and the results are read back from them
(:func:`load_result`). One box for all runs: its Python start and imports
(several seconds inside) are paid once.

Usage inside: ``python -m hil.runners.socketcan_runs DESIGN_JSON BUILD_DIR CHANNEL CC PLOT NAME=FOLDER ...``.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from pipebot.common.errors import UserError
from pipebot.hil.contract.transports import SOCKETCAN
from pipebot.hil.results.metrics import CheckResult
from pipebot.hil.contract.outcome import RunOutcome
from pipebot.hil.runners.session import RunResult, TransportOptions

TRANSPORT = SOCKETCAN
BOX_TIMEOUT_S = 1800.0


def way(channel: str = "vcan0") -> tuple[str | None, str]:
    """How SocketCAN runs can be had here: ("native" | "box" | None, one line saying why)."""
    from pipebot.hil.vcan import box, native

    here = native.probe((channel,))
    if here.ready:
        return "native", f"{channel} in this kernel"
    if here.af_can_error is None:
        return None, f"this kernel has SocketCAN but no {channel} ({native.as_shell(native.commands_to_create((channel,)))})"
    try:
        tools = box.find_tools()
    except UserError as exc:
        return None, f"no SocketCAN here ({here.af_can_error}) and {exc}"
    return "box", f"{channel} in a user-mode Linux {tools.version} box"


def options(channel: str = "vcan0") -> TransportOptions:
    """The can transport over SocketCAN ``channel``, the host program on its raw socket."""
    return TransportOptions("can", can_interface="socketcan", can_channel=channel)


def load_result(folder: Path) -> RunResult:
    """A finished run read back from its folder (metrics.json), as :func:`pipebot.hil.runners.session.run` returned it."""
    try:
        doc = json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError) as exc:
        raise UserError(f"{folder}: no run results ({exc})") from None
    checks = [CheckResult.from_dict(c) for c in doc.get("checks", [])]
    outcome = RunOutcome(steps_done=int(doc.get("steps") or 0), wall_s=float(doc.get("wall_s") or 0.0),
                         error=doc.get("error"), status=doc.get("firmware_status") or {},
                         counters=doc.get("firmware_counters") or {}, rejects=doc.get("firmware_rejects") or {},
                         sequence=doc.get("firmware_sequence") or {},
                         states_seen=list(doc.get("firmware_states_seen") or []),
                         firmware_hash32=doc.get("firmware_design_hash32"),
                         foreign_frames=int(doc.get("foreign_frames") or 0))
    return RunResult(folder, TRANSPORT, outcome, doc.get("metrics") or {}, checks, doc.get("link_budget") or [],
                     doc.get("timing") or {}, int(doc.get("steps_planned") or 0), doc.get("realtime_not_valid"))


def run_all(design_json: Path, build_dir: Path, runs: list[tuple[str, Path]], plot: bool,
            channel: str = "vcan0", cc: str = "gcc") -> dict[str, RunResult]:
    """Run each (scenario, folder) over SocketCAN ``channel``: here, or all in one box.

    A run that fails is in its result (``outcome.error``); a box that fails
    is a UserError naming what it said.
    """
    how, why = way(channel)
    if how is None:
        raise UserError(why)
    if how == "native":
        return _run_here(design_json, build_dir, runs, plot, channel, cc)
    from pipebot.hil.vcan import box

    argv = [sys.executable, "-m", "pipebot.hil.runners.socketcan_runs", str(design_json), str(build_dir), channel, cc,
            "plot" if plot else "none", *[f"{name}={folder}" for name, folder in runs]]
    for _, folder in runs:
        (folder / "metrics.json").unlink(missing_ok=True)
    sink = open("/dev/null", "wb")
    try:
        got = box.run_in_box(argv, (channel,), timeout_s=BOX_TIMEOUT_S, stdout=sink, stderr=sink)
    finally:
        sink.close()
    if got.error:
        raise UserError(f"the SocketCAN box: {got.error}")
    missing = [name for name, folder in runs if not (folder / "metrics.json").is_file()]
    if missing:
        raise UserError(f"the SocketCAN box ended ({got.returncode}) without results of {', '.join(missing)}")
    return {name: load_result(folder) for name, folder in runs}


def _run_here(design_json: Path, build_dir: Path, runs: list[tuple[str, Path]], plot: bool,
              channel: str, cc: str) -> dict[str, RunResult]:
    from pipebot.designer.design_file import load_design
    from pipebot.designer.firmware_build import build_firmware
    from pipebot.hil.robot import scenario as scenarios
    from pipebot.hil.runners.session import run

    doc: dict[str, Any] = load_design(design_json)
    art = build_firmware(doc, build_dir, cc, ("host", "sil"))   # up to date: make does nothing
    return {name: run(doc, scenarios.load(name), art, options(channel), folder, plot=plot, progress=False)
            for name, folder in runs}


def main(argv: list[str]) -> int:
    """Inside the box: run the given scenarios into their folders; 0 when every run completed."""
    design_json, build_dir, channel, cc, plot, *pairs = argv
    runs = [(p.split("=", 1)[0], Path(p.split("=", 1)[1])) for p in pairs]
    results = _run_here(Path(design_json), Path(build_dir), runs, plot == "plot", channel, cc)
    return 0 if all(r.outcome.error is None for r in results.values()) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
