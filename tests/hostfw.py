"""Shared helpers for the tests of the host firmware program (firmware/ports/posix).

Import it as ``hostfw`` (pytest puts ``tests/`` on ``sys.path``, as for
``ctools``). Nothing here is a test or a fixture, so importing it collects
nothing and skips nothing: each test module keeps its own fixtures and
decides what to skip.

- :func:`build_host`: the program built from a design into a temporary
  folder, with the Makefile's flags (through
  :func:`pipebot.designer.firmware_build.build_firmware`, as ``pipebot build``) or
  with ASan/UBSan added;
- :func:`read_line`: one announcement line from the program's stdout, with a
  deadline;
- :func:`limits`, :func:`random_inputs`: lockstep inputs drawn from the DBC's
  ranges, as tests/test_host_pty.py draws them.

Every wait has a deadline.
"""
from __future__ import annotations

import os
import random
import selectors
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import ctools

FIRMWARE = ctools.REPO / "firmware"
BUILD_TIMEOUT_S = 300.0


class BuildSkipped(Exception):
    """The build cannot be done here (no compiler, no sanitizers); the message says why."""


def build_host(doc: dict[str, Any], root: Path, variant: str = "plain", cc: str = "gcc") -> tuple[Path, Path]:
    """Build the host program of design `doc` under `root`; return (program, generated folder).

    Parameters
    ----------
    doc : dict
        The design document (``Design.doc``).
    root : Path
        An empty temporary folder; ``root/generated`` and ``root/fw-CC`` are written.
    variant : str
        ``"plain"``: :func:`pipebot.designer.firmware_build.build_firmware` with the
        Makefile's flags (exactly what ``pipebot build`` does);
        ``"sanitized"``: the same Makefile with ctools.STRICT_FLAGS,
        ctools.SANITIZE_FLAGS and ``-O1``.
    cc : str
        The compiler.

    Raises
    ------
    BuildSkipped
        `cc` or make is missing, or (sanitized, outside CI) `cc` cannot build
        and run an ASan/UBSan program here; the message is the probe's
        (:func:`ctools.probe_sanitizers`: the step that failed, its output).
    AssertionError
        The build failed or warned, or (sanitized, in CI) the probe failed.
    """
    from pipebot.designer.codegen import generate
    from pipebot.common.errors import UserError
    from pipebot.designer.firmware_build import build_firmware

    if shutil.which(cc) is None:
        raise BuildSkipped(f"{cc} is not installed")
    if shutil.which("make") is None:
        raise BuildSkipped("make is not installed")
    if variant == "plain":
        try:
            art = build_firmware(doc, root, cc, targets=("host",))
        except UserError as exc:
            raise AssertionError(f"the firmware build failed: {exc}") from None
        assert art.host_program.is_file()
        return art.host_program, art.generated
    if variant != "sanitized":
        raise ValueError(f"variant must be 'plain' or 'sanitized', not {variant!r}")
    probe = ctools.cached_probe(cc, root)
    if not probe.ok:
        if ctools.in_ci():  # CI installs the runtimes: a failing probe is a failure, not a skip
            raise AssertionError(f"CI is set, so the sanitizer probe must pass: {probe.message()}")
        raise BuildSkipped(probe.message())
    gen = root / "generated"
    generate(doc, gen)
    out = root / f"fw-{cc}"
    env = {k: v for k, v in os.environ.items() if k not in ("CFLAGS", "CPPFLAGS")}
    cmd = ["make", "-C", str(FIRMWARE), f"BUILD={root}", f"GEN={gen}", f"CC={cc}", f"OUT={out}",
           "CFLAGS=" + " ".join((*ctools.STRICT_FLAGS, *ctools.SANITIZE_FLAGS, "-O1")), "host"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S, check=False, env=env)
    assert proc.returncode == 0, f"{' '.join(cmd)}\n{proc.stdout}{proc.stderr}"
    assert "warning" not in proc.stderr.lower(), proc.stderr
    program = out / "pipebot-fw"
    assert program.is_file()
    return program, gen


def read_line(proc: subprocess.Popen, deadline: float) -> str:
    """One line of the program's stdout (and nothing more), or AssertionError at the deadline."""
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    buf = b""
    try:
        while b"\n" not in buf:
            left = deadline - time.monotonic()
            assert left > 0, f"no line on stdout in time (got {buf!r}; exit {proc.poll()})"
            if sel.select(timeout=left):
                chunk = os.read(proc.stdout.fileno(), 256)
                if not chunk:
                    code = proc.poll()
                    err = proc.stderr.read().decode(errors="replace") if code is not None else ""
                    raise AssertionError(f"stdout closed (exit {code}): {err!r}")
                buf += chunk
    finally:
        sel.close()
    line, _, rest = buf.partition(b"\n")
    assert rest == b"", f"more than one line on stdout: {buf!r}"
    return line.decode()


