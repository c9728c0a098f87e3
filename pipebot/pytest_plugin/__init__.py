"""pipebot's pytest plug-in: users' own HIL tests against the firmware (docs/plugin.md).

Registered as the ``pipebot`` entry point of group ``pytest11`` (pyproject.toml), so an installed pipebot
adds to every pytest session, like pytest-embedded's ``dut``:

- options ``--pipebot-config``/``--pipebot-preset``, ``--pipebot-transport``, ``--pipebot-cc``,
  ``--pipebot-out`` (:mod:`pipebot.pytest_plugin.options`);
- fixtures ``pipebot_design`` and ``pipebot_firmware`` (session), ``pipebot_transport`` and the factory
  ``pipebot_hil`` (per test);
- markers ``pipebot_transports`` and ``pipebot_skip_transports`` (:mod:`pipebot.pytest_plugin.transport_markers`);
- JUnit properties ``pipebot_design_hash`` and ``pipebot_transport`` on each test case that uses them.

Loading it costs next to nothing: the designer and the harness are imported by the fixtures, when a test
asks for them, not by a session that never does.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterator, Mapping, Sequence

import pytest

from pipebot.hil.contract.transports import ALL_TRANSPORTS
from pipebot.pytest_plugin import options as _options
from pipebot.pytest_plugin import transport_markers as _transports

if TYPE_CHECKING:
    from pipebot.designer.design import Design
    from pipebot.hil.robot.scenario import Scenario
    from pipebot.pytest_plugin.firmware import Firmware
    from pipebot.pytest_plugin.result import HilResult

_OPTIONS = pytest.StashKey[_options.PluginOptions]()


def pytest_addoption(parser: pytest.Parser) -> None:
    _options.add_options(parser)


def pytest_configure(config: pytest.Config) -> None:
    for text in _transports.MARKERS.values():
        config.addinivalue_line("markers", text)
    config.stash[_OPTIONS] = _options.read_options(config)


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    _transports.parametrize(metafunc, metafunc.config.stash[_OPTIONS].transports)


@pytest.hookimpl(hookwrapper=True)  # the old-style wrapper: also with the pluggy of pytest 7.4
def pytest_runtest_setup(item: pytest.Item) -> Iterator[None]:
    yield
    # after the fixtures are set up (also when one failed): the values this test case runs with. Written to
    # user_properties directly, not through record_property, which warns under the default xunit2 family
    # although it writes the same <property> elements.
    values = getattr(item, "funcargs", {})
    if "pipebot_design" in values:
        item.user_properties.append(("pipebot_design_hash", values["pipebot_design"].hash))
    if "pipebot_transport" in values:
        item.user_properties.append(("pipebot_transport", values["pipebot_transport"]))


def _fail_on_user_error(make: Callable[[], Any]) -> Any:
    """``make()``; a user's mistake in it (a design error, a missing compiler) fails the test as its one line."""
    from pipebot.common.errors import UserError

    try:
        return make()
    except UserError as exc:
        mistake = str(exc)
    pytest.fail(mistake, pytrace=False)  # outside the except block: no "during handling of ..." in the report


