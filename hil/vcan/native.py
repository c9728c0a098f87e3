"""SocketCAN in this kernel: is it there, does the interface exist, can it be made."""
from __future__ import annotations

import os
import shutil
import socket
import subprocess
from dataclasses import dataclass
from pathlib import Path

# Bound on each of modprobe and ip (they answer in milliseconds).
TOOL_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class NativeCan:
    """What this kernel offers.

    Attributes
    ----------
    af_can_error : str or None
        Why ``socket(AF_CAN, SOCK_RAW, CAN_RAW)`` fails here, or None when it works.
    missing : tuple of str
        The requested interfaces that do not exist.
    """

    af_can_error: str | None
    missing: tuple[str, ...]

    @property
    def ready(self) -> bool:
        """SocketCAN works and every requested interface exists."""
        return self.af_can_error is None and not self.missing


def af_can_error() -> str | None:
    """Why a raw CAN socket cannot be opened in this kernel, or None when it can."""
    if not all(hasattr(socket, n) for n in ("AF_CAN", "SOCK_RAW", "CAN_RAW")):
        return "this Python has no AF_CAN"
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        return f"socket(AF_CAN) fails: {exc.strerror or exc}"
    return None


def interface_exists(name: str) -> bool:
    """True when the network interface ``name`` exists in this kernel."""
    try:
        socket.if_nametoindex(name)
    except OSError:
        return False
    return True


def probe(channels: tuple[str, ...]) -> NativeCan:
    """What this kernel offers for ``channels``."""
    err = af_can_error()
    return NativeCan(err, tuple(c for c in channels if err is not None or not interface_exists(c)))


def commands_to_create(channels: tuple[str, ...]) -> list[list[str]]:
    """The commands (as root) that load vcan and bring ``channels`` up."""
    cmds = [["modprobe", "vcan"]]
    for c in channels:
        cmds += [["ip", "link", "add", "dev", c, "type", "vcan"], ["ip", "link", "set", "up", c]]
    return cmds


def as_shell(cmds: list[list[str]], sudo: bool = True) -> str:
    """``cmds`` as one shell line a user can paste."""
    prefix = "sudo " if sudo else ""
    return " && ".join(prefix + " ".join(c) for c in cmds)


def create(channels: tuple[str, ...]) -> str | None:
    """Load vcan and create ``channels`` (needs root). Returns why it failed, or None."""
    if os.geteuid() != 0:
        return f"not root: run {as_shell(commands_to_create(channels))}"
    for tool in ("modprobe", "ip"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (apt-get install kmod iproute2)"
    for cmd in commands_to_create(channels):
        if cmd[0] == "modprobe" and Path("/sys/module/vcan").exists():
            continue  # loaded already (or built in): modprobe would look for its file for nothing
        if cmd[1] == "link" and cmd[2] == "add" and interface_exists(cmd[4]):
            continue
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=TOOL_TIMEOUT_S, check=False)
        except subprocess.TimeoutExpired:
            return f"{' '.join(cmd)} did not finish in {TOOL_TIMEOUT_S:g} s"
        if proc.returncode != 0:
            return f"{' '.join(cmd)} failed: {(proc.stderr.strip().splitlines() or ['exit ' + str(proc.returncode)])[-1]}"
    return None
