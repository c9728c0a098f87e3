"""pipebot reproduce: the claims table, computed end to end (sil only here; all transports in test_hil_run)."""
from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET

import pytest

import markdown_tables
from chromium import assert_renders, table as page_table
from pipebot.hil.results.markdown_table import md_row
from pipebot.hil.results.result_files import SuiteRun, junit_suite
from pipebot.hil.results.claims_table import TABLE_WIDTH, table_lines
from pipebot import cli


def reproduce(out, *args: str, terminal: bool = False) -> tuple[dict, list[str]]:
    """``pipebot reproduce --json ARGS -o OUT`` in this process: the table and the progress lines.

    ``terminal``: without ``--json``, as a user runs it: the table is read from OUT/reproduction.json, and
    the lines are all that was printed (progress, then the terminal table).
    """
    import contextlib
    import io
    buf, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        assert cli.main(["reproduce", *args, "-o", str(out), *([] if terminal else ["--json"])]) == 0
    if terminal:
        assert err.getvalue() == ""
        return json.loads((out / "reproduction.json").read_text()), buf.getvalue().splitlines()
    return json.loads(buf.getvalue()), err.getvalue().splitlines()


def progress(lines: list[str]) -> list[str]:
    """The per-run progress lines: ``paper-N over T: ...``."""
    return [line for line in lines if re.match(r"paper-\d over \w+: \d+ steps", line)]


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
    # the finding: wheel 3's torque is not inside the band by 0.02 s, declared a known deviation (errata E9)
    late = rows["paper-3: torques converge within 0.02 s"]
    assert late["verdict"] == "known deviation" and float(late["measured"]["sil"]) > 0.02
    assert late["known"].startswith("docs/errata.md E9") and late["verdicts"] == {"float model": "KNOWN", "sil": "KNOWN"}
    assert not late["fails"] and t["failing"] == []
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
    """As a user runs it: the terminal table, not --json."""
    out = tmp_path_factory.mktemp("repro-j2")
    return (*reproduce(out, "--transports", "sil,serial", "--plots", "none", "--jobs", "2", terminal=True), out)


def test_runs_in_parallel_give_the_same_table_and_progress_in_the_same_order(one_by_one_all_plots,
                                                                            parallel_no_plots, table):
    (t1, lines1, _), (t2, lines2, _) = one_by_one_all_plots, parallel_no_plots
    assert t1 == t2
    runs = [line.split(":")[0] for line in progress(lines2)]
    assert runs == [f"paper-{i} over {t}" for i in (1, 2, 3) for t in ("sil", "serial")]
    assert progress(lines1) == progress(lines2)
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


def test_a_second_call_clears_its_own_stale_runs_and_figures_and_leaves_the_rest(tmp_path):
    runs = tmp_path / "runs"
    for name, files in (("paper-1-sil", ["fig4.png"]), ("paper-2-pil", ["metrics.json", "fig4.png"]),
                        ("paper-1-serial", ["trajectories.csv"]), ("paper-3-pil", ["notes.txt"]),
                        ("my-notes", ["metrics.json"])):
        (runs / name).mkdir(parents=True)
        for f in files:
            (runs / name / f).write_bytes(b"from an earlier call")
    (tmp_path / "fig4.png").write_bytes(b"an older figure")
    t, lines = reproduce(tmp_path, "--transports", "sil", "--plots", "none")
    assert not list(tmp_path.rglob("fig4.png"))
    # runs of an earlier call's transports are gone; what is not recognisably this command's is left, and said so
    assert sorted(p.name for p in runs.iterdir()) == ["my-notes", "paper-1-sil", "paper-2-sil", "paper-3-pil",
                                                      "paper-3-sil"]
    assert [ln for ln in lines if ln.startswith(("removed", "left"))] == [
        f"removed 2 run folder(s) of an earlier call from {runs}/: paper-1-serial, paper-2-pil",
        f"left 2 entries in {runs}/ that are not this command's runs: my-notes, paper-3-pil"]
    # the table, the JUnit file and the report name this call's runs only
    assert t["runs"] == ["paper-1-sil", "paper-2-sil", "paper-3-sil"]
    suites = ET.parse(tmp_path / "junit.xml").getroot()
    assert [s.get("name") for s in suites] == ["paper-1.sil", "paper-2.sil", "paper-3.sil"]
    assert "my-notes" not in (tmp_path / "report.html").read_text()


def test_reproduction_md_parses_as_one_table_with_every_cell_in_its_column(table):
    """Read by a real Markdown parser: every row has the header's cells and its verdict, pipes in cells kept."""
    t, out = table
    (md,) = markdown_tables.tables((out / "reproduction.md").read_text())
    head, body = md[0], md[1:]
    assert head == ["claim", "paper", *t["columns"], "verdict"]
    assert all(len(row) == len(head) for row in body)
    assert [row[0] for row in body] == [r["claim"] for r in t["rows"]]
    assert [row[-1] for row in body] == [r["verdict"] + (f" ({r['known']})" if r["known"] else "") for r in t["rows"]]
    rows = {row[0]: row for row in body}
    assert rows["initial angles within +-25 deg are stabilized (Abstract)"][1] == "|phi0|, |psi0| up to 25 deg"
    # the parser would have lost that verdict: an unescaped pipe splits the row, the extra cells are dropped
    (raw,) = markdown_tables.tables("| claim | paper | verdict |\n|---|---|---|\n| x | |phi0| | holds |\n")
    assert raw[1] == ["x", "", "phi0"]
    (escaped,) = markdown_tables.tables(md_row(["claim", "paper", "verdict"]) + "\n|---|---|---|\n"
                                        + md_row(["x", "|phi0|", "holds"]) + "\n")
    assert escaped[1] == ["x", "|phi0|", "holds"]


