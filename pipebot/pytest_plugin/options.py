"""The plug-in's command-line options, and their values checked once at start-up.

A bad value ends the session before collection as one line (``pytest.UsageError``: pytest prints
``ERROR: ...`` and exits 4), the way ``pipebot`` itself refuses a bad flag.
"""
from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

# what --pipebot-transport takes: the transports and socketcan, the can transport over SocketCAN vcan0 (docs/ci.md:
# ``pipebot vcan -- pytest ...`` where the kernel has none); a module that imports nothing, so this one stays cheap
from pipebot.hil.contract.transports import ALL_TRANSPORTS

if TYPE_CHECKING:
    from pipebot.designer.config import Config

COMPILERS = ("gcc", "clang")
DEFAULT_PRESET = "paper"


@dataclass(frozen=True)
class PluginOptions:
    """The checked values of the ``--pipebot-*`` options."""

    transports: tuple[str, ...]
    cc: str
    out: Path | None
    """``--pipebot-out`` made absolute, or None: a folder under pytest's basetemp."""
    config_file: Path | None
    preset: str | None
    loaded: Config | None = None
    """The config, when ``--pipebot-config`` or ``--pipebot-preset`` named one (loaded at start-up so that a bad
    one is a usage error); None for the default preset, loaded by the first test that needs it."""


def add_options(parser: pytest.Parser) -> None:
    """Register the ``--pipebot-*`` options in their own ``pipebot`` group of ``pytest --help``."""
    g = parser.getgroup("pipebot", "pipebot HIL (fixtures pipebot_design, pipebot_firmware, pipebot_hil)")
    g.addoption("--pipebot-config", metavar="FILE", help="TOML design config (instead of --pipebot-preset)")
    g.addoption("--pipebot-preset", metavar="NAME",
                help=f"built-in design preset (default: {DEFAULT_PRESET}; see `pipebot presets`)")
    g.addoption("--pipebot-transport", metavar="LIST", default="sil",
                help=f"comma list of transports every pipebot_hil test runs over: {','.join(ALL_TRANSPORTS)} "
                     "(default: sil)")
    g.addoption("--pipebot-cc", metavar="CC", default="gcc",
                help=f"C compiler of the host firmware and SIL library: {' or '.join(COMPILERS)} (default: gcc)")
    g.addoption("--pipebot-out", metavar="DIR",
                help="where the firmware is built (DIR/build) and the runs go (DIR/runs) "
                     "(default: a folder pipebot/ under pytest's basetemp)")


def parse_transports(text: str) -> tuple[str, ...]:
    """``"sil,can"`` -> ``("sil", "can")``: known names, in the order given, each once.

    Raises
    ------
    pytest.UsageError
        An empty list or item, or a name that is not a transport.
    """
    items = [t.strip() for t in text.split(",")]
    if not text.strip() or "" in items:
        raise pytest.UsageError(f"--pipebot-transport {text!r}: give a comma list of {', '.join(ALL_TRANSPORTS)}")
    for t in items:
        if t not in ALL_TRANSPORTS:
            raise pytest.UsageError(f"--pipebot-transport {text}: {t!r} is not a transport; "
                                    f"choose from {', '.join(ALL_TRANSPORTS)}")
    return tuple(dict.fromkeys(items))


def read_options(config: pytest.Config) -> PluginOptions:
    """Check every ``--pipebot-*`` value; the config is loaded (and refused in one line) only when one is named.

    Raises
    ------
    pytest.UsageError
        One line naming the option and what to give instead.
    """
    transports = parse_transports(config.getoption("pipebot_transport"))
    cc = config.getoption("pipebot_cc")
    if cc not in COMPILERS:
        raise pytest.UsageError(f"--pipebot-cc {cc}: choose {' or '.join(COMPILERS)}")
    # a compiler asked for by name is looked for now (the default one when a test first needs the firmware:
    # a session of other tests must not fail for a compiler it never uses)
    if cc != COMPILERS[0] and shutil.which(cc) is None:
        raise pytest.UsageError(f"--pipebot-cc {cc}: {cc} is not installed (apt-get install {cc})")
    # paths as given, relative to the folder pytest was started in (it is the working folder here, at start-up)
    out_opt = config.getoption("pipebot_out")
    out = None
    if out_opt is not None:
        out = Path(out_opt).resolve()
        if out.exists() and not out.is_dir():
            raise pytest.UsageError(f"--pipebot-out {out_opt}: exists and is not a folder")
    file_opt, preset = config.getoption("pipebot_config"), config.getoption("pipebot_preset")
    if file_opt is not None and preset is not None:
        raise pytest.UsageError("--pipebot-config and --pipebot-preset: give one of them, not both")
    config_file = Path(file_opt) if file_opt is not None else None
    loaded = None
    if config_file is not None or preset is not None:
        from pipebot.designer import config as design_config  # numpy: only when a config is named
        from pipebot.common.errors import UserError

        try:
            loaded = design_config.load(config_file, preset)
        except UserError as exc:
            flag = f"--pipebot-config {file_opt}" if config_file is not None else f"--pipebot-preset {preset}"
            raise pytest.UsageError(f"{flag}: {exc}") from None
    return PluginOptions(transports, cc, out, config_file, preset, loaded)
