"""Write the seed corpora of the libFuzzer harnesses: firmware/fuzz/corpus/HARNESS/.

    .venv/bin/python tests/fuzz_corpus.py [--dbc build/generated/pipebot.dbc] [-o firmware/fuzz/corpus]

Each seed is a short, valid input in its harness's input format (the
comment at the top of each fuzz_*.c): a nominal lockstep run (SETPOINT,
then IMU, WHEELS and SYNC per step), the same in realtime, and a few
hostile cases (bad CRC, oversized run, junk, a tilt beyond the design
range). The messages are encoded from the design's DBC (cantools), the
serial frames by the harness's own framing (hil/links/framing.py), so the
seeds follow the design. Without --dbc the paper preset's design is
generated into a temporary folder. Output is deterministic: running it
twice writes the same files. Seeds are small (the fuzzer mutates them).

It lives with the tests, not in firmware/fuzz: it uses the harness
(pipebot.hil, from an install of pipebot), which nothing under firmware/
may use; tests/test_fuzz_c.py checks that the committed seeds are what it
writes.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

import cantools

from pipebot.hil.links.framing import encode_frame

CORPUS = Path(__file__).resolve().parent.parent / "firmware" / "fuzz" / "corpus"
"""The committed seeds, one folder per harness."""


def paper_dbc(tmp: Path) -> Path:
    """The paper preset's DBC, generated into `tmp`."""
    from pipebot.designer import config
    from pipebot.designer.codegen import generate
    from pipebot.designer.design import make_design

    gen = tmp / "generated"
    generate(make_design(config.load(preset="paper")).doc, gen)
    return gen / "pipebot.dbc"


class Messages:
    """The harness's messages of one DBC, encoded by name."""

    def __init__(self, dbc: Path) -> None:
        self.db = cantools.database.load_file(str(dbc))

    def has(self, name: str) -> bool:
        return any(m.name == name for m in self.db.messages)

    def serial_id(self, name: str) -> int:
        return self.db.get_message_by_name(name).frame_id & 0xFF

    def encode(self, name: str, **signals: float) -> bytes:
        return bytes(self.db.encode_message(name, signals, strict=False))

    def step(self, k: int, phi: float = 0.05, psi: float = -0.04) -> list[tuple[str, bytes]]:
        """One lockstep step: IMU, WHEELS (STEP = k) and, where the design has it, SYNC."""
        out = [("IMU", self.encode("IMU", PHI=phi, PHIDOT=0.1, PSI=psi, PSIDOT=-0.1)),
               ("WHEELS", self.encode("WHEELS", OMEGA1=1.0, OMEGA2=-0.5, OMEGA3=0.25, STEP=k))]
        if self.has("SYNC"):
            out.append(("SYNC", self.encode("SYNC", STEP=k)))
        return out

    def run(self, steps: int, reset: bool = False, **angles: float) -> list[tuple[str, bytes]]:
        msgs = [("SETPOINT", self.encode("SETPOINT", V_REF=0.1, MODE=1 if reset else 0))]
        for k in range(steps):
            msgs += self.step(k, **angles)
        return msgs


def serial_stream(m: Messages, msgs: list[tuple[str, bytes]]) -> bytes:
    return b"".join(encode_frame(m.serial_id(name), seq & 0xFF, data) for seq, (name, data) in enumerate(msgs))


def deframer_seeds(m: Messages) -> dict[str, bytes]:
    good = serial_stream(m, m.run(3))
    bad_crc = bytearray(encode_frame(m.serial_id("IMU"), 0, m.step(0)[0][1]))
    bad_crc[-2] ^= 0x01
    return {
        "nominal": b"\x01\x07" + good,
        "one_byte_reads": b"\x20\x00" + good,  # seed 32: chunk sizes start at 0 and 1
        "bad_crc_then_good": b"\x33\x11" + bytes(bad_crc) + good[:40],
        "oversized_then_good": b"\x44\x22" + b"\x07" * 20 + b"\x00" + good[:30],
        "empty_runs_and_junk": b"\x55\x33\x00\x00\x01\x02\x00\x03\xff\xff\x00" + good[:20],
    }


def app_events(m: Messages, msgs: list[tuple[str, bytes]]) -> bytes:
    """fuzz_app.c records: op 0 (a message), serial id, 0x80 (the DLC), the data."""
    return b"".join(bytes([0, m.serial_id(name), 0x80]) + data for name, data in msgs)


