"""The import budget: each command imports what it needs, not what another command needs.

Start-up time is mostly imports (python-control and scipy.signal ~1 s,
matplotlib ~0.4 s, numpy ~0.1 s), so the budget is checked as *which modules*
a command leaves in ``sys.modules``, in a fresh interpreter, not as a time
(benchmarks/bench_startup.py measures the times). Each command also has a
module it must import, so that a dump that missed the command's imports
would fail too.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from pipebot.designer.firmware_build import build_firmware
from pipebot.hil.links.firmware_proc import terminate
from pipebot import cli

TIMEOUT_S = 120.0

# Run ``pipebot ARGS...`` in this interpreter, then write sorted(sys.modules) to OUT.
# ``--preload MOD`` imports MOD first: a planted import, to show the check catches one.
WRAPPER = """
import json, sys
out, args = sys.argv[1], sys.argv[2:]
if args[:1] == ["--preload"]:
    __import__(args[1])
    args = args[2:]
from pipebot import cli
try:
    code = cli.main(args)
except SystemExit as exc:  # --version and --help leave through argparse
    code = exc.code
with open(out, "w") as f:
    json.dump({"code": code, "modules": sorted(sys.modules)}, f)
"""

HEAVY = ("control", "scipy", "matplotlib", "numpy", "can", "cantools", "jinja2", "serial")
"""What no command needs before it runs: the designer's numerics, the plots, the links, the templates."""


PARSER_HARNESS = frozenset({"pipebot.hil", "pipebot.hil.contract", "pipebot.hil.contract.transports",
                            "pipebot.hil.links", "pipebot.hil.links.can_hub", "pipebot.hil.links.can_hub.hub_options"})
"""What of the harness the command line's parser reads: the transports' list and the hub's options (each
imports nothing but argparse), and the docstring-only packages around them."""
HARNESS = "pipebot.hil"
"""The harness: forbidden to a command that does not run it, but for :data:`PARSER_HARNESS`."""


def forbidden_in(modules: list[str], forbidden: tuple[str, ...]) -> list[str]:
    """The modules that are, or are inside, one of the ``forbidden`` packages (the parser's harness allowed)."""
    return sorted(m for m in modules for f in forbidden if (m == f or m.startswith(f + "."))
                  and not (f == HARNESS and m in PARSER_HARNESS))


def imported_by(tmp_path: Path, *args: str, preload: str | None = None) -> dict:
    out = tmp_path / "modules.json"
    pre = ["--preload", preload] if preload else []
    subprocess.run([sys.executable, "-c", WRAPPER, str(out), *pre, *args], cwd=tmp_path, check=True,
                   timeout=TIMEOUT_S, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())


@pytest.fixture(scope="module")
def built(tmp_path_factory, paper_design):
    """A design.json and its firmware, so that ``pipebot hil`` finds everything up to date."""
    d = tmp_path_factory.mktemp("budget")
    (d / "design.json").write_text(json.dumps(paper_design.doc, sort_keys=True, indent=2) + "\n")
    build_firmware(paper_design.doc, d / "build", "gcc")
    return d


def test_version_imports_nothing_heavy_and_no_harness(tmp_path):
    r = imported_by(tmp_path, "--version")
    assert r["code"] == 0 and "pipebot.cli" in r["modules"]
    assert forbidden_in(r["modules"], HEAVY + (HARNESS, "pipebot.designer.config", "pipebot.designer.design")) == []


def test_a_planted_import_is_caught(tmp_path):
    """The check can fail: the same command with python-control imported first breaks the budget."""
    r = imported_by(tmp_path, "--version", preload="control")
    found = forbidden_in(r["modules"], HEAVY)
    assert "control" in found and "scipy.signal" in found


def test_presets_imports_the_config_but_not_the_numerics(tmp_path):
    r = imported_by(tmp_path, "presets")
    assert r["code"] == 0 and "pipebot.designer.config" in r["modules"]
    assert forbidden_in(r["modules"], ("control", "scipy", "matplotlib", "can", "cantools", "jinja2", "serial",
                                       HARNESS, "pipebot.designer.design", "pipebot.designer.lqr")) == []


