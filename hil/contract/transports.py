"""The one list of the ways a run reaches the firmware (transports) and of the sweep's engines.

Every command, the pytest plug-in and the harness take their choices from here, in this order: the
order users see in ``--help``, in error messages and in ``pipebot reproduce``'s columns. This module
imports nothing (the plug-in's options read it in every pytest session, and the CLI's parser reads it
before any command runs: it must stay free).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # no import at run time (see above)
    from typing import Callable

TRANSPORTS = ("sil", "serial", "can", "pil")
"""What ``pipebot hil --transport`` takes: the firmware in-process (sil), the host program over a pty
(serial), the host program on a CAN bus (can), the Cortex-M image in QEMU over its UART (pil)."""

SOCKETCAN = "socketcan"
"""The can transport over SocketCAN vcan0 (python-can's ``socketcan`` interface): a column of ``pipebot
reproduce`` and a transport of the plug-in, run as ``can`` with that interface (hil/runners/socketcan_runs.py)."""

ALL_TRANSPORTS = (*TRANSPORTS, SOCKETCAN)
"""``pipebot reproduce``'s columns by default and what ``--pipebot-transport`` takes: :data:`TRANSPORTS`
then :data:`SOCKETCAN`."""

ENGINES = ("batch", *TRANSPORTS, "float")
"""What ``pipebot sweep --engine`` and a sweep spec's ``engine`` take: the batched C loop (bit-identical
to sil), one run per case over a transport, or the floating-point model (hil/sweep/engines.py)."""

PIL_TOOLS = (("qemu-system-arm", "qemu-system-arm"),
             ("arm-none-eabi-gcc", "gcc-arm-none-eabi libnewlib-arm-none-eabi"))
"""What the pil transport needs on PATH: (program, the apt packages that install it; the image links
newlib-nano's memcpy and memset: designer/firmware_build.py ``ARM_INSTALL``)."""


def pil_missing() -> str | None:
    """Why pil cannot run here (the tools not on PATH, and the one apt line that installs them), or None."""
    import shutil  # inside: this module imports nothing at its top (see the docstring)

    missing = [(tool, package) for tool, package in PIL_TOOLS if shutil.which(tool) is None]
    if not missing:
        return None
    tools = " and ".join(tool for tool, _ in missing)
    return (f"{tools} {'is' if len(missing) == 1 else 'are'} not installed "
            f"(apt-get install --no-install-recommends {' '.join(package for _, package in missing)})")


def choose(named: list[str] | tuple[str, ...] | None, default: list[str] | tuple[str, ...],
           why_not: Callable[[str], str | None]) -> tuple[list[str], list[str]]:
    """The transports a command runs: the one rule of ``--transports`` (``reproduce``, ``faults``).

    A transport the user named that cannot run here is an error: a CI job that asked for pil must not
    go green without it. Only the default set shrinks, with a note per transport left out.

    Parameters
    ----------
    named : list of str, or None
        What ``--transports`` named, in order; None when it was not given.
    default : list of str
        The command's default set, used when ``named`` is None.
    why_not : callable
        ``why_not(t)``: why transport ``t`` cannot run here (one line with what to install), or None.

    Returns
    -------
    (list of str, list of str)
        The transports to run, in order, and the notes (``"pil column left out: ..."``).

    Raises
    ------
    pipebot.common.errors.UserError
        A named transport cannot run: ``--transports sil,pil: pil needs ...; install it or leave pil out``.
    """
    from pipebot.common.errors import UserError  # inside: see the module's docstring

    if named is not None:
        for t in named:
            why = why_not(t)
            if why is not None:
                raise UserError(f"--transports {','.join(named)}: {t} cannot run here: {why}; "
                                f"install it, or leave {t} out")
        return list(named), []
    chosen, notes = [], []
    for t in default:
        why = why_not(t)
        if why is None:
            chosen.append(t)
        else:
            notes.append(f"{t} column left out: {why}")
    return chosen, notes
