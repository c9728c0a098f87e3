"""What every stage of the CMSIS-DSP comparison shares: its one-line error, its bounded tool runs, its folders."""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent.parent
HERE = REPO / "benchmarks" / "cmsis_dsp"
FIRMWARE = REPO / "firmware"
TOOL_TIMEOUT_S = 120.0


class BenchError(Exception):
    """A tool is missing or a stage failed: one line for the user."""


def run_tool(cmd: list[str], what: str, timeout: float = TOOL_TIMEOUT_S, ok: tuple[int, ...] = (0,), **kw) -> str:
    """``cmd``'s standard output; :class:`BenchError` naming ``what`` on a timeout or an exit status not in ``ok``."""
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)
    except subprocess.TimeoutExpired:
        raise BenchError(f"{what} took longer than {timeout:g} s") from None
    if res.returncode not in ok:
        tail = " | ".join((res.stderr or res.stdout).strip().splitlines()[-4:])
        raise BenchError(f"{what} failed: {tail}")
    return res.stdout


def clean_env() -> dict[str, str]:
    """The environment without the user's C flags: the comparison builds with the product's flags only."""
    return {k: v for k, v in os.environ.items() if k not in ("CFLAGS", "CPPFLAGS", "CM_CFLAGS")}