def test_one_junit_file_has_a_suite_per_run_with_times_and_properties(table):
    t, out = table
    root = ET.parse(out / "junit.xml").getroot()
    assert root.tag == "testsuites"
    suites = list(root)
    assert [s.get("name") for s in suites] == [f"paper-{i}.sil" for i in (1, 2, 3)]
    for s in suites:
        props = {p.get("name"): p.get("value") for p in s.find("properties")}
        assert props["transport"] == "sil" and props["design_hash"] == t["design_hash"]
        metrics = json.loads((out / "runs" / props["run_folder"] / "metrics.json").read_text())
        cases = s.findall("testcase")
        assert len(cases) == int(s.get("tests")) == len(metrics["checks"]) + 1
        assert all(c.get("time") is not None for c in cases)
        (run,) = [c for c in cases if c.get("name") == "run completes"]
        assert float(run.get("time")) == pytest.approx(metrics["wall_s"], abs=1e-3) == float(s.get("time"))
        assert int(s.get("failures")) == sum(c["verdict"] in ("FAIL", "XPASS") for c in metrics["checks"]) == \
            sum(c.find("failure") is not None for c in cases)
    assert int(root.get("tests")) == sum(int(s.get("tests")) for s in suites)
    # paper-3: the torques do not converge within 0.02 s, a known deviation: skipped with its reason, as an xfail
    assert int(root.get("failures")) == 0 and int(root.get("skipped")) == 1
    (known,) = [c.find("skipped") for s in suites for c in s.findall("testcase") if c.find("skipped") is not None]
    assert known.get("type") == "pytest.xfail" and known.get("message").startswith("known deviation: docs/errata.md E9")


def test_a_harness_error_is_an_error_case_and_its_checks_are_skipped(table):
    from pipebot.hil.results.metrics import CheckResult

    check = CheckResult("phi stabilized", "claim", "phi_settle_s", "<=", 0.7, 1.0, True)
    suite = junit_suite(SuiteRun("paper-1.can", [check], "the firmware died", 0.25), always_run_case=True)
    (err,) = [c for c in suite if c.get("name") == "run completes"]
    assert err.find("error").get("message") == "the firmware died" and err.get("time") == "0.250"
    assert suite.get("errors") == "1" and suite.get("failures") == "0" and suite.get("skipped") == "1"
    assert suite.find("testcase").find("skipped") is not None


def test_the_terminal_table_fits_120_columns_and_wide_gives_one_column_per_transport(parallel_no_plots, table):
    t, lines, _ = parallel_no_plots
    shown = lines[lines.index("") + 1:]  # after the progress lines: the table
    assert shown[0].startswith("claim") and max(len(line) for line in shown) <= TABLE_WIDTH
    assert any("float=sil=serial: 0.068 ok" in line for line in shown)
    assert "torques bit-identical over sil, serial: paper-1, paper-2, paper-3" in shown
    # five firmware columns that agree (the lead's socketcan among them): still within 120 columns
    cols = ["sil", "serial", "can", "pil", "socketcan"]
    five = dict(table[0], columns=["float model", *cols], rows=[
        dict(r, measured={"float model": r["measured"]["float model"], **{c: r["measured"]["sil"] for c in cols}},
             passed={"float model": r["passed"]["float model"], **{c: r["passed"]["sil"] for c in cols}})
        for r in table[0]["rows"]])
    narrow, wide = table_lines(five), table_lines(five, wide=True)
    assert max(map(len, narrow)) <= TABLE_WIDTH < max(map(len, wide))
    assert wide[0].split() == ["claim", "paper", "float", "model", *cols, "verdict"]
    assert any(line.strip() == "sil=serial=can=pil=socketcan:" for line in narrow)  # too long for one line
    assert cli.build_parser().parse_args(["reproduce", "--wide"]).wide


def test_the_report_renders_with_the_claims_every_runs_figure_and_the_design(one_by_one_all_plots):
    t, _, out = one_by_one_all_plots
    facts = assert_renders(out / "report.html", images=1 + 6)  # the summary figure and each run's
    claims = page_table(facts, "claim")
    assert claims["head"] == ["claim", "paper", "float model", "sil", "serial", "verdict"]
    assert [r[0] for r in claims["rows"]] == [r["claim"] for r in t["rows"]]
    assert [r[-1] for r in claims["rows"]] == [r["verdict"] for r in t["rows"]]
    assert [r[0] for r in page_table(facts, "run")["rows"]] == t["runs"]
    assert ["design hash", t["design_hash"]] in page_table(facts, "what")["rows"]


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
    from pipebot.designer.firmware_build import build_firmware
    from pipebot.hil.contract.run_errors import HashMismatch
    from pipebot.hil.runners.run_pool import RunPool

    art = build_firmware(paper_design.doc, tmp_path / "build", "gcc")
    other = dict(paper_design.doc, design_hash="0" * 64)  # the firmware was built from another design
    with RunPool(jobs, other, art, tmp_path / "runs", False) as pool:
        pool.submit("paper-1", "sil")
        while not pool.done(("paper-1", "sil")):
            pool.wait_any()
        with pytest.raises(HashMismatch, match="the firmware reports design"):
            pool.result(("paper-1", "sil"))
