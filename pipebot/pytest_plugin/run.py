"""One ``pipebot_hil(...)`` call: the scenario built, the firmware chosen, the run made as ``pipebot hil`` makes it.

The run goes through :func:`pipebot.hil.runners.session.run`, the function ``pipebot hil`` calls, with the same
:class:`~pipebot.hil.runners.session.TransportOptions`, inside :func:`pipebot.hil.contract.interrupt.stop_on_signals` as
there: Ctrl-C or SIGTERM stops the firmware, writes the run folder and ends the session (Interrupted is a
KeyboardInterrupt).
"""
from __future__ import annotations

import contextlib
import dataclasses
import shutil
import threading
from dataclasses import fields
from pathlib import Path
from typing import Any, Mapping, Sequence

import pytest

from pipebot.designer.design import Design
from pipebot.common.errors import UserError
from pipebot.hil.results.run_folder import safe_slug
from pipebot.hil.robot.scenario import Scenario
from pipebot.hil.contract import interrupt
from pipebot.hil.runners.session import TransportOptions, run
from pipebot.pytest_plugin import scenario_args
from pipebot.pytest_plugin.firmware import Firmware, pil_missing
from pipebot.pytest_plugin.result import HilResult, from_run

_TRANSPORT_FIELDS = {f.name for f in fields(TransportOptions)} - {"transport"}
_RUN_KEYS = {"allow_hash_mismatch", "plot", "allow_error"}
_RUN_FILES = ("metrics.json", "trajectories.csv")


def _split(overrides: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """``overrides`` as (TransportOptions fields, run() keywords, scenario keys)."""
    opts = {k: v for k, v in overrides.items() if k in _TRANSPORT_FIELDS}
    run_kw = {k: v for k, v in overrides.items() if k in _RUN_KEYS}
    scenario = {k: v for k, v in overrides.items() if k not in opts and k not in run_kw}
    return opts, run_kw, scenario


def _fresh(folder: Path) -> Path:
    """``folder`` emptied when an earlier session left a run there (only a run folder: never another folder)."""
    if folder.is_dir() and any((folder / f).exists() for f in _RUN_FILES):
        shutil.rmtree(folder)
    return folder


def run_one(design: Design, firmware: Firmware, transport: str, scenario: str | Path | Mapping[str, Any] | Scenario,
            faults: Sequence[Mapping[str, Any]] | None, overrides: Mapping[str, Any], default_name: str,
            runs_dir: Path, index: int) -> HilResult:
    """Run ``scenario`` over ``transport`` into ``runs_dir/<index>-<scenario>-<transport>`` and read it back.

    A user's mistake (a bad scenario key, an option realtime cannot take) fails the test in one line; pil
    where its tools are missing is skipped; a run that stopped early (the firmware died, the link broke)
    fails the test with its run folder named, unless ``allow_error=True``.
    """
    opts_kw, run_kw, scenario_kw = _split(overrides)
    allow_error = bool(run_kw.pop("allow_error", False))
    if transport == "pil" and (missing := pil_missing()):
        pytest.skip(missing)
    try:
        sc = scenario_args.build(scenario, faults, scenario_kw, default_name)
        sc.periods(1.0 / float(design.doc["sampled"]["rate_hz"]))  # too few or too many steps: before a build
        art = firmware.artifacts(transport, core=opts_kw.get("core", "cortex-m3"))
        if transport == "socketcan":  # the can transport on SocketCAN: python-can's socketcan, the raw-socket driver
            opts_kw = {"can_interface": "socketcan", "can_channel": "vcan0", **opts_kw}
        opts = TransportOptions(transport="can" if transport == "socketcan" else transport, **opts_kw)
        folder = _fresh(runs_dir / f"{index}-{safe_slug(sc.name)}-{transport}")
        # signal handlers can be set from the main thread only (a test run in another thread keeps pytest's)
        main = threading.current_thread() is threading.main_thread()
        with interrupt.stop_on_signals() if main else contextlib.nullcontext():
            result = run(design.doc, sc, art, opts, folder, run_kw.get("allow_hash_mismatch", False),
                         plot=bool(run_kw.get("plot", False)), progress=False)
    except UserError as exc:
        mistake = str(exc)
    else:
        mistake = None
    if mistake is not None:  # outside the except block: the report is the line, not "during handling of ..."
        pytest.fail(mistake, pytrace=False)
    hil = from_run(result, sc, design.hash, art.generated / "pipebot.dbc")
    if hil.transport != transport:  # socketcan runs the can transport: report the name the test asked for
        hil = dataclasses.replace(hil, transport=transport)
    if hil.error and not allow_error:
        pytest.fail(f"{sc.name} over {transport}: {hil.error} (the run so far is in {folder}/)", pytrace=False)
    return hil
