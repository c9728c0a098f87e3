"""How many good python-can connects to the CAN hub succeed while one local process floods it with connections.

Method: the hub runs as its own process (``python -m pipebot.hil.links.can_hub --port 0``, from this
tree or from ``--base DIR``, a copy of an older tree). The flooder runs in a second process (this
script, ``--flood-worker KIND``): non-blocking ``connect()`` calls to the hub as fast as it can (or at
``--rate`` per second), sending nothing, either

- ``close``: each connection closed (FIN) about 64 connects after it was opened (a few ms), or
- ``leave``: each left open until 2,000 newer ones are (then closed, oldest first).

Once the flooder has run for 0.5 s, this process makes ``--connects`` good connects one after
another: ``can.Bus(interface="socketcand", host, port, channel="vcan0", tcp_tune=True)``, which is
the whole socketcand handshake (``< hi >``, ``< open vcan0 >``, ``< ok >``, ``< rawmode >``,
``< ok >``), each bounded by 5 s (``socket.setdefaulttimeout``), then shut down. A connect
succeeds if the constructor returns within that bound. At the end the flooder reports how many
connects it made and over how long (its rate), and the hub, stopped with SIGTERM, prints what it
closed and refused (``can-hub stopped: ...``). With ``--base DIR`` the older tree and this one are
measured in turn within every repetition, so that both see the same load.

Run: ``python benchmarks/can_hub_flood.py [--floods close,leave] [--connects 200] [--repeat 3]
[--rate 0] [--base DIR]``. The machine is shared: repeat, take medians. The method and the
figures are in benchmarks/README.md ("The CAN hub under a connection flood").
"""
from __future__ import annotations

import argparse
import collections
import logging
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FLOODS = ("close", "leave")
KEEP = {"close": 64, "leave": 2000}
CONNECT_BOUND_S = 5.0


# ---- the flooder (its own process) ----------------------------------------------

def flood(kind: str, port: int, rate: float, stop_after: float) -> None:
    """Open connections to ``port`` until SIGTERM (or ``stop_after`` s); print ``ready``, then the count."""
    stopping = False

    def on_term(signum: int, frame: object) -> None:
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGTERM, on_term)
    held: collections.deque[socket.socket] = collections.deque()
    addr = ("127.0.0.1", port)
    made = failed = 0
    t0 = time.monotonic()
    announced = False
    parent = os.getppid()
    while not stopping and time.monotonic() - t0 < stop_after:
        if made % 1024 == 0 and os.getppid() != parent:
            break  # the benchmark is gone: so is the flood
        if rate > 0:  # pace: never ahead of rate * elapsed
            ahead = made - rate * (time.monotonic() - t0)
            if ahead > 0:
                time.sleep(min(ahead / rate, 0.01))
                continue
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setblocking(False)
        err = s.connect_ex(addr)
        if err not in (0, 115):  # 115 EINPROGRESS; EADDRNOTAVAIL and the like: count, go on
            failed += 1
            s.close()
            continue
        made += 1
        held.append(s)
        while len(held) > KEEP[kind]:
            held.popleft().close()
        if not announced and time.monotonic() - t0 > 0.5:
            print("ready", flush=True)
            announced = True
    elapsed = time.monotonic() - t0
    for s in held:
        s.close()
    print(f"made {made} failed {failed} in {elapsed:.3f}", flush=True)


# ---- the measurement ----------------------------------------------------------------

def good_connects(port: int, n: int) -> tuple[int, list[float], collections.Counter]:
    """Make ``n`` python-can connects to the hub on ``port``, one after another.

    Returns
    -------
    (int, list of float, Counter)
        How many succeeded, the seconds each success took, and the failures by kind.
    """
    import can

    ok, times, why = 0, [], collections.Counter()
    previous = socket.getdefaulttimeout()
    socket.setdefaulttimeout(CONNECT_BOUND_S)  # python-can's own socket waits without a bound otherwise
    try:
        for _ in range(n):
            t0 = time.monotonic()
            try:
                bus = can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="vcan0",
                              tcp_tune=True)
            except Exception as exc:  # noqa: BLE001 - a figure: this good connect failed
                why[f"{type(exc).__name__}: {str(exc)[:50]}"] += 1
                continue
            took = time.monotonic() - t0
            bus.shutdown()
            if took <= CONNECT_BOUND_S:
                ok += 1
                times.append(took)
            else:
                why["slower than the bound"] += 1
            time.sleep(0.005)
    finally:
        socket.setdefaulttimeout(previous)
    return ok, times, why


