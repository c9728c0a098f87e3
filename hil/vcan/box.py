"""A command run inside a user-mode Linux kernel with SocketCAN and ``vcan0`` up.

Debian's ``user-mode-linux`` package is a Linux kernel that runs as an
ordinary process, with its CAN modules (``can``, ``can_raw``, ``can_bcm``,
``vcan``) shipped under ``/usr/lib/uml/modules/<version>/``. Booted on the
host's own root file system through hostfs (``rootfstype=hostfs rootflags=/``),
its first process is a shell script written here (:func:`init_script`) that
mounts /proc, /sys, /dev, loads those modules, creates the vcan interfaces,
changes to the caller's folder, sets the caller's environment, runs the
command, writes its exit status to a file on the host, and powers the box off.

The box's console carries the command's standard output (UML's ``con0`` on
this process's pipe) and its second console its standard error (``con1``);
markers with a random token around the command let everything the kernel
prints before and after it be kept out of the caller's output (and shown
only when the box fails).

Figures (this project's machines, see docs/ci.md): boot to command about
1.1 s with the raid6 benchmark skipped (``initcall_blacklist``); one CPU
inside; ASan programs do not run inside.
"""
from __future__ import annotations

import os
import re
import secrets
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from pipebot.common.child_process import die_with_parent, watch_group
from pipebot.common.errors import UserError

UML_MODULES = Path("/usr/lib/uml/modules")
# The packages the box needs, as one line a user can paste (docs/ci.md).
APT_LINE = "apt-get install --no-install-recommends user-mode-linux kmod iproute2"
# Modules loaded before the command (vcan pulls nothing; can_raw and can_bcm need can).
MODULES = ("can", "can_raw", "can_bcm", "vcan")
DEFAULT_MEM = "1024M"
DEFAULT_TIMEOUT_S = 3600.0
BOOT_TIMEOUT_S = 60.0          # kernel start to the command's first line: about 1.1 s here
VERSION_TIMEOUT_S = 10.0
SHIM_BUILD_TIMEOUT_S = 60.0
# The exit status when the box itself failed (as `env` and `docker run` use 125).
BOX_FAILED = 125
TIMED_OUT = 124
_ENV_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
# Variables of the host process that mean nothing, or harm, inside the box.
_NOT_PASSED = frozenset({"LD_PRELOAD"})


@dataclass(frozen=True)
class BoxTools:
    """What the box is made of, found on this machine."""

    kernel: Path
    version: str
    modules: Path
    shim_source: Path


@dataclass(frozen=True)
class BoxResult:
    """How a command in the box ended.

    Attributes
    ----------
    returncode : int
        The command's exit status; 124 when it ran past its timeout, 125 when
        the box failed before the command finished.
    boot_s : float or None
        Seconds from starting the kernel to the command's start (None if never).
    wall_s : float
        Seconds from starting the kernel to its exit.
    error : str or None
        One line saying what went wrong with the box (not with the command).
    """

    returncode: int
    boot_s: float | None
    wall_s: float
    error: str | None = None


