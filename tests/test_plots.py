"""hil/results/plots.py: Fig. 4 drawn here or by the figure process, and `pipebot hil --plots`."""
from __future__ import annotations

import io
import json
from dataclasses import replace

import pytest

from pipebot.designer.firmware_build import build_firmware
from pipebot.hil.results.plots import INSET_LABEL, FigureWorker, fig4, figure4
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.runners.session import TransportOptions, run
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
    from pipebot.hil.runners.run_folders import run_arrays

    sc = replace(scenarios.load("paper-3"), duration_s=0.3)
    folder = tmp_path_factory.mktemp("run")
    run(paper_design.doc, sc, built[1], TransportOptions("sil"), folder, plot=False)
    return run_arrays(folder)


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


def labels(axis) -> list[str]:
    """The legend's entries of a panel, as drawn."""
    return [t.get_text().replace("\n", " ") for t in axis.get_legend().get_texts()]  # long entries wrap


def checks_of(name: str):
    return scenarios.load(name).checks


def test_each_scenario_draws_its_own_checks_not_paper_3s_torque_claims(arrays):
    one = figure4([("paper-1", arrays)], arrays, "paper-1", checks_of("paper-1"))
    a, b, c, d = one.axes
    (inset,) = d.child_axes
    assert labels(a) == ["paper-1", "V_d", "check: velocity reaches V_d (< 0.5 s)"]
    assert labels(b) == ["paper-1", "check: phi stabilized (<= 1 s)"]
    assert labels(d) == ["tau1", "tau2", "tau3"]  # paper-1 has no torque check: none drawn
    assert not d.patches and not inset.patches
    three = figure4([("paper-3", arrays)], arrays, "paper-3", checks_of("paper-3"))
    d = three.axes[3]
    assert labels(d) == ["tau1", "tau2", "tau3", "check: initial torque near 12 N*m (between 10.8..13.2 N*m)",
                         "check: torques converge within 0.02 s (<= 0.02 s), known deviation",
                         "check: +-30 N*mm (torques converge to zero; torque fluctuation within 30 N*mm)"]
    bands = sorted(tuple(round(y) for y in p.get_path().get_extents(p.get_transform()).transformed(
        d.transData.inverted()).intervaly) for p in d.patches)
    assert bands == [(-30, 30), (10800, 13200)]
    # a fault scenario's checks are on fault metrics: nothing to draw on Fig. 4's panels
    fault = figure4([("imu-loss", arrays)], arrays, "imu-loss", checks_of("imu-loss"))
    assert all(not [x for x in labels(axis) if x.startswith("check")] for axis in fault.axes[:4])


def test_the_torque_band_is_readable_in_an_inset_at_its_own_scale(arrays):
    fig = figure4([("paper-3", arrays)], arrays, "paper-3", checks_of("paper-3"))
    d = fig.axes[3]
    (inset,) = d.child_axes
    assert inset.get_label() == INSET_LABEL and d.get_ylim()[1] > 11_000  # the main panel keeps Fig. 4(d)'s scale
    low, high = inset.get_ylim()
    assert -100 <= low < -30 and 30 < high <= 100  # the +-30 N*mm band fills a good part of it
    t = arrays["t_s"]
    tail = (t >= 0.025) & (t <= 0.1)
    for i in (1, 2, 3):  # every torque after the start transient is inside the inset, none clipped
        assert (abs(1e3 * arrays[f"tau{i}_Nm"][tail]) < high).all()
    assert [line.get_color() for line in inset.lines[:3]] == [line.get_color() for line in d.lines[:3]]
    fig.savefig(io.BytesIO(), format="png")  # it draws


def test_one_legend_entry_per_kind_of_line(arrays):
    runs = [(f"iteration {i} (sil)", arrays) for i in (1, 2, 3)] + [(f"iteration {i} (float)", arrays)
                                                                    for i in (1, 2, 3)]
    checks = [c for n in ("paper-1", "paper-2", "paper-3") for c in checks_of(n)]  # the same line three times
    fig = figure4(runs, arrays, "summary", checks)
    a, b = fig.axes[:2]
    assert labels(a).count("float model") == 1 and labels(a).count("V_d") == 1
    assert labels(b) == ["iteration 1 (sil)", "iteration 2 (sil)", "iteration 3 (sil)", "float model",
                         "check: phi stabilized (<= 1 s)"]
    for axis in fig.axes[:4]:
        assert len(labels(axis)) == len(set(labels(axis)))


def hil(built, folder, *extra: str) -> int:
    d, _ = built
    return cli.main(["hil", "--scenario", "paper-1", "--transport", "sil", "-o", str(folder),
                     "--design", str(d / "design.json"), "--build-dir", str(d / "build"), *extra])


def test_hil_draws_fig4_by_default_and_not_with_plots_none(built, tmp_path, capsys):
    assert hil(built, tmp_path / "default") == 0
    assert (tmp_path / "default" / "fig4.png").stat().st_size > 10_000
    # report.html, by the figure process, with the figure inline
    assert (tmp_path / "default" / "report.html").read_text().count('<img src="data:image/png;base64,') == 1
    assert hil(built, tmp_path / "default", "--plots", "none") == 0  # the same folder again
    assert not (tmp_path / "default" / "fig4.png").exists()  # not the earlier run's figure
    assert (tmp_path / "default" / "metrics.json").exists() and (tmp_path / "default" / "junit.xml").exists()
    assert "<img" not in (tmp_path / "default" / "report.html").read_text()  # written here, without a figure


def test_hil_plots_summary_is_not_a_choice(built, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        hil(built, tmp_path / "x", "--plots", "summary")
    assert exc.value.code == 2 and "--plots" in capsys.readouterr().err