@pytest.fixture(scope="session")
def pipebot_out(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The plug-in's folder: ``build/`` (the firmware) and ``runs/`` (one folder per run) in it."""
    out = request.config.stash[_OPTIONS].out
    return out if out is not None else tmp_path_factory.getbasetemp() / "pipebot"


@pytest.fixture(scope="session")
def pipebot_design(request: pytest.FixtureRequest) -> Design:
    """The design of ``--pipebot-config FILE`` or ``--pipebot-preset NAME`` (default: paper), made once.

    A :class:`pipebot.designer.design.Design`: ``.doc`` is design.json (``doc["pid"]["torque_limit_Nm"]``, ...),
    ``.hash`` its design hash, ``.lqr.K`` the gain, ``.pid`` the discretized PID coefficients.
    """
    from pipebot.designer import config
    from pipebot.designer.design import make_design

    opts = request.config.stash[_OPTIONS]
    # a design error (Riccati, a rate too low for the loop) is the config's: one line
    return _fail_on_user_error(lambda: make_design(opts.loaded or config.load(preset=_options.DEFAULT_PRESET)))


@pytest.fixture(scope="session")
def pipebot_firmware(request: pytest.FixtureRequest, pipebot_design: Design, pipebot_out: Path) -> Firmware:
    """The firmware of the design, built into ``pipebot_out/build`` once per session (per compiler and target).

    ``.host(cc=None)`` the host program and SIL library (``--pipebot-cc``), ``.image(core)`` the Cortex-M
    image, ``.generated`` the generated headers and DBC. The host build is made here, so that a compiler
    error is each test's one-line error; the image on first use by a pil run.
    """
    from pipebot.pytest_plugin.firmware import Firmware

    fw = Firmware(pipebot_design.doc, pipebot_out / "build", request.config.stash[_OPTIONS].cc)
    _fail_on_user_error(fw.host)
    return fw


@pytest.fixture
def pipebot_transport(request: pytest.FixtureRequest) -> str:
    """The transport of this test case: one of ``--pipebot-transport`` (the test is parametrized over them).

    pil is skipped, saying which tool is missing, where QEMU or the ARM toolchain is not installed;
    socketcan where this kernel has no SocketCAN vcan0 (run pytest inside ``pipebot vcan --``).
    """
    transport = request.param  # every test that uses it is parametrized (pytest_generate_tests)
    if transport == "socketcan":
        from pipebot.hil.vcan import native

        here = native.probe(("vcan0",))
        if not here.ready:
            why = here.af_can_error or "no interface vcan0"
            pytest.skip(f"socketcan: {why}; run the tests inside `pipebot vcan -- pytest ...` (docs/ci.md)")
    if transport == "pil":
        from pipebot.pytest_plugin.firmware import pil_missing

        missing = pil_missing()
        if missing:
            pytest.skip(missing)
    return transport


@pytest.fixture
def pipebot_hil(request: pytest.FixtureRequest, pipebot_design: Design, pipebot_firmware: Firmware,
                pipebot_transport: str, pipebot_out: Path) -> Callable[..., HilResult]:
    """A factory: ``pipebot_hil(scenario="paper-3", transport=None, faults=None, **overrides)`` runs a scenario.

    It runs (in lockstep unless ``mode="realtime"``) through hil/runners/session.py's ``run``, as
    ``pipebot hil`` does, and returns a
    :class:`pipebot.pytest_plugin.result.HilResult`. ``transport`` defaults to this test case's
    ``pipebot_transport``. ``scenario`` is a built-in name, a TOML file, a dict of scenario keys or a
    Scenario; ``faults`` (``[[faults]]`` tables) are added to its own; ``overrides`` are scenario keys
    (``duration_s=1.0``, ``initial={"phi_deg": -10}``), transport options (``mode``, ``core``, ``port``,
    ``baud``, ``can_interface``, ``can_channel``, ``can_bitrate``, ``can_options``, ``start_firmware``,
    ``answer_timeout_s``) or ``plot=True`` (draw fig4.png), ``allow_hash_mismatch=True``,
    ``allow_error=True`` (return a run that stopped early instead of failing the test).
    """
    from pipebot.pytest_plugin.run import run_one
    from pipebot.hil.results.run_folder import safe_slug

    # runs/<test file>/<test case>/<n>-<scenario>-<transport>: one folder per call, never shared by two tests
    file = request.node.nodeid.split("::", 1)[0]
    runs_dir = pipebot_out / "runs" / safe_slug(file, 120) / safe_slug(request.node.name, 120)
    calls: list[str] = []

    def run(scenario: str | Path | Mapping[str, Any] | Scenario = "paper-3", transport: str | None = None,
            faults: Sequence[Mapping[str, Any]] | None = None, **overrides: Any) -> HilResult:
        transport = transport or pipebot_transport
        if transport not in ALL_TRANSPORTS:
            pytest.fail(f"pipebot_hil(transport={transport!r}): choose one of {', '.join(ALL_TRANSPORTS)}",
                        pytrace=False)
        if transport != pipebot_transport and ("pipebot_transport", transport) not in request.node.user_properties:
            request.node.user_properties.append(("pipebot_transport", transport))
        calls.append(transport)
        return run_one(pipebot_design, pipebot_firmware, transport, scenario, faults, overrides,
                       default_name=safe_slug(request.node.originalname), runs_dir=runs_dir, index=len(calls))

    return run