def _stop(p: subprocess.Popen) -> tuple[str, str]:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
    try:
        return p.communicate(timeout=20.0)
    except subprocess.TimeoutExpired:
        p.kill()
        return p.communicate(timeout=5.0)


def one_run(kind: str, n: int, rate: float, tree: Path) -> dict:
    """Start a hub and a flooder from ``tree``, make the good connects, stop both."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    hub = subprocess.Popen([sys.executable, "-m", "pipebot.hil.links.can_hub", "--port", "0"], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    flooder = None
    try:
        line = hub.stdout.readline().strip()
        port = int(re.search(r":(\d+)$", line)[1])
        flooder = subprocess.Popen([sys.executable, __file__, "--flood-worker", kind, "--port", str(port),
                                    "--rate", str(rate)], stdout=subprocess.PIPE, text=True)
        t_flood = time.monotonic()
        if flooder.stdout.readline().strip() != "ready":
            raise RuntimeError("the flooder did not start")
        t0 = time.monotonic()
        ok, times, why = good_connects(port, n)
        good_s = time.monotonic() - t0
    finally:
        fout = _stop(flooder)[0] if flooder is not None else ""
        flood_s = time.monotonic() - t_flood if flooder is not None else 1.0
        herr = _stop(hub)[1]
    m = re.search(r"made (\d+) failed (\d+) in ([\d.]+)", fout)
    made, elapsed = (int(m[1]), float(m[3])) if m else (0, 1.0)
    closed = dict((k.strip(), int(v)) for k, v in re.findall(r"(?:, |: \d+, )([a-z ]+) (\d+)", herr))
    stopped = re.search(r"can-hub stopped: (\d+) clients", herr)
    return {"flood": kind, "ok": ok, "n": n, "times": times, "why": why, "good_s": good_s,
            "rate": made / elapsed,
            "accepted_per_s": int(stopped[1]) / flood_s if stopped else 0.0, "hub": herr.strip()[-300:],
            "evicted": closed.get("evicted", 0), "timeout": closed.get("handshake timeout", 0),
            "refused": int(r[1]) if (r := re.search(r"refused (\d+)", herr)) else None}


def _med(values: list[float], fmt: str) -> str:
    return f"**{format(statistics.median(values), fmt)}** ({', '.join(format(v, fmt) for v in values)})" \
        if values else "-"


def _row(name: str, kind: str, runs: list[dict]) -> str:
    pct = [100.0 * r["ok"] / r["n"] for r in runs]
    conn = [statistics.median(r["times"]) * 1e3 for r in runs if r["times"]]
    worst = [max(r["times"]) * 1e3 for r in runs if r["times"]]
    why = collections.Counter()
    for r in runs:
        why.update(r["why"])
    top = "; ".join(f"{k} x{v}" for k, v in why.most_common(2)) or "-"
    return (f"| {kind} | {name} | {_med([r['rate'] for r in runs], '.0f')} | "
            f"{_med([r['accepted_per_s'] for r in runs], '.0f')} | "
            f"{_med(pct, '.1f')} % of {runs[0]['n']} | {_med(conn, '.1f')} | {_med(worst, '.0f')} | "
            f"{_med([r['evicted'] for r in runs], '.0f')} | {top.replace('|', '/')} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--floods", default=",".join(FLOODS))
    ap.add_argument("--connects", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--rate", type=float, default=0.0, help="flood connects per second (0: as fast as it can)")
    ap.add_argument("--base", type=Path, help="an older tree, measured in turn with this one")
    ap.add_argument("--flood-worker", choices=FLOODS, help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.flood_worker:
        flood(args.flood_worker, args.port, args.rate, stop_after=600.0)
        return
    # SIGTERM ends the benchmark through its finally clauses: the hub and the flooder stop with it.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    logging.getLogger("can").setLevel(logging.CRITICAL)  # python-can logs every failed connect
    variants = [("before", args.base), ("after", ROOT)] if args.base else [("this tree", ROOT)]
    print(f"{args.connects} good connects per run, {args.repeat} runs; load average "
          f"{os.getloadavg()[0]:.1f} at the start")
    print("| flood | hub | flood connects/s | hub accepts/s | good connects that succeed | connect median ms | "
          "slowest ms | connections evicted | failures (most common) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for kind in args.floods.split(","):
        runs: dict[str, list[dict]] = {name: [] for name, _ in variants}
        for _ in range(args.repeat):  # in turn, so that both see the same load
            for name, tree in variants:
                runs[name].append(one_run(kind, args.connects, args.rate, tree))
        for name, _ in variants:
            print(_row(name, kind, runs[name]), flush=True)
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
