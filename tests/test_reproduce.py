"""pipebot reproduce: the claims table, computed end to end (sil only here; all transports in test_hil_run)."""
from __future__ import annotations

import json

import pytest

from pipebot import cli


def reproduce(out, *args: str) -> tuple[dict, list[str]]:
    """``pipebot reproduce --json ARGS -o OUT`` in this process: the table and the progress lines."""
    import contextlib
    import io
    buf, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        assert cli.main(["reproduce", *args, "-o", str(out), "--json"]) == 0
    return json.loads(buf.getvalue()), err.getvalue().splitlines()


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    return reproduce(out, "--transports", "sil")[0], out


def test_every_claim_has_a_row_with_float_and_firmware_figures(table):
    t, _ = table
    claims = [r["claim"] for r in t["rows"]]
    assert claims[0].startswith("gain matrix K")
    for n in ("paper-1", "paper-2", "paper-3"):
        assert f"{n}: velocity reaches V_d" in claims and f"{n}: phi stabilized" in claims
    assert "paper-3: torques converge within 0.02 s" in claims
    for r in t["rows"]:
        assert set(r["measured"]) == {"float model", "sil"}


def test_verdicts_are_measured_not_typed(table):
    t, _ = table
    rows = {r["claim"]: r for r in t["rows"]}
    assert rows["gain matrix K (Section 5)"]["verdict"] == "holds"
    assert rows["paper-3: initial torque near 12 N*m"]["measured"]["sil"] == "11.06"
    # the finding: wheel 3's torque is not inside the band by 0.02 s
    late = rows["paper-3: torques converge within 0.02 s"]
    assert late["verdict"] == "does not hold" and float(late["measured"]["sil"]) > 0.02
    assert all(r["verdict"] == "holds" for c, r in rows.items() if "stabilized" in c)


def test_report_files(table):
    t, out = table
    md = (out / "reproduction.md").read_text()
    assert "| claim | paper | float model | sil | verdict |" in md and t["design_hash"][:16] in md
    assert (out / "fig4.png").stat().st_size > 20_000
    assert (out / "runs" / "paper-3-sil" / "junit.xml").exists()
    # --plots summary (the default): the report's figure, not one per run
    assert not (out / "runs" / "paper-3-sil" / "fig4.png").exists()


@pytest.fixture(scope="module")
def one_by_one_all_plots(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro-j1")
    return (*reproduce(out, "--transports", "sil,serial", "--plots", "all", "--jobs", "1"), out)


@pytest.fixture(scope="module")
def parallel_no_plots(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro-j2")
    return (*reproduce(out, "--transports", "sil,serial", "--plots", "none", "--jobs", "2"), out)


def test_runs_in_parallel_give_the_same_table_and_progress_in_the_same_order(one_by_one_all_plots,
                                                                            parallel_no_plots, table):
    (t1, lines1, _), (t2, lines2, _) = one_by_one_all_plots, parallel_no_plots
    assert t1 == t2
    runs = [line.split(":")[0] for line in lines2 if " over " in line]
    assert runs == [f"paper-{i} over {t}" for i in (1, 2, 3) for t in ("sil", "serial")]
    assert [line for line in lines1 if " over " in line] == [line for line in lines2 if " over " in line]
    # the sil column does not depend on which other transports ran beside it
    sil = {r["claim"]: r["measured"]["sil"] for r in table[0]["rows"]}
    assert sil == {r["claim"]: r["measured"]["sil"] for r in t2["rows"]}


def test_plots_all_draws_every_run_and_none_draws_nothing(one_by_one_all_plots, parallel_no_plots):
    *_, every = one_by_one_all_plots
    *_, nothing = parallel_no_plots
    runs = sorted(p.name for p in (every / "runs").iterdir())
    assert runs == sorted(p.name for p in (nothing / "runs").iterdir()) and len(runs) == 6
    assert all((every / "runs" / r / "fig4.png").stat().st_size > 10_000 for r in runs)
    assert (every / "fig4.png").stat().st_size > 20_000
    assert not list(nothing.rglob("fig4.png"))
    assert "](fig4.png)" in (every / "reproduction.md").read_text()
    assert "fig4.png" not in (nothing / "reproduction.md").read_text().replace("`--plots none`", "")


def test_plots_none_removes_the_figures_an_earlier_run_left(tmp_path):
    (tmp_path / "runs" / "paper-1-sil").mkdir(parents=True)
    for stale in (tmp_path / "fig4.png", tmp_path / "runs" / "paper-1-sil" / "fig4.png"):
        stale.write_bytes(b"an older figure")
    reproduce(tmp_path, "--transports", "sil", "--plots", "none")
    assert not list(tmp_path.rglob("fig4.png"))


@pytest.mark.parametrize("bad", [["--plots", "some"], ["--jobs", "0"], ["--jobs", "two"]])
def test_bad_plots_or_jobs_is_one_line(capsys, tmp_path, bad):
    with pytest.raises(SystemExit) as exc:
        cli.main(["reproduce", *bad, "-o", str(tmp_path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert bad[0] in err and "Traceback" not in err


def test_unknown_transport_is_one_line(capsys, tmp_path):
    assert cli.main(["reproduce", "--transports", "sil,carrier-pigeon", "-o", str(tmp_path)]) == 2
    assert "carrier-pigeon" in capsys.readouterr().err


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_run_that_stops_raises_its_error_here_with_one_or_two_jobs(paper_design, tmp_path, jobs):
    """A worker's exception reaches the caller as itself (the CLI prints it as one line), not as a pool error."""
    from designer.firmware_build import build_firmware
    from hil.runners.lockstep import HashMismatch
    from hil.runners.reproduce import RunPool

    art = build_firmware(paper_design.doc, tmp_path / "build", "gcc")
    other = dict(paper_design.doc, design_hash="0" * 64)  # the firmware was built from another design
    with RunPool(jobs, other, art, tmp_path / "runs", False) as pool:
        pool.submit("paper-1", "sil")
        while not pool.done(("paper-1", "sil")):
            pool.wait_any()
        with pytest.raises(HashMismatch, match="the firmware reports design"):
            pool.result(("paper-1", "sil"))
