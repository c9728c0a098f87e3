"""Shared fixtures: the paper preset and its design (computed once per session).

Tests marked ``socketcan`` need SocketCAN with vcan0 up (tests/socketcan_env.py).
Where this kernel has none they are deselected here, not skipped: they run,
all of them, inside the user-mode Linux box that tests/box_session.py starts
once per session (under pytest-xdist, in the controller), and the summary says so.

Tests marked ``alone`` measure the wall clock (latency, real time, deadlines)
or load the CPU themselves: .ci/run runs them after the parallel part, in a
session of their own (docs/ci.md).
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

from pipebot.designer import config

if not os.environ.get("PIPEBOT_VCAN_BOX"):  # inside the box no property test runs, and every import is slow
    from hypothesis import HealthCheck, settings

    # Hypothesis's own timing checks measure the machine's load, not the code: its default deadline (200 ms
    # an example) and its too_slow health check fail property tests beside other work (two xdist workers, the
    # vcan box, a CI neighbour). Off for every test; a test's own @settings still sets the rest.
    settings.register_profile("pipebot", deadline=None, suppress_health_check=[HealthCheck.too_slow])
    settings.load_profile("pipebot")

_DESELECTED: list[str] = []
_DESELECTED_OUTPUT = "pipebot_deselected"  # the key of xdist's workeroutput that carries the line to the controller
_ROOT: pytest.StashKey[Path] = pytest.StashKey()


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "socketcan: needs SocketCAN with vcan0 up; runs inside the vcan box "
                                       "(tests/test_vcan_box.py) where this kernel has none")
    config.addinivalue_line("markers", "alone: measures the wall clock (latency, real time, a deadline) or loads "
                                       "the CPU itself; .ci/run runs these after the parallel part, one at a "
                                       "time and beside no other test (docs/ci.md)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    marked = [item for item in items if item.get_closest_marker("socketcan")]
    if not marked or os.environ.get("PIPEBOT_VCAN_BOX"):
        return
    from socketcan_env import socketcan_missing
    why = socketcan_missing()
    if why is None:
        return
    keep = [item for item in items if not item.get_closest_marker("socketcan")]
    config.hook.pytest_deselected(items=marked)
    items[:] = keep
    _DESELECTED.append(f"{len(marked)} SocketCAN tests deselected here ({why}): "
                       "tests/test_vcan_box.py runs them inside the vcan box")


def _box_wanted(session: pytest.Session) -> bool:
    import box_session

    return any(box_session.USES_IT in getattr(i, "fixturenames", ()) for i in session.items) and _box_can_run()


def _box_can_run() -> bool:
    if os.environ.get("PIPEBOT_VCAN_BOX"):
        return False
    from pipebot.hil.vcan import box
    try:
        box.find_tools()
    except Exception:  # noqa: BLE001 - the fixture says what is missing (and fails in CI)
        return False
    return True


def pytest_runtest_setup(item: pytest.Item) -> None:
    """In one process: start the vcan box's work beside the rest of the suite, once the session reaches
    box_session.START_AT (under xdist the controller starts it: pytest_xdist_node_collection_finished).

    Not at the very start: tests/test_cmsis_compare.py's QEMU console went silent in full runs, twice with
    the box booting beside it and once without (never alone; docs/ci.md), so the box keeps out of its way.
    Under xdist that file's QEMU tests are marked ``alone`` and run in a session of their own, after the box.
    """
    import box_session

    pconf = item.config
    if pconf.stash.get(box_session.CHECKED, False) or hasattr(pconf, "workerinput"):
        return  # decided already, or an xdist worker: there the controller starts the box
    if item.path.name < box_session.START_AT and box_session.USES_IT not in item.fixturenames:
        return
    pconf.stash[box_session.CHECKED] = True
    if _box_wanted(item.session):
        from pipebot.designer.design import make_design
        pconf.stash[box_session.KEY] = box_session.BoxSession(make_design(config.load(preset="paper")))


# ---- under pytest-xdist: the box runs once, in the controller ------------------------------------------------

@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node) -> None:
    """xdist's controller, for each worker: the folder where the box it may start leaves its results."""
    import box_session

    if _ROOT not in node.config.stash:
        node.config.stash[_ROOT] = Path(tempfile.mkdtemp(prefix="pipebot-box-session-"))
    node.workerinput[box_session.ROOT_INPUT] = str(node.config.stash[_ROOT])


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_node_collection_finished(node, ids: list[str]) -> None:
    """The controller, when the first worker has collected (before any test runs): start the box if one is read."""
    import box_session

    pconf = node.config
    if pconf.stash.get(box_session.CHECKED, False):
        return
    pconf.stash[box_session.CHECKED] = True
    if not box_session.USERS.isdisjoint(ids) and _box_can_run():
        pconf.stash[box_session.KEY] = box_session.BoxInBackground(pconf.stash[_ROOT])


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error) -> None:
    """The controller: the workers' deselection line, once (each worker collected the same tests)."""
    line = getattr(node, "workeroutput", {}).get(_DESELECTED_OUTPUT)
    if line and not _DESELECTED:
        _DESELECTED.extend(line)


def pytest_sessionfinish(session: pytest.Session) -> None:
    import box_session

    pconf = session.config
    if hasattr(pconf, "workeroutput"):
        pconf.workeroutput[_DESELECTED_OUTPUT] = list(_DESELECTED)
    started = pconf.stash.get(box_session.KEY, None)
    if started is not None:
        started.close()
    if _ROOT in pconf.stash:
        import shutil
        shutil.rmtree(pconf.stash[_ROOT], ignore_errors=True)


def pytest_terminal_summary(terminalreporter) -> None:
    for line in _DESELECTED:
        terminalreporter.write_line(line)


@pytest.fixture(scope="session")
def paper_config() -> config.Config:
    return config.load(preset="paper")


@pytest.fixture(scope="session")
def paper_design(paper_config):
    # Imported here, not at the top: control and scipy take 10 s to import inside the vcan box,
    # and the SocketCAN tests there load a design.json instead.
    from pipebot.designer.design import make_design
    return make_design(paper_config)
