"""hil/results/plots.py: Fig. 4 drawn here or by the figure process, and `pipebot hil --plots`."""
from __future__ import annotations

import json
from dataclasses import replace

import pytest

from designer.firmware_build import build_firmware
from hil.results.plots import FigureWorker, fig4
from hil.robot import scenario as scenarios
from hil.runners.session import TransportOptions, run
from pipebot import cli


@pytest.fixture(scope="module")
def built(tmp_path_factory, paper_design):
    d = tmp_path_factory.mktemp("plots")
    (d / "design.json").write_text(json.dumps(paper_design.doc, sort_keys=True, indent=2) + "\n")
    art = build_firmware(paper_design.doc, d / "build", "gcc")
    return d, art


@pytest.fixture(scope="module")
def arrays(built, paper_design, tmp_path_factory):
    """A short sil run's trajectory (0.3 s of paper-3), as fig4 receives it."""
    from hil.runners.reproduce import _arrays

    sc = replace(scenarios.load("paper-3"), duration_s=0.3)
    folder = tmp_path_factory.mktemp("run")
    run(paper_design.doc, sc, built[1], TransportOptions("sil"), folder, plot=False)
    return _arrays(folder)


def test_the_figure_process_draws_the_same_png_as_this_process(arrays, tmp_path):
    here = fig4([("paper-3", arrays)], arrays, tmp_path / "here.png", "title")
    with FigureWorker() as worker:
        there = worker.fig4([("paper-3", arrays)], arrays, tmp_path / "there.png", "title")
    assert there == tmp_path / "there.png"
    assert here.read_bytes() == there.read_bytes() and len(here.read_bytes()) > 10_000


def test_a_failing_figure_is_one_error_naming_the_cause(arrays, tmp_path):
    with FigureWorker() as worker:
        with pytest.raises(RuntimeError, match="KeyError: 't_s'"):
            worker.fig4([("broken", {})], arrays, tmp_path / "x.png")
        # the process survives a failed figure and draws the next one
        assert worker.fig4([("paper-3", arrays)], None, tmp_path / "y.png").stat().st_size > 10_000


def test_the_figure_process_is_gone_after_the_block(arrays):
    with FigureWorker() as worker:
        proc = worker._proc
        assert proc.is_alive()
    assert not proc.is_alive() and proc.exitcode == 0


def hil(built, folder, *extra: str) -> int:
    d, _ = built
    return cli.main(["hil", "--scenario", "paper-1", "--transport", "sil", "-o", str(folder),
                     "--design", str(d / "design.json"), "--build-dir", str(d / "build"), *extra])


def test_hil_draws_fig4_by_default_and_not_with_plots_none(built, tmp_path, capsys):
    assert hil(built, tmp_path / "default") == 0
    assert (tmp_path / "default" / "fig4.png").stat().st_size > 10_000
    assert hil(built, tmp_path / "default", "--plots", "none") == 0  # the same folder again
    assert not (tmp_path / "default" / "fig4.png").exists()  # not the earlier run's figure
    assert (tmp_path / "default" / "metrics.json").exists() and (tmp_path / "default" / "junit.xml").exists()


def test_hil_plots_summary_is_not_a_choice(built, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        hil(built, tmp_path / "x", "--plots", "summary")
    assert exc.value.code == 2 and "--plots" in capsys.readouterr().err