def app_seeds(m: Messages) -> dict[str, bytes]:
    realtime = bytearray(b"\x01")
    for name, data in m.run(12):
        realtime += bytes([0, m.serial_id(name), 0x80]) + data
        if name == "WHEELS":
            realtime += b"\x05"  # pb_app_on_tick
    wrong_len = bytes([0, m.serial_id("IMU"), 0x05]) + b"\x01" * 5
    return {
        "lockstep_run": b"\x00" + app_events(m, m.run(12)),
        "realtime_run": bytes(realtime),
        "tilt_beyond_range_then_reset": b"\x00" + app_events(m, m.run(3, phi=0.95))
        + app_events(m, m.run(3, reset=True)),
        "link_timeout_and_counters": b"\x00" + app_events(m, m.run(4)) + b"\x06\x07\x0f\x03\x17"
        + wrong_len + app_events(m, m.step(9)),
        "stranger_stamps_and_own_ids": b"\x00" + app_events(m, stranger_stamps(m)),
    }


def stranger_stamps(m: Messages) -> list[tuple[str, bytes]]:
    """A run with a stranger's SYNC and WHEELS far ahead (rejected: FAR_STEP), a frame with the firmware's own
    TORQUE id (OWN_ID), then a real jump of the count (adopted after STAMP_RESYNC far stamps: RESYNCS)."""
    msgs = m.run(3)
    msgs += [("SYNC", m.encode("SYNC", STEP=1002)), ("WHEELS", m.encode("WHEELS", OMEGA1=-1.0, OMEGA2=0.5, OMEGA3=0.0, STEP=20003))]
    msgs += m.step(3) + [("TORQUE", m.encode("TORQUE", TAU1=0.0, TAU2=0.0, TAU3=0.0, STEP=3))] + m.step(4)
    for k in range(30000, 30004):
        msgs += m.step(k)
    return msgs


def socketcand_seeds(m: Messages) -> dict[str, bytes]:
    def frame(name: str, data: bytes, t: str = "1712345678.123456") -> str:
        can_id = m.db.get_message_by_name(name).frame_id
        return f"< frame {can_id:03X} {t} {data.hex().upper()} >"

    run = "".join(frame(name, data) for name, data in m.run(2))
    return {
        "handshake_and_frames": ("\x11< hi >< ok >< ok >" + run).encode(),
        "chatter_and_errors": "\x22< echo >< error bad >< fdframe 1 0.0 00 >< frame 7FF 0.1  >".encode(),
        "extended_and_lowercase": "\x33< frame 1FFFFFFF 3.000001 0a0B >< frame 12 9.9 >".encode(),
        "broken_elements": ("\x44garbage< frame <frame 110 1.0 00 >> " + "x" * 140 + ">" + run[:60]).encode(),
    }


def serial_app_records(m: Messages, msgs: list[tuple[str, bytes]]) -> bytes:
    """fuzz_serial_app.c records: op 0 (a frame, seq counted), msg_id, length, data."""
    return b"".join(bytes([0, m.serial_id(name), len(data)]) + data for name, data in msgs)


def serial_app_seeds(m: Messages) -> dict[str, bytes]:
    imu = m.step(3)[0][1]
    return {
        "lockstep_run": b"\x00\x07" + serial_app_records(m, m.run(12)),
        "realtime_run": b"\x01\x09" + serial_app_records(m, m.run(12)),
        "junk_flip_and_repeat": b"\x00\x0b" + serial_app_records(m, m.run(3))
        + b"\x03\x05\x01\x02\x03\x00\x09"                                  # junk
        + bytes([8, m.serial_id("IMU"), len(imu)]) + imu + b"\x2a"          # a flipped bit
        + bytes([4, m.serial_id("IMU"), len(imu), 0x05]) + imu              # seq given: a repeat
        + serial_app_records(m, m.step(4)),
    }


SEEDS = {"deframer": deframer_seeds, "app": app_seeds, "socketcand": socketcand_seeds,
         "serial_app": serial_app_seeds}
"""Harness name (firmware/Makefile FUZZ_HARNESSES) -> its seeds."""


def main(argv: list[str] | None = None) -> int:
    """Write every harness's seeds; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dbc", type=Path, help="the design's pipebot.dbc (default: the paper preset's)")
    ap.add_argument("-o", "--out", type=Path, default=CORPUS, help="corpus root (default: %(default)s)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        dbc = args.dbc if args.dbc is not None else paper_dbc(Path(tmp))
        msgs = Messages(dbc)
        for harness, seeds in SEEDS.items():
            folder = args.out / harness
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir(parents=True)
            for name, data in seeds(msgs).items():
                (folder / name).write_bytes(data)
            print(f"{folder}: {len(seeds(msgs))} seeds")
    return 0


if __name__ == "__main__":
    sys.exit(main())
