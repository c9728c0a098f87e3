"""The one list of the ways a run reaches the firmware (transports) and of the sweep's engines.

Every command, the pytest plug-in and the harness take their choices from here, in this order: the
order users see in ``--help``, in error messages and in ``pipebot reproduce``'s columns. This module
imports nothing (the plug-in's options read it in every pytest session, and the CLI's parser reads it
before any command runs: it must stay free).
"""
from __future__ import annotations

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
