"""The SocketCAN work of tests/test_vcan_box.py, started early in the session, waited for at its end.

Inside the user-mode Linux box everything waits on ptrace round trips, so the
box's pytest sessions (every test marked ``socketcan``; examples/ through the
plug-in over socketcan) take a minute or two of wall time while they use at
most one of the machine's cores. They are started once per session, as a
separate process, and the rest of the suite runs in the meantime; the tests of
test_vcan_box.py that read their results (:data:`USERS`) wait for it (bounded):

- under pytest-xdist (``-n 2``, as .ci/run runs the suite), the controller
  starts it as soon as the workers have collected (tests/conftest.py): the
  controller runs no test, and each worker is a process of its own, so the box
  would otherwise run once per worker. The workers read its results from the
  folder the controller handed them (:data:`ROOT_INPUT`, :class:`BoxResults`);
- in one process (``pytest``), tests/conftest.py starts it when the session
  reaches the test files from :data:`START_AT` on;
- run alone (``pytest tests/test_vcan_box.py``), the first test that needs it
  starts it.

Firmware is built here first (tests/socketcan_env.py): compiling inside the
box is slow.
"""
from __future__ import annotations

import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import pytest

import ctools
from socketcan_env import BOX_PLUGIN_TRANSPORT, PREBUILT_ENV, prebuild

SOCKETCAN_TEST_FILES = ("tests/test_host_can.py", "tests/test_socketcan_hil.py")
BOX_TIMEOUT_S = 1200.0   # both sessions inside: about 2.5 min here
USES_IT = "box_session"  # the fixture of test_vcan_box.py that reads the results
# The tests that take that fixture, by node id: xdist's controller sees the ids its workers collected, not
# their fixtures (tests/test_vcan_box.py checks this list against the file).
USERS = frozenset({"tests/test_vcan_box.py::test_every_socketcan_test_passes_inside_the_box_none_skipped",
                   "tests/test_vcan_box.py::test_the_users_examples_pass_over_socketcan_inside_the_box"})
START_AT = "test_f"      # in one process, the box starts with the first test file at or after this name
ROOT_INPUT = "pipebot_box_root"  # the key of xdist's workerinput that names the controller's box folder
POLL_S = 0.5
KEY: pytest.StashKey["BoxResults"] = pytest.StashKey()
CHECKED: pytest.StashKey[bool] = pytest.StashKey()   # whether conftest.py decided on starting it


@dataclass
class Inside:
    """What one pytest session inside the box left: its exit status and JUnit file."""

    returncode: int | None
    junit: Path
    output: str


class BoxResults:
    """The box's files in ``root``: what every process of the session can read, xdist's workers included.

    ``box.log`` is what ``pipebot vcan`` said, ``box.done`` its exit status (written once it ended or was
    stopped), ``box.failed`` why the box could not be started; ``started`` is there from the decision on.
    """

    def __init__(self, root: Path) -> None:
        self.root = root
        self.junit = {"socketcan": root / "socketcan.xml", "examples": root / "examples.xml"}
        self.rc = {k: root / f"{k}.rc" for k in self.junit}
        self.out = {k: root / f"{k}.out" for k in self.junit}
        self.log_path, self.done, self.failed = root / "box.log", root / "box.done", root / "box.failed"
        self.started = root / "started"

    def wait(self) -> str:
        """Until the box has finished (the process that started it bounds it); what ``pipebot vcan`` said."""
        bound = BOX_TIMEOUT_S + 120.0
        end = time.monotonic() + bound
        while not self.done.exists() and time.monotonic() < end:
            time.sleep(POLL_S)
        if self.failed.exists():
            raise RuntimeError(f"the vcan box could not be started:\n{self.failed.read_text()}")
        said = self.log_path.read_text(errors="replace") if self.log_path.exists() else ""
        return said if self.done.exists() else said + f"\n(the box had not finished after {bound:g} s)"

    def inside(self, which: str) -> Inside:
        """The result of the ``socketcan`` or ``examples`` session inside the box (after :meth:`wait`)."""
        try:
            rc: int | None = int(self.rc[which].read_text().strip())
        except (OSError, ValueError):
            rc = None
        out = self.out[which].read_text(errors="replace") if self.out[which].exists() else ""
        return Inside(rc, self.junit[which], out)

    def close(self) -> None:
        """Nothing: the process that started the box stops it and removes its folder."""

    def _mark_done(self, status: str) -> None:
        tmp = self.done.with_suffix(".tmp")
        tmp.write_text(status)
        tmp.replace(self.done)  # atomic: a reader sees no half-written status


