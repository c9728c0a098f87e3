"""What a well-behaved python-can client sees of the CAN hub while hostile clients attack it.

Method: the hub runs as its own process (``python -m hil.links.can_hub --port 0``,
from this tree or from ``--base DIR``, a copy of an older tree). The attacker
runs in a second process (this script, ``--attack KIND``) and says when it is
in place; only then do two python-can ``socketcand`` buses (``tcp_tune=True``)
connect in this process: one sends a frame every millisecond for ``--seconds``
(its index in the data), the other receives them, and the one-way latency of
every frame is its arrival time minus its send time (one clock: both ends are
in this process). A frame not received 1 s after the last was sent is lost.
At the end the hub's peak resident memory (``VmHWM`` from /proc) is read, and
what the kernel holds in the send queues of the hub's sockets (``ss -tm``, the
``w`` field: memory a client that does not read makes the hub's side hold).
With ``--base DIR`` the older tree and this one are measured in turn within
every repetition, so that both see the same load.

Attacks (each as fast as the attacker can, reconnecting whenever the hub
drops it):

- ``none``: no attacker (the baseline);
- ``lines``: 1 MiB elements (``< send AAAA... >``) one after the other;
- ``binary``: random bytes, 64 KiB per write;
- ``brackets``: the cheapest junk to send and the dearest to parse, 64 KiB per
  write of ``< >``, ``>`` and ``<x>`` (an error for every 2.7 bytes);
- ``idle``: 500 connections that never say a word, opened before the good ones;
- ``noread``: 16 rawmode clients that never read, and a flood of 5,000 valid
  frames/s so that their queues fill;
- ``rawmode2``: ``< open vcan0 >< rawmode >< rawmode >`` then a byte, in a loop
  (this killed the hub's serving thread before issue 9).

Run: ``python benchmarks/bench_can_hub_hostile.py [--attacks none,lines,...] [--seconds 3]
[--repeat 3] [--base DIR]`` (the hub must be importable from DIR as
``hil.links.can_hub``). The machine is shared: repeat, take medians.
"""
from __future__ import annotations

import argparse
import logging
import os
import random
import re
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ATTACKS = ("none", "lines", "binary", "brackets", "idle", "noread", "rawmode2")


# ---- the attacker (runs in its own process) -----------------------------------

def _connect(port: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=2.0)
    s.settimeout(2.0)
    return s


def _drain(s: socket.socket) -> None:
    s.setblocking(False)
    try:
        while s.recv(65536):
            pass
    except (BlockingIOError, OSError):
        pass
    s.settimeout(2.0)


def attack(kind: str, port: int, seconds: float) -> None:
    """Attack the hub on ``port`` for ``seconds``; print ``ready`` once in place."""
    end = time.monotonic() + seconds
    held: list[socket.socket] = []
    if kind == "idle":
        for _ in range(500):
            try:
                held.append(_connect(port))
            except OSError:
                break
    if kind == "noread":
        for _ in range(16):
            s = socket.socket()
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            s.settimeout(2.0)
            s.connect(("127.0.0.1", port))
            s.sendall(b"< open vcan0 >< rawmode >")
            held.append(s)
    print("ready", flush=True)
    line = b"< send " + b"A" * (1 << 20) + b" >"
    flood = b"".join(b"< send 321 8 %02X 01 02 03 04 05 06 07 >" % (i & 255) for i in range(50))
    brackets = b"< >><x>" * (65536 // 8)
    sock: socket.socket | None = None
    while time.monotonic() < end:
        try:
            if kind in ("idle", "none"):
                time.sleep(0.05)
            elif kind == "rawmode2":
                with _connect(port) as s:
                    s.sendall(b"< open vcan0 >< rawmode >< rawmode >")
                    time.sleep(0.01)
                    s.sendall(b"x")
                time.sleep(0.05)
            elif kind == "noread":
                if sock is None:
                    sock = _connect(port)
                    sock.sendall(b"< open vcan0 >")
                sock.sendall(flood)      # 50 frames every 10 ms: 5,000 frames/s
                time.sleep(0.01)
            else:
                if sock is None:
                    sock = _connect(port)
                    if kind == "lines":
                        sock.sendall(b"< open vcan0 >")
                _drain(sock)
                sock.sendall(line if kind == "lines" else brackets if kind == "brackets"
                             else random.randbytes(65536))
        except OSError:  # dropped by the hub: come back
            if sock is not None:
                sock.close()
            sock = None
    for s in held:
        s.close()


# ---- the measurement ----------------------------------------------------------

def _rss_kib(pid: int) -> tuple[int, int]:
    text = Path(f"/proc/{pid}/status").read_text()
    return tuple(int(re.search(rf"^{k}:\s+(\d+) kB", text, re.M)[1]) for k in ("VmRSS", "VmHWM"))


def _kernel_queued_kib(port: int) -> int | None:
    """Bytes (KiB) the kernel holds in the send queues of the hub's sockets (``ss -tm``: ``w``)."""
    try:
        out = subprocess.run(["ss", "-tmnH", "state", "established", f"( sport = :{port} )"],
                             capture_output=True, text=True, timeout=10.0).stdout
    except (OSError, subprocess.TimeoutExpired):
        return None
    return sum(int(w) for w in re.findall(r"skmem:\(.*?,w(\d+),", out)) // 1024


def one_run(kind: str, seconds: float, pythonpath: Path) -> dict:
    """Start a hub and the attacker, measure the good client, stop both."""
    import can

    env = {**os.environ, "PYTHONPATH": str(pythonpath)}
    hub = subprocess.Popen([sys.executable, "-m", "pipebot.hil.links.can_hub", "--port", "0"], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    attacker = None
    try:
        port = int(re.search(r":(\d+)$", hub.stdout.readline().strip())[1])
        attacker = subprocess.Popen([sys.executable, __file__, "--attack", kind, "--port", str(port),
                                     "--seconds", str(seconds + 4.0)], stdout=subprocess.PIPE,
                                    text=True)
        assert attacker.stdout.readline().strip() == "ready"
        time.sleep(0.2)
        t0 = time.monotonic()
        try:
            rx = can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="vcan0",
                         tcp_tune=True)
            tx = can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="vcan0",
                         tcp_tune=True)
        except Exception as exc:  # noqa: BLE001 - a figure: the good client was locked out
            return {"attack": kind, "connect_s": None, "error": f"{type(exc).__name__}: {exc}"[:80],
                    "hub_alive": hub.poll() is None}
        connect_s = time.monotonic() - t0
        n = int(seconds * 1000)
        sent: dict[int, float] = {}
        got: dict[int, float] = {}

        def receive() -> None:
            deadline = None
            while deadline is None or time.monotonic() < deadline:
                try:
                    msg = rx.recv(timeout=0.1)
                except can.CanError:
                    return
                if msg is not None and msg.arbitration_id == 0x123:
                    got.setdefault(struct.unpack(">I", bytes(msg.data[:4]))[0], time.perf_counter())
                if deadline is None and len(sent) == n:
                    deadline = time.monotonic() + 1.0
                if len(got) == n:
                    return

        reader = threading.Thread(target=receive, daemon=True)
        reader.start()
        time.sleep(0.3)  # past the receiver's rawmode grace
        start = time.perf_counter()
        for i in range(n):
            while time.perf_counter() < start + i * 1e-3:
                time.sleep(2e-4)
            sent[i] = time.perf_counter()
            try:
                tx.send(can.Message(arbitration_id=0x123, data=struct.pack(">I", i),
                                    is_extended_id=False))
            except (can.CanError, OSError):
                sent[i] = float("nan")
        reader.join(seconds + 5.0)
        lat = sorted(got[i] - sent[i] for i in got if i in sent)
        rss, hwm = _rss_kib(hub.pid) if hub.poll() is None else (None, None)
        kernel = _kernel_queued_kib(port) if hub.poll() is None else None
        for bus in (tx, rx):
            bus.shutdown()
        return {"attack": kind, "connect_s": connect_s, "sent": n, "lost": n - len(lat),
                "median_ms": statistics.median(lat) * 1e3 if lat else None,
                "p99_ms": lat[int(0.99 * (len(lat) - 1))] * 1e3 if lat else None,
                "max_ms": lat[-1] * 1e3 if lat else None, "rss_kib": rss, "hwm_kib": hwm,
                "kernel_kib": kernel,
                "hub_alive": hub.poll() is None}
    finally:
        for p in (attacker, hub):
            if p is not None and p.poll() is None:
                p.terminate()
                try:
                    p.wait(10.0)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(5.0)