def test_can_hub_help_imports_nothing_heavy(tmp_path):
    r = imported_by(tmp_path, "can-hub", "--help")
    assert r["code"] == 0
    assert forbidden_in(r["modules"], HEAVY + (HARNESS,)) == []


def test_a_started_can_hub_imports_the_hub_only(tmp_path):
    out = tmp_path / "modules.json"
    proc = subprocess.Popen([sys.executable, "-c", WRAPPER, str(out), "can-hub", "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        line = proc.stdout.readline()  # bounded: the hub prints it once listening, or exits
        assert line.startswith("can-hub listening on 127.0.0.1:"), line + proc.stderr.read()
    finally:
        terminate(proc, TIMEOUT_S)  # SIGTERM, then SIGKILL: bounded
    r = json.loads(out.read_text())
    assert r["code"] == 0 and "pipebot.hil.links.can_hub" in r["modules"]
    assert forbidden_in(r["modules"], HEAVY + ("pipebot.designer.config", "pipebot.hil.runners", "pipebot.hil.robot")) == []


def test_hil_over_sil_imports_neither_python_control_nor_scipy_nor_matplotlib(tmp_path, built):
    """The figure is drawn by a child process (hil.results.plots.FigureWorker): matplotlib is imported
    there, in parallel with the run, never in the command's own process."""
    r = imported_by(tmp_path, "hil", "--scenario", "paper-3", "--transport", "sil", "-o", str(tmp_path / "run"),
                    "--design", str(built / "design.json"), "--build-dir", str(built / "build"))
    # exit status 0 (paper-3's "torques converge within 0.02 s" is a known deviation, docs/errata.md E9); 2 would be an error
    assert r["code"] in (0, 1) and (tmp_path / "run" / "fig4.png").stat().st_size > 10_000
    assert {"pipebot.hil.runners.lockstep", "pipebot.hil.links.sil_link", "numpy", "cantools"} <= set(r["modules"])
    # the parser reads the hub's options (hil/links/can_hub/hub_options.py, argparse only), never the hub itself
    assert forbidden_in(r["modules"], ("control", "scipy", "matplotlib", "serial", "jinja2",
                                       "pipebot.hil.links.can_hub.server", "pipebot.hil.links.can_hub.serving_loop",
                                       "pipebot.hil.links.pil", "pipebot.designer.design", "pipebot.designer.lqr")) == []


def test_design_imports_the_numerics_and_no_harness(tmp_path):
    r = imported_by(tmp_path, "design", "-o", str(tmp_path / "build"))
    assert r["code"] == 0
    assert {"control", "scipy.signal", "pipebot.designer.lqr"} <= set(r["modules"])
    assert forbidden_in(r["modules"], (HARNESS, "can", "cantools", "jinja2", "serial")) == []


def _options(parser: argparse.ArgumentParser) -> list[tuple]:
    return [(a.option_strings, a.default, a.help, a.dest) for a in parser._actions if a.dest != "help"]


def test_pipebot_can_hub_takes_the_hubs_own_options():
    """``pipebot can-hub`` and ``python -m pipebot.hil.links.can_hub`` take the same options, declared once
    (hil/links/can_hub/hub_options.py, which imports only argparse: the parser does not import the hub)."""
    from pipebot.hil.links.can_hub.hub_options import add_arguments

    sub = next(a for a in cli.build_parser()._actions if a.dest == "command").choices["can-hub"]
    hub = argparse.ArgumentParser()
    add_arguments(hub)
    assert _options(sub) == _options(hub)
    for bad in ("70000", "-1", "http"):
        for parser in (sub, hub):
            with pytest.raises(SystemExit):
                parser.parse_args(["--port", bad])
    assert sub.parse_args(["--port", "0"]).port == hub.parse_args(["--port", "0"]).port == 0