class BoxSession(BoxResults):
    """``pipebot vcan -v -- sh -c '<two pytest sessions>'`` running in the background, started here."""

    def __init__(self, paper_design, root: Path | None = None) -> None:
        super().__init__(root or Path(tempfile.mkdtemp(prefix="pipebot-box-session-")))
        self.started.touch()
        prebuild(paper_design, self.root / "prebuilt")
        # the plug-in builds the same design into --pipebot-out/build: the same build, already made here
        (self.root / "plugin").mkdir()
        (self.root / "plugin" / "build").symlink_to(self.root / "prebuilt" / "build")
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
        # No bytecode: the box's Python runs from the checkout (cwd) and would write __pycache__ into
        # templates/ and firmware/ while tests/test_build.py, beside it, checks that nothing does.
        env = {**os.environ, PREBUILT_ENV: str(self.root / "prebuilt"), "PYTHONDONTWRITEBYTECODE": "1"}
        self.log = open(self.log_path, "w+b")
        self.t0 = time.monotonic()
        self.proc = subprocess.Popen([sys.executable, "-m", "pipebot", "vcan", "-v", "--timeout", f"{BOX_TIMEOUT_S:g}",
                                      "--", "sh", "-c", script],
                                     cwd=ctools.REPO, env=env, stdout=self.log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL)

    def wait(self) -> str:
        """Until the box has finished (at most :data:`BOX_TIMEOUT_S` from its start); what ``pipebot vcan`` said."""
        try:
            self.proc.wait(timeout=max(1.0, BOX_TIMEOUT_S + 30.0 - (time.monotonic() - self.t0)))
        except subprocess.TimeoutExpired:
            self._stop()
        self._mark_done(str(self.proc.returncode))
        self.log.seek(0)
        return self.log.read().decode(errors="replace")

    def _stop(self) -> None:
        # SIGINT: pipebot vcan then stops the box's kernel and its processes (their own session) on its way out
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=15.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

    def close(self) -> None:
        if self.proc.poll() is None:
            self._stop()
        self.log.close()
        shutil.rmtree(self.root, ignore_errors=True)


class BoxInBackground(BoxResults):
    """The box xdist's controller starts: design and firmware built on a thread, so tests are handed out meanwhile."""

    def __init__(self, root: Path) -> None:
        super().__init__(root)
        self.started.touch()  # before any test runs: the workers find it (tests/test_vcan_box.py)
        self._lock = threading.Lock()
        self._stopping = False
        self._session: BoxSession | None = None
        self._thread = threading.Thread(target=self._run, name="vcan-box", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            from pipebot.designer import config
            from pipebot.designer.design import make_design
            design = make_design(config.load(preset="paper"))
            with self._lock:
                if self._stopping:
                    return
                self._session = BoxSession(design, self.root)
            self._session.wait()
        except BaseException:  # noqa: BLE001 - the waiting tests report it
            self.failed.write_text(traceback.format_exc())
            self._mark_done("failed")

    def wait(self) -> str:
        self._thread.join(BOX_TIMEOUT_S + 120.0)
        return super().wait()

    def close(self) -> None:
        with self._lock:
            self._stopping = True
        if self._session is not None:
            self._session.close()
        self._thread.join(30.0)
        shutil.rmtree(self.root, ignore_errors=True)


def for_this_process(config: pytest.Config) -> BoxResults | None:
    """The box this process started, or the one xdist's controller started for this worker; None if neither."""
    here = config.stash.get(KEY, None)
    if here is not None:
        return here
    root = getattr(config, "workerinput", {}).get(ROOT_INPUT)
    if root and (Path(root) / "started").exists():
        config.stash[KEY] = BoxResults(Path(root))
        return config.stash[KEY]
    return None