def _fmt(values: list, digits: int = 1) -> str:
    vals = [v for v in values if v is not None]
    if not vals:
        return "-"
    med = statistics.median(vals)
    return f"**{med:.{digits}f}** ({', '.join(f'{v:.{digits}f}' for v in vals)})"


def _row(name: str, kind: str, runs: list[dict]) -> str:
    from pipebot.hil.results.markdown_table import md_cell  # an error message is free text: its "|" must not split the row

    if any("error" in r for r in runs):
        errors = [r["error"] for r in runs if "error" in r]
        return (f"| {kind} | {name} | good client locked out in {len(errors)} of {len(runs)} runs "
                f"({md_cell(errors[0])}) | | | | | "
                f"{sum(r['hub_alive'] for r in runs)}/{len(runs)} |")
    mib = [r["hwm_kib"] / 1024 if r["hwm_kib"] else None for r in runs]
    kq = [r["kernel_kib"] / 1024 if r["kernel_kib"] is not None else None for r in runs]
    return (f"| {kind} | {name} | {_fmt([r['lost'] for r in runs], 0)} of {runs[0]['sent']} | "
            f"{_fmt([r['median_ms'] for r in runs], 2)} | {_fmt([r['p99_ms'] for r in runs])} | "
            f"{_fmt([r['max_ms'] for r in runs])} | {_fmt(mib)} / {_fmt(kq)} | "
            f"{sum(r['hub_alive'] for r in runs)}/{len(runs)} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--attacks", default=",".join(ATTACKS))
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--base", type=Path, help="an older tree, measured in turn with this one")
    ap.add_argument("--attack", choices=ATTACKS, help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.attack:
        attack(args.attack, args.port, args.seconds)
        return
    logging.getLogger("can").setLevel(logging.ERROR)  # python-can warns on every split element
    variants = [("before", args.base), ("after", ROOT)] if args.base else [("this tree", ROOT)]
    print(f"{args.seconds:g} s of 1 kHz frames per run, {args.repeat} runs; load average "
          f"{os.getloadavg()[0]:.1f} at the start")
    print("| attack | hub | frames lost | latency median ms | p99 ms | max ms "
          "| hub peak RSS MiB / kernel send queues MiB | hub alive |")
    print("|---|---|---|---|---|---|---|---|")
    for kind in args.attacks.split(","):
        runs: dict[str, list[dict]] = {name: [] for name, _ in variants}
        for _ in range(args.repeat):  # in turn, so that both see the same load
            for name, tree in variants:
                runs[name].append(one_run(kind, args.seconds, tree))
        for name, _ in variants:
            print(_row(name, kind, runs[name]), flush=True)
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
