"""Shared fixtures: the paper preset and its design (computed once per session).

Tests marked ``socketcan`` need SocketCAN with vcan0 up (tests/socketcan_env.py).
Where this kernel has none they are deselected here, not skipped: they run,
all of them, inside the user-mode Linux box that tests/test_vcan_box.py
starts, and the summary says so.
"""
from __future__ import annotations

import os

import pytest

from pipebot.designer import config

_DESELECTED: list[str] = []


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "socketcan: needs SocketCAN with vcan0 up; runs inside the vcan box "
                                       "(tests/test_vcan_box.py) where this kernel has none")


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

    if os.environ.get("PIPEBOT_VCAN_BOX") or not any(box_session.USES_IT in getattr(i, "fixturenames", ())
                                                     for i in session.items):
        return False
    from pipebot.hil.vcan import box
    try:
        box.find_tools()
    except Exception:  # noqa: BLE001 - the fixture says what is missing (and fails in CI)
        return False
    return True


def pytest_runtest_setup(item: pytest.Item) -> None:
    """Start the vcan box's work beside the rest of the suite, once the session reaches box_session.START_AT.

    Not at the very start: tests/test_cmsis_compare.py's QEMU console went silent in full runs, twice with
    the box booting beside it and once without (never alone; docs/ci.md), so the box keeps out of its way.
    """
    import box_session

    pconf = item.config
    if pconf.stash.get(box_session.CHECKED, False):
        return
    if item.path.name < box_session.START_AT and box_session.USES_IT not in item.fixturenames:
        return
    pconf.stash[box_session.CHECKED] = True
    if _box_wanted(item.session):
        from pipebot.designer.design import make_design
        pconf.stash[box_session.KEY] = box_session.BoxSession(make_design(config.load(preset="paper")))


def pytest_sessionfinish(session: pytest.Session) -> None:
    import box_session

    started = session.config.stash.get(box_session.KEY, None)
    if started is not None:
        started.close()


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