def find_tools() -> BoxTools:
    """The UML kernel, its version and module folder, or a UserError saying what to install."""
    missing = [tool for tool in ("linux", "modprobe", "ip") if _which(tool) is None]
    if missing:
        raise UserError(f"the SocketCAN box needs {', '.join(missing)}, not found: {APT_LINE}")
    kernel = Path(_which("linux") or "linux")
    try:
        proc = subprocess.run([str(kernel), "--version"], capture_output=True, text=True,
                              timeout=VERSION_TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired:
        raise UserError(f"{kernel} --version did not answer in {VERSION_TIMEOUT_S:g} s") from None
    version = proc.stdout.strip().splitlines()[0] if proc.stdout.strip() else ""
    modules = UML_MODULES / version
    if not version or not (modules / "kernel" / "drivers" / "net" / "can" / "vcan.ko").exists():
        found = sorted(p.name for p in UML_MODULES.glob("*")) if UML_MODULES.exists() else []
        raise UserError(f"{kernel} is not Debian's user-mode-linux with CAN modules (version {version!r}, "
                        f"modules for {found or 'none'} in {UML_MODULES}): {APT_LINE}")
    return BoxTools(kernel, version, modules, Path(__file__).with_name("xsave_shim.c"))


def _which(tool: str) -> str | None:
    # modprobe and ip live in /usr/sbin, which a non-root PATH may lack.
    return shutil.which(tool) or shutil.which(tool, path="/usr/local/sbin:/usr/sbin:/sbin")


def build_shim(tools: BoxTools, folder: Path, cc: str = "gcc") -> Path | None:
    """Compile the ptrace XSAVE shim (xsave_shim.c) into ``folder``; None when no compiler builds it.

    Without it, a CPU whose XSAVE area is larger than UML's buffer (AMX) panics
    the box at its first process; elsewhere the shim changes nothing.
    """
    if shutil.which(cc) is None:
        return None
    out = folder / "pipebot-xsave-shim.so"
    try:
        proc = subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", str(out), str(tools.shim_source), "-ldl"],
                              capture_output=True, text=True, timeout=SHIM_BUILD_TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired:
        return None
    return out if proc.returncode == 0 else None


def init_script(argv: list[str], cwd: Path, env: dict[str, str], channels: tuple[str, ...], modroot: Path,
                status: Path, token: str, ttys: bool = False) -> str:
    """The box's first process: set up SocketCAN, run ``argv`` in ``cwd`` with ``env``, report its status.

    ``ttys``: the command's standard output and error are the box's consoles
    (terminals, as the caller's are); else pipes, as the caller's are, so a
    program that colours or line-buffers a terminal behaves as it would here.
    """
    q = shlex.quote
    lines = [
        "#!/bin/sh",
        "# Written by pipebot vcan (hil/vcan/box.py); the box's PID 1.",
        "export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
        f"status={q(str(status))}",
        "fail() { echo \"pipebot vcan box: $1\" >&2; echo 125 > \"$status\"; echo o > /proc/sysrq-trigger; sleep 30; }",
        "mount -t proc proc /proc || fail 'cannot mount /proc'",
        # The kernel may have mounted some of these itself (devtmpfs.mount=1).
        "mounted() { grep -q \" $1 $2 \" /proc/mounts; }",
        "mounted /sys sysfs || mount -t sysfs sysfs /sys || fail 'cannot mount /sys'",
        "mounted /dev devtmpfs || mount -t devtmpfs devtmpfs /dev || fail 'cannot mount /dev'",
        "mkdir -p /dev/pts /dev/shm || fail 'cannot make /dev/pts and /dev/shm'",
        "mounted /dev/pts devpts || mount -t devpts devpts /dev/pts || fail 'cannot mount /dev/pts'",
        "mounted /dev/shm tmpfs || mount -t tmpfs tmpfs /dev/shm || fail 'cannot mount /dev/shm'",
        "echo 1 > /proc/sys/kernel/printk",          # kernel messages stay out of the command's output
        "stty -F /dev/console -onlcr 2>/dev/null; stty -F /dev/tty1 -onlcr 2>/dev/null",  # \n, not \r\n
        "exec 2>/dev/tty1",
        f"modprobe -d {q(str(modroot))} -a {' '.join(MODULES)} || fail 'cannot load the CAN modules'",
        "ip link set lo up || fail 'cannot bring lo up'",
    ]
    for ch in channels:
        lines.append(f"ip link add dev {q(ch)} type vcan && ip link set up {q(ch)} || fail 'cannot create {ch}'")
    lines.append(f"cd {q(str(cwd))} || fail 'cannot enter {cwd}'")
    for key, value in sorted(env.items()):
        if _ENV_NAME.match(key) and key not in _NOT_PASSED:
            lines.append(f"export {key}={q(value)}")
    lines += [
        "export PIPEBOT_VCAN_BOX=1",
        f"echo '@@pipebot-vcan-start-{token}@@'; echo '@@pipebot-vcan-start-{token}@@' >&2",
        *([" ".join(q(a) for a in argv) + " </dev/null", "rc=$?"] if ttys else [
            f"{{ {{ {' '.join(q(a) for a in argv)} </dev/null; echo $? > \"$status.cmd\"; }} 2>&1 1>&3 3>&- "
            "| cat >&2; } 3>&1 | cat",
            "rc=$(cat \"$status.cmd\" 2>/dev/null || echo 125)"]),
        f"echo '@@pipebot-vcan-end-{token}@@'; echo '@@pipebot-vcan-end-{token}@@' >&2",
        "echo $rc > \"$status\"",
        "echo o > /proc/sysrq-trigger",  # power off now: PID 1 must not exit (that panics the kernel)
        "sleep 30",
    ]
    return "\n".join(lines) + "\n"


class _Relay(threading.Thread):
    """Copies one of the box's consoles to ``sink``, between the start and end markers."""

    def __init__(self, source: BinaryIO, sink: BinaryIO | None, token: str, started: threading.Event | None) -> None:
        super().__init__(daemon=True)
        self.source, self.sink, self.started = source, sink, started
        self.start_mark = f"@@pipebot-vcan-start-{token}@@\n".encode()
        self.end_mark = f"@@pipebot-vcan-end-{token}@@".encode()
        self.before: deque[bytes] = deque(maxlen=40)   # the kernel's last lines, for a failure message
        self.saw_end = False

    def run(self) -> None:
        pending, inside = b"", False
        fd = self.source.fileno()
        while True:
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            pending += chunk
            if not inside:
                at = pending.find(self.start_mark)
                if at < 0:
                    *lines, pending = pending.split(b"\n")
                    self.before.extend(lines)
                    continue
                self.before.extend(pending[:at].split(b"\n"))
                pending, inside = pending[at + len(self.start_mark):], True
                if self.started is not None:
                    self.started.set()
            if self.saw_end:
                continue  # drain what the kernel prints while powering off
            at = pending.find(self.end_mark)
            if at >= 0:
                self._write(pending[:at])
                self.saw_end, pending = True, b""
                continue
            keep = len(self.end_mark) - 1   # a marker split across two reads
            self._write(pending[:-keep] if len(pending) > keep else b"")
            pending = pending[-keep:] if len(pending) > keep else pending
        if inside and not self.saw_end:
            self._write(pending)

    def _write(self, data: bytes) -> None:
        if data and self.sink is not None:
            try:
                self.sink.write(data)
                self.sink.flush()
            except (BrokenPipeError, ValueError):
                self.sink = None

    def box_message(self) -> str:
        """What the init script said when it gave up, or ''."""
        said = [line.decode(errors="replace").strip() for line in self.before if b"pipebot vcan box:" in line]
        return said[-1].split("pipebot vcan box:", 1)[1].strip() if said else ""

    def last_lines(self, n: int = 5) -> str:
        keep = [line.decode(errors="replace").strip() for line in self.before if line.strip()]
        return " | ".join(keep[-n:])


def run_in_box(argv: list[str], channels: tuple[str, ...] = ("vcan0",), cwd: Path | None = None,
               env: dict[str, str] | None = None, mem: str = DEFAULT_MEM, timeout_s: float = DEFAULT_TIMEOUT_S,
               stdout: BinaryIO | None = None, stderr: BinaryIO | None = None, shim: bool = True) -> BoxResult:
    """Run ``argv`` inside a user-mode Linux box with the CAN modules loaded and ``channels`` up.

    Parameters
    ----------
    argv : list of str
        The command and its arguments, run in ``cwd`` with ``env`` (default: this process's).
    channels : tuple of str
        vcan interfaces to create inside.
    mem : str
        The box's memory (UML ``mem=``; pages are taken from the host only when touched).
    timeout_s : float
        Bound on the whole run; past it the box is killed and the result is 124.
    stdout, stderr : binary file or None
        Where the command's two streams go (default: this process's).
    shim : bool
        Preload the ptrace XSAVE shim into the kernel process (see xsave_shim.c).

    Returns
    -------
    BoxResult
        The command's exit status (124: timed out; 125: the box failed), boot and wall times.
    """
    stops_seen = _STOPS[0]
    tools = find_tools()
    cwd = Path(cwd or os.getcwd()).resolve()
    env = dict(os.environ if env is None else env)
    out = stdout if stdout is not None else sys.stdout.buffer
    err = stderr if stderr is not None else sys.stderr.buffer
    with tempfile.TemporaryDirectory(prefix="pipebot-vcan-") as tmp_name:
        tmp = Path(tmp_name)
        # modprobe -d DIR looks for DIR/lib/modules/<uname -r>.
        (tmp / "lib" / "modules").mkdir(parents=True)
        (tmp / "lib" / "modules" / tools.version).symlink_to(tools.modules)
        token = secrets.token_hex(8)
        status = tmp / "status"
        init = tmp / "init"
        ttys = _isatty(out) and _isatty(err)
        init.write_text(init_script(argv, cwd, env, channels, tmp, status, token, ttys))
        init.chmod(0o755)
        host_env = dict(os.environ)
        shim_so = build_shim(tools, tmp) if shim else None
        if shim_so is not None:
            host_env["LD_PRELOAD"] = str(shim_so)
        cmdline = [str(tools.kernel), f"mem={mem}", "rootfstype=hostfs", "rootflags=/", "rw", f"init={init}",
                   "quiet", "initcall_blacklist=raid6_select_algo", "con=null", "con0=fd:0,fd:1", "con1=null,fd:2"]
        t0 = time.monotonic()
        # the kernel dies with this process (thread), even one killed by SIGKILL, and a watcher kills the host
        # processes it made (its helpers have no death signal) once this process is gone (common/child_process.py)
        proc = subprocess.Popen(cmdline, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                env=host_env, start_new_session=True, cwd=tmp, preexec_fn=die_with_parent())
        watcher = watch_group(proc.pid)
        with _LIVE_LOCK:
            _LIVE.add(proc)
            if _STOPS[0] != stops_seen:  # stop_all() came while this box was being set up
                os.killpg(proc.pid, signal.SIGKILL)
        started = threading.Event()
        relays = [_Relay(proc.stdout, out, token, started), _Relay(proc.stderr, err, token, None)]
        for r in relays:
            r.start()
        boot_s, timed_out = None, False
        try:
            deadline = t0 + BOOT_TIMEOUT_S
            while not started.is_set() and proc.poll() is None and time.monotonic() < deadline:
                started.wait(0.05)
            if started.is_set():
                boot_s = time.monotonic() - t0
                proc.wait(timeout=max(0.0, timeout_s - boot_s))
            elif proc.poll() is None:
                timed_out = True
        except subprocess.TimeoutExpired:
            timed_out = True
        finally:
            if proc.poll() is None:
                _kill_group(proc)
            with _LIVE_LOCK:
                _LIVE.discard(proc)
            if watcher is not None:  # it ends once the group is gone (at most WATCH_PERIOD_S)
                try:
                    watcher.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    watcher.kill()
                    watcher.wait(timeout=5.0)
            for r in relays:
                r.join(timeout=5.0)
        wall = time.monotonic() - t0
        if timed_out and boot_s is None:
            return BoxResult(BOX_FAILED, None, wall, f"the box did not start the command in {BOOT_TIMEOUT_S:g} s "
                                                     f"(last lines: {relays[0].last_lines() or 'none'})")
        if timed_out:
            return BoxResult(TIMED_OUT, boot_s, wall, f"the command did not finish in {timeout_s:g} s; "
                                                      "the box was stopped")
        said = relays[0].box_message() or relays[1].last_lines() or relays[0].last_lines()
        try:
            code = int(status.read_text().strip())
        except (OSError, ValueError):
            return BoxResult(BOX_FAILED, boot_s, wall, "the box stopped before the command finished "
                                                       f"({said or f'kernel exit {proc.returncode}'})")
        if boot_s is None:
            return BoxResult(BOX_FAILED, None, wall, said or "the box could not set up SocketCAN")
        return BoxResult(code, boot_s, wall)


def _isatty(stream: BinaryIO) -> bool:
    try:
        return os.isatty(stream.fileno())
    except (AttributeError, OSError, ValueError):
        return False


_LIVE: set[subprocess.Popen] = set()
_LIVE_LOCK = threading.Lock()
_STOPS = [0]  # how many times stop_all() was called: a box set up meanwhile is killed as it starts


def stop_all() -> int:
    """Kill every box this process is running (a stop signal in the main thread while a box runs on another);
    the thread that waits for each box sees it end and returns. The number of boxes killed."""
    with _LIVE_LOCK:
        _STOPS[0] += 1
        live = [p for p in _LIVE if p.poll() is None]
    for proc in live:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return len(live)


def _kill_group(proc: subprocess.Popen) -> None:
    """Kill the kernel and every host process it made (they share its session)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    try:
        proc.wait(timeout=10.0)
    except subprocess.TimeoutExpired:
        pass
