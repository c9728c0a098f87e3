"""Run folders are read and written without following links (issue 17).

Before: ``pipebot report`` followed symlinked images (``x.png -> /etc/passwd`` ended up inside report.html;
``-> /dev/zero`` was a MemoryError traceback), and a run wrote its files through symlinks placed in its
``-o`` folder. Now the report embeds regular files only (common/fileio.py ``read_regular``) and every file
of a run folder is created new or replaced whole (``open_new``, ``write_atomic``): the links' targets stay
as they were.
"""
from __future__ import annotations

import base64
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipebot.common import fileio
from pipebot.designer.design_file import canonical_json

CLI = [sys.executable, "-m", "pipebot.cli"]
TIMEOUT_S = 300.0
SECRET = "pipebot-test-secret: 3b7e1c\n" * 40
RUN_FILES = ("trajectories.csv", "can.log", "can.asc", "metrics.json", "junit.xml", "fig4.png", "report.html",
             "serial_frames.log")


def pipebot(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], cwd=cwd, capture_output=True, text=True, timeout=TIMEOUT_S)


@pytest.fixture(scope="module")
def design_args(paper_design, tmp_path_factory) -> list[str]:
    folder = tmp_path_factory.mktemp("design")
    (folder / "design.json").write_text(canonical_json(paper_design.doc))
    return ["--design", str(folder / "design.json"), "--build-dir", str(folder / "build")]


def hil(design_args: list[str], out: Path, cwd: Path) -> subprocess.CompletedProcess:
    return pipebot("hil", *design_args, "--transport", "serial", "--set", "duration_s=0.2", "-o", str(out), cwd=cwd)


@pytest.fixture(scope="module")
def run_folder(design_args, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run") / "run"
    proc = hil(design_args, out, out.parent)
    assert proc.returncode in (0, 1) and (out / "fig4.png").is_file(), proc.stderr[-2000:]
    return out


def test_report_embeds_no_file_a_link_points_to(run_folder, tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text(SECRET)
    (run_folder / "x.png").symlink_to(secret)
    (run_folder / "zero.png").symlink_to("/dev/zero")
    os.mkfifo(run_folder / "fifo.png")  # not a link: a FIFO, which would block a reader
    proc = pipebot("report", str(run_folder), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    for name in ("x.png", "zero.png", "fifo.png"):
        assert f"{run_folder / name} not shown" in proc.stderr
    page = (run_folder / "report.html").read_text()
    assert "pipebot-test-secret" not in page and base64.b64encode(SECRET.encode()).decode()[:40] not in page
    assert "fig4.png" in page  # the run's own figure is still there
    assert secret.read_text() == SECRET


@pytest.mark.parametrize("target", ["/dev/zero", "secret.json"])
def test_report_of_a_linked_metrics_file_is_one_line(target, tmp_path):
    secret = tmp_path / "secret.json"
    secret.write_text('{"scenario": "pipebot-test-secret", "checks": []}\n')  # a JSON object: it would be read
    folder = tmp_path / "copy"
    folder.mkdir()
    (folder / "metrics.json").symlink_to(tmp_path / target)
    proc = pipebot("report", str(folder), cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr
    assert not (folder / "report.html").exists()


def test_a_run_writes_through_no_link_placed_in_its_folder(design_args, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    targets = tmp_path / "targets"
    targets.mkdir()
    for name in RUN_FILES:
        (targets / name).write_text(f"untouched {name}\n")
        (out / name).symlink_to(targets / name)
    (targets / "hard").write_text("untouched hard link\n")
    os.unlink(out / "can.log")
    os.link(targets / "hard", out / "can.log")  # a hard link: the same inode, written to by a plain open("w")
    proc = hil(design_args, out, tmp_path)
    assert proc.returncode in (0, 1) and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    for name in RUN_FILES:
        assert (targets / name).read_text() == f"untouched {name}\n", name
        assert not (out / name).is_symlink() and (out / name).is_file(), name
    assert (targets / "hard").read_text() == "untouched hard link\n"
    assert (out / "trajectories.csv").read_text().startswith("t_s,")


def test_the_readers_and_writers_themselves(tmp_path):
    target = tmp_path / "target"
    target.write_text("target\n")
    link = tmp_path / "link"
    link.symlink_to(target)
    fileio.write_atomic(link, "new\n")
    assert target.read_text() == "target\n" and not link.is_symlink() and link.read_text() == "new\n"
    link.unlink()
    link.symlink_to(target)
    with fileio.open_new(link, "w") as f:
        f.write("streamed\n")
    assert target.read_text() == "target\n" and link.read_text() == "streamed\n"
    link.unlink()
    link.symlink_to(target)
    with pytest.raises(fileio.NotARegularFile, match="a symbolic link"):
        fileio.read_regular(link, 100)
    with pytest.raises(fileio.NotARegularFile, match="not a regular file"):
        fileio.read_regular(Path("/dev/zero"), 100)
    with pytest.raises(fileio.NotARegularFile, match="over the 3"):
        fileio.read_regular(target, 3)
    assert fileio.read_regular(target, 100) == b"target\n"
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary file left behind
