"""The SocketCAN work of tests/test_vcan_box.py, started at the beginning of the session, waited for at its end.

Inside the user-mode Linux box everything waits on ptrace round trips, so the
box's pytest sessions (every test marked ``socketcan``; examples/ through the
plug-in over socketcan) take a minute or two of wall time while they use at
most one of the machine's cores. tests/conftest.py starts them here when the
session reaches the test files from :data:`START_AT` on, as a separate process,
and the tests of test_vcan_box.py
that read their results wait for it (bounded): the rest of the suite runs in
the meantime. Run alone (``pytest tests/test_vcan_box.py``), the same box is
started by the first test that needs it.

Firmware is built here first (tests/socketcan_env.py): compiling inside the
box is slow.
"""
from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

import ctools
from socketcan_env import BOX_PLUGIN_TRANSPORT, PREBUILT_ENV, prebuild

SOCKETCAN_TEST_FILES = ("tests/test_host_can.py", "tests/test_socketcan_hil.py")
BOX_TIMEOUT_S = 1200.0   # both sessions inside: about 2.5 min here
USES_IT = "box_session"  # the fixture of test_vcan_box.py that reads the results
START_AT = "test_f"      # the box starts with the first test file at or after this name (tests/conftest.py)
KEY: pytest.StashKey["BoxSession"] = pytest.StashKey()
CHECKED: pytest.StashKey[bool] = pytest.StashKey()   # whether conftest.py decided on starting it


@dataclass
class Inside:
    """What one pytest session inside the box left: its exit status and JUnit file."""

    returncode: int | None
    junit: Path
    output: str


class BoxSession:
    """``pipebot vcan -v -- sh -c '<two pytest sessions>'`` running in the background."""

    def __init__(self, paper_design) -> None:
        self.root = Path(tempfile.mkdtemp(prefix="pipebot-box-session-"))
        prebuild(paper_design, self.root / "prebuilt")
        # the plug-in builds the same design into --pipebot-out/build: the same build, already made here
        (self.root / "plugin").mkdir()
        (self.root / "plugin" / "build").symlink_to(self.root / "prebuilt" / "build")
        self.junit = {"socketcan": self.root / "socketcan.xml", "examples": self.root / "examples.xml"}
        self.rc = {k: self.root / f"{k}.rc" for k in self.junit}
        self.out = {k: self.root / f"{k}.out" for k in self.junit}
        py = shlex.quote(sys.executable)
        common = f"{py} -m pytest -p no:cacheprovider -o addopts= -q"
        socketcan = (f"{common} -m socketcan --junitxml={self.junit['socketcan']} --basetemp={self.root / 'bt1'} "
                     + " ".join(SOCKETCAN_TEST_FILES))
        # examples/ over socketcan only (sil and can run outside); make finds the firmware up to date
        examples = (f"{common} examples/ --pipebot-transport {BOX_PLUGIN_TRANSPORT} "
                    f"--pipebot-out={self.root / 'plugin'} --junitxml={self.junit['examples']} "
                    f"--basetemp={self.root / 'bt2'}")
        script = "; ".join(f"{cmd} > {self.out[k]} 2>&1; echo $? > {self.rc[k]}"
                           for k, cmd in (("socketcan", socketcan), ("examples", examples)))
        env = {**os.environ, PREBUILT_ENV: str(self.root / "prebuilt")}
        self.log = open(self.root / "box.log", "w+b")
        self.t0 = time.monotonic()
        self.proc = subprocess.Popen([sys.executable, "-m", "pipebot", "vcan", "-v", "--", "sh", "-c", script],
                                     cwd=ctools.REPO, env=env, stdout=self.log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL)

    def wait(self) -> str:
        """Until the box has finished (at most :data:`BOX_TIMEOUT_S` from its start); what ``pipebot vcan`` said."""
        try:
            self.proc.wait(timeout=max(1.0, BOX_TIMEOUT_S - (time.monotonic() - self.t0)))
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.log.seek(0)
        return self.log.read().decode(errors="replace")

    def inside(self, which: str) -> Inside:
        """The result of the ``socketcan`` or ``examples`` session inside the box (after :meth:`wait`)."""
        try:
            rc: int | None = int(self.rc[which].read_text().strip())
        except (OSError, ValueError):
            rc = None
        out = self.out[which].read_text(errors="replace") if self.out[which].exists() else ""
        return Inside(rc, self.junit[which], out)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.log.close()
        shutil.rmtree(self.root, ignore_errors=True)
