"""A run over a real link that loses frames: `pipebot hil` wall time, steps done and misses, at default settings.

Method: design the ``paper`` preset and build its firmware into a temporary folder; start the host program
(lockstep) on a pty (serial) or on a socketcand hub of its own (can); put a proxy between it and the harness
that loses each frame with probability ``--drop`` (default 0.1), both ways, from a seeded stream (serial:
each COBS frame, bytes up to a 0x00; can: each ``< frame ... >`` element of the socketcand stream); then run
``pipebot hil --scenario paper-3`` (2,000 steps) through the proxy as a user would (``--port socket://...``,
``--can-interface socketcand --can-option port=...``, ``--external-firmware``), ``--repeat`` times, and print
the steps done, the wall time of the whole command, the missed steps and the error if the run ended early.
No ``[[faults]]``: the harness does not know what is lost, which is the case docs/faults.md ("A real lossy
link") is about.

Run: ``python benchmarks/bench_lossy_link.py [--transports serial,can] [--drop 0.1] [--repeat 1]
[--answer-timeout S]``. To measure another revision, run it with that checkout first on ``PYTHONPATH``
(``git archive HEAD | tar -x -C /tmp/before; PYTHONPATH=/tmp/before python benchmarks/bench_lossy_link.py``).
"""
from __future__ import annotations

import argparse
import json
import os
import random
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import serial

from pipebot.designer import config
from pipebot.designer.design import make_design
from pipebot.designer.firmware_build import build_firmware
from pipebot.hil.links.can_hub.server import CanHub
from pipebot.hil.links.firmware_proc import FirmwareProcess


class Proxy:
    """TCP on loopback to ``far`` (a pty path, or a ``(host, port)`` TCP server), losing whole frames both ways."""

    def __init__(self, far: str | tuple[str, int], drop: float, seed: int, can: bool) -> None:
        if can:
            self.far = socket.create_connection(far)  # type: ignore[arg-type]
            self.far.setblocking(False)
            self.far.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        else:
            self.far = serial.serial_for_url(far, timeout=0)
        self.can, self.drop, self.rng = can, drop, random.Random(seed)
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.port = self.srv.getsockname()[1]
        self.lost = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _lose(self, buf: bytearray, data: bytes) -> bytes:
        """The whole frames of ``buf + data`` that go on (the rest stays in ``buf``)."""
        buf += data
        out = bytearray()
        end = b">" if self.can else b"\x00"
        while (i := buf.find(end)) >= 0:
            frame = bytes(buf[:i + 1])
            del buf[:i + 1]
            is_frame = frame.lstrip().startswith(b"< frame") if self.can else True  # can: never the handshake
            if is_frame and self.rng.random() < self.drop:
                self.lost += 1
                continue
            out += frame
        return bytes(out)

    def _far_read(self) -> bytes:
        if self.can:
            try:
                return self.far.recv(65536)
            except BlockingIOError:
                return b""
        return self.far.read(65536)

    def _far_write(self, data: bytes) -> None:
        if self.can:
            self.far.sendall(data)
        else:
            self.far.write(data)

    def _serve(self) -> None:
        self.srv.settimeout(30.0)
        conn, _ = self.srv.accept()
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        up, down = bytearray(), bytearray()
        while not self.stop.is_set():
            moved = False
            try:
                data = conn.recv(65536)
                if not data:
                    return
                self._far_write(self._lose(up, data))
                moved = True
            except BlockingIOError:
                pass
            data = self._far_read()
            if data:
                conn.sendall(self._lose(down, data))
                moved = True
            if not moved:
                time.sleep(0.0001)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.srv.close()
        self.far.close()


def one_run(transport: str, art, design: Path, tmp: Path, drop: float, seed: int, timeout: float | None) -> dict:
    hub = None
    if transport == "can":
        hub = CanHub("127.0.0.1", 0)
        hub.start()
        fw = FirmwareProcess(art.host_program, ["--mode", "lockstep", "--can-socketcand", f"127.0.0.1:{hub.port}",
                                                "--can-channel", "vcan0"], announce="CAN")
        hub.wait_for_listeners("vcan0", 1, timeout=5.0)
        proxy = Proxy(("127.0.0.1", hub.port), drop, seed, can=True)
        link = ["--transport", "can", "--can-interface", "socketcand", "--can-option", "host=127.0.0.1",
                "--can-option", f"port={proxy.port}"]
    else:
        fw = FirmwareProcess(art.host_program, ["--mode", "lockstep"])
        proxy = Proxy(fw.announced, drop, seed, can=False)
        link = ["--transport", "serial", "--port", f"socket://127.0.0.1:{proxy.port}"]
    folder = tmp / f"{transport}-{seed}"
    cmd = [sys.executable, "-m", "pipebot", "hil", "--design", str(design), "--build-dir", str(tmp / "build"),
           "--scenario", "paper-3", "--external-firmware", "--plots", "none", "-o", str(folder), *link]
    if timeout is not None:
        cmd += ["--answer-timeout", str(timeout)]
    try:
        t0 = time.monotonic()
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
        wall = time.monotonic() - t0
    finally:
        proxy.close()
        fw.stop()
        if hub is not None:
            hub.stop()
    m = json.loads((folder / "metrics.json").read_text()) if (folder / "metrics.json").is_file() else {}
    return {"transport": transport, "seed": seed, "exit": r.returncode, "wall_s": wall,
            "steps": m.get("steps"), "planned": m.get("steps_planned"), "run_wall_s": m.get("wall_s"),
            "missed": m.get("missed_steps"), "late": m.get("late_answers"), "wait": m.get("answer_wait") or {},
            "frames_lost": proxy.lost, "error": m.get("error") or r.stderr.strip()[-200:]}


def _ms(v: float | None) -> str:
    return "-" if v is None else f"{v * 1e3:.1f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--transports", default="serial,can")
    ap.add_argument("--drop", type=float, default=0.1)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--answer-timeout", type=float, default=None, help="default: the command's own default")
    args = ap.parse_args()
    design_doc = make_design(config.load(preset="paper")).doc
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        design = tmp / "design.json"
        design.write_text(json.dumps(design_doc))
        art = build_firmware(design_doc, tmp / "build", "gcc")
        print(f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}, drop {args.drop:g} each way, "
              f"--answer-timeout {args.answer_timeout if args.answer_timeout is not None else 'default'}")
        print("| transport | seed | exit | steps | wall s (command) | run wall s | missed/late | frames lost | "
              "wait at the end, ms (srtt, rttvar) | error |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for t in args.transports.split(","):
            for seed in range(1, args.repeat + 1):
                r = one_run(t, art, design, tmp, args.drop, seed, args.answer_timeout)
                run_wall = "-" if r["run_wall_s"] is None else f"{r['run_wall_s']:.2f}"
                w = r["wait"]
                wait = f"{_ms(w.get('last_wait_s'))} ({_ms(w.get('srtt_s'))}, {_ms(w.get('rttvar_s'))})" if w else "-"
                print(f"| {t} | {seed} | {r['exit']} | {r['steps']} of {r['planned']} | {r['wall_s']:.2f} | "
                      f"{run_wall} | {r['missed']}/{r['late']} | {r['frames_lost']} | {wait} | "
                      f"{(r['error'] or '-')[:120]} |", flush=True)


if __name__ == "__main__":
    main()