def limits(db, message: str) -> dict[str, int]:
    """Largest raw magnitude of each signed signal of `message` in the (cantools) DBC."""
    msg = db.get_message_by_name(message)
    return {s.name: round(s.maximum / s.scale) for s in msg.signals if s.is_signed}


def random_inputs(rng: random.Random, db) -> tuple[list[int], list[int]]:
    """IMU and wheel speeds, mostly small (1/32 of their range), sometimes anywhere in it."""
    imu, wheels = limits(db, "IMU"), limits(db, "WHEELS")
    # The angles' wire range is their whole word, beyond the design range (a FAULT); the design range is
    # always more than half the word (designer.qformat.format_for_range), so half the word stays inside it.
    imu["PHI"] //= 2
    imu["PSI"] //= 2

    def draw(limit):
        return rng.randint(-limit, limit) if rng.random() < 0.1 else rng.randint(-limit // 32, limit // 32)

    x = [draw(imu[n]) for n in ("PHI", "PHIDOT", "PSI", "PSIDOT")]
    omega = [draw(wheels[n]) for n in ("OMEGA1", "OMEGA2", "OMEGA3")]
    return x, omega


class LockstepSteps:
    """The lockstep exchange both host-program test harnesses use.

    Subclasses provide ``send(name, **raw)``, ``recv(deadline) -> (name, raw)``
    and ``reply_timeout_s``.
    """

    reply_timeout_s = 2.0

    def until_torque(self, timeout: float | None = None) -> list[tuple[str, dict[str, int]]]:
        """Every message up to and including the next TORQUE."""
        deadline = time.monotonic() + (self.reply_timeout_s if timeout is None else timeout)
        got: list[tuple[str, dict[str, int]]] = []
        while not got or got[-1][0] != "TORQUE":
            got.append(self.recv(deadline))  # type: ignore[attr-defined]
        return got

    def start_run(self, v_ref: int) -> dict[str, int]:
        """SETPOINT; the STATUS that answers it."""
        self.send("SETPOINT", V_REF=v_ref, MODE=0)  # type: ignore[attr-defined]
        name, status = self.recv(time.monotonic() + self.reply_timeout_s)  # type: ignore[attr-defined]
        assert name == "STATUS", name
        return status

    def step(self, k: int, x: list[int] | None, omega: list[int] | None) -> list[tuple[str, dict[str, int]]]:
        """One lockstep step: IMU (unless x is None), WHEELS (unless omega is None) with STEP = k,
        then SYNC with STEP = k (the clock that runs the period); its answer."""
        if x is not None:
            self.send("IMU", PHI=x[0], PHIDOT=x[1], PSI=x[2], PSIDOT=x[3])  # type: ignore[attr-defined]
        if omega is not None:
            self.send("WHEELS", OMEGA1=omega[0], OMEGA2=omega[1], OMEGA3=omega[2], STEP=k)  # type: ignore[attr-defined]
        self.send("SYNC", STEP=k)  # type: ignore[attr-defined]
        return self.until_torque()


def by_name(answer: list[tuple[str, dict[str, int]]]) -> dict[str, dict[str, int]]:
    """A step's answer as ``message name -> raw signals``."""
    return {name: sig for name, sig in answer}


def torques(answer: list[tuple[str, dict[str, int]]]) -> list[int]:
    """The raw torques of the TORQUE that ends a step's answer."""
    t = answer[-1][1]
    return [t["TAU1"], t["TAU2"], t["TAU3"]]


def check_link_silence_goes_safe_and_back(h: LockstepSteps, link_timeout_s: float) -> None:
    """After a step, silence: STATUS SAFE/LINK_TIMEOUT after the link timeout; the next step is RUN again."""
    h.start_run(3000)
    x, omega = [500, 0, 500, 0], [100, 100, 100]
    h.step(0, x, omega)
    start = time.monotonic()
    name, status = h.recv(start + link_timeout_s + h.reply_timeout_s)  # type: ignore[attr-defined]
    waited = time.monotonic() - start
    assert name == "STATUS" and (status["STATE"], status["REASON"]) == (2, 3)  # SAFE, LINK_TIMEOUT
    assert link_timeout_s * 0.9 <= waited <= link_timeout_s + 1.0, waited
    answer = h.step(1, x, omega)
    assert by_name(answer)["STATUS"]["STATE"] == 1
    assert any(torques(answer))
