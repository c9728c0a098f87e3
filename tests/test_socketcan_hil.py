"""The paper's scenarios over real SocketCAN (vcan0), with can-utils on the same bus.

``pipebot hil --transport can --can-interface socketcan --can-channel vcan0``
runs paper-1..3 against the host firmware program's raw-socket driver
(firmware/ports/posix/pb_link_socketcan.c); the torques must equal the SIL
library's bit for bit. On the same bus, can-utils' ``candump -L`` records
paper-1 and its frames must be the harness's can.log, frame for frame; and
``cansend`` injects into paper-2 two frames the firmware must reject and
count (REJECTS.BAD_LENGTH and REJECTS.UNKNOWN_ID).

Marked ``socketcan``: where this kernel has no SocketCAN these run inside
the user-mode Linux box (tests/test_vcan_box.py), never skipped there.
"""
from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

import ctools
from socketcan_env import HIL_SOCKETCAN_ARGS, VCAN, Prebuilt, prebuilt_or_build
from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.runners.session import TransportOptions, run

pytestmark = pytest.mark.socketcan

RUN_TIMEOUT_S = 300.0       # one 2,000-step run inside the box takes a few seconds
CANDUMP_READY_S = 20.0      # candump printing its first frame
TORQUE_ID, REJECTS_ID, IMU_ID = 0x120, 0x123, 0x110
UNKNOWN_ID = 0x7FF          # no message of the design has it


@pytest.fixture(scope="module")
def fw(tmp_path_factory) -> Prebuilt:
    """The paper design and its firmware: prebuilt on the host ($PIPEBOT_PREBUILT), or built here."""
    return prebuilt_or_build(tmp_path_factory.mktemp("socketcan-fw"))


def _torques(folder: Path) -> list[list[str]]:
    with open(folder / "trajectories.csv") as f:
        return [row[6:9] for row in csv.reader(f)][1:]


def _pipebot_hil(fw: Prebuilt, name: str, folder: Path) -> subprocess.CompletedProcess:
    art, design_json = fw.art, fw.design_json
    cmd = [sys.executable, "-m", "pipebot", "hil", "--scenario", name, *HIL_SOCKETCAN_ARGS[:-1], VCAN,
           "--design", str(design_json),
           "--build-dir", str(art.generated.parent), "--plots", "none", "-o", str(folder)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=RUN_TIMEOUT_S, check=False)


def _frames(path: Path) -> list[tuple[int, bytes]]:
    return [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(path))]


class Candump:
    """``candump -L`` on the bus, line-buffered (coreutils stdbuf) so its first frame can be waited for."""

    def __init__(self, path: Path, *filters: str) -> None:
        spec = VCAN + ("," + ",".join(filters) if filters else "")
        self.path = path
        self._file = open(path, "wb")
        self.proc = subprocess.Popen(["stdbuf", "-oL", "candump", "-L", spec], stdout=self._file,
                                     stderr=subprocess.PIPE)

    def wait_for_a_frame(self, timeout: float = CANDUMP_READY_S) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self.proc.poll() is None:
            if self.path.stat().st_size > 0:
                return True
            time.sleep(0.01)
        return False

    def wait_until_listening(self, timeout: float = CANDUMP_READY_S) -> bool:
        """Send a frame of an id nobody has every 0.1 s until candump prints one: then it has bound its socket."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self.proc.poll() is None:
            subprocess.run(["cansend", VCAN, f"{UNKNOWN_ID:03X}#00"], check=True, timeout=10)
            if self.wait_for_a_frame(0.1):
                return True
        return False

    def stop(self, settle_s: float = 0.2, timeout: float = 10.0) -> str:
        """Stop candump once its log has not grown for ``settle_s`` (bounded by ``timeout``).

        The frames of a run reach candump's socket before the run ends, but a starved box may not yet have
        let candump read and print the last of them (seen in CI under load): terminating it at once lost them.
        """
        deadline = time.monotonic() + timeout
        size, still_since = -1, time.monotonic()
        while time.monotonic() < deadline and self.proc.poll() is None:
            now = self.path.stat().st_size
            if now != size:
                size, still_since = now, time.monotonic()
            elif time.monotonic() - still_since >= settle_s:
                break
            time.sleep(0.02)
        self.proc.terminate()
        try:
            _, err = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        self._file.close()
        return err.decode(errors="replace")


@pytest.fixture(scope="module")
def can_utils():
    missing = [t for t in ("candump", "cansend", "stdbuf") if shutil.which(t) is None]
    if missing:
        ctools.require_or_skip(f"{', '.join(missing)} not installed: apt-get install can-utils coreutils")


@pytest.mark.parametrize("name", ["paper-1", "paper-2", "paper-3"])
def test_pipebot_hil_over_socketcan_gives_the_torques_of_sil_bit_for_bit(fw, can_utils, name, tmp_path):
    art = fw.art
    sil = run(fw.doc, scenarios.load(name), art, TransportOptions("sil"), tmp_path / "sil", plot=False, progress=False)
    assert sil.outcome.error is None
    folder = tmp_path / "socketcan"
    recorder = injector = None
    if name == "paper-1":   # candump records the whole run
        recorder = Candump(tmp_path / "candump.log")
        assert recorder.wait_until_listening(), "candump printed nothing"
    if name == "paper-2":   # cansend, once the firmware answers
        watch = Candump(tmp_path / "first-torque.log", f"{TORQUE_ID:03X}:7FF")

        def inject() -> None:
            if watch.wait_for_a_frame(RUN_TIMEOUT_S):
                for frame in (f"{IMU_ID:03X}#0102", f"{UNKNOWN_ID:03X}#00"):  # IMU of 2 bytes; an id nobody has
                    subprocess.run(["cansend", VCAN, frame], check=True, timeout=10)
        injector = threading.Thread(target=inject, daemon=True)
        injector.start()
    try:
        proc = _pipebot_hil(fw, name, folder)
    finally:
        if recorder is not None:
            said = recorder.stop()
        if injector is not None:
            injector.join(timeout=30)
            watch.stop()
    # pipebot hil: 0 when no check fails the run, 1 when one does (paper-3's torque claim is known: docs/errata.md E9)
    assert proc.returncode == (0 if sil.passed else 1), proc.stdout + proc.stderr
    assert _torques(folder) == _torques(tmp_path / "sil") and len(_torques(folder)) == 2000

    harness = _frames(folder / "can.log")
    if name == "paper-1":
        dumped = [f for f in _frames(tmp_path / "candump.log") if f[0] != UNKNOWN_ID]
        assert dumped == harness, said
        assert sum(1 for i, _ in dumped if i == TORQUE_ID) == 2000
    if name == "paper-2":
        wire = Wire(art.generated / "pipebot.dbc")
        rejects = [wire.db.decode_message(REJECTS_ID, data) for i, data in harness if i == REJECTS_ID]
        assert rejects, "no REJECTS message in can.log"
        assert (rejects[-1]["BAD_LENGTH"], rejects[-1]["UNKNOWN_ID"]) == (1, 1), rejects[-1]
        assert (rejects[0]["BAD_LENGTH"], rejects[0]["UNKNOWN_ID"]) == (0, 0)   # counted when injected, not before
        metrics = json.loads((folder / "metrics.json").read_text())
        assert metrics["foreign_frames"] == 2   # the harness saw both on the bus and took neither as an answer
