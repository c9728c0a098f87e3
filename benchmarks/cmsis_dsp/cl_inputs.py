"""The comparison's inputs: paper-3 recorded over sil and read back from its can.log, and the stall inputs.

The recording gives, per control step, the raw IMU, wheel speeds and set-point
the firmware stepped on and the torques it answered; the stress inputs are a
stalled wheel (error held, the integral winds up and wraps) and a stall
released (wind-up).
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cmsis_dsp.cl_tools import REPO, BenchError, run_tool

RUN_TIMEOUT_S = 300.0
STALL_V_REF_MPS = 1.5
STALL_STEPS = 1200
WINDUP_STALL, WINDUP_RELEASE = 200, 300


@dataclass
class Recording:
    """Per control step of a recorded run: the raw inputs the firmware stepped on, and its torques."""

    x: list[list[int]]
    omega: list[list[int]]
    v_ref: list[int]
    tau: list[list[int]]  # pipebot's torques, from the log


def record_paper3(doc: dict[str, Any], build_dir: Path, out: Path) -> Path:
    """``pipebot hil --scenario paper-3 --transport sil -o out`` for design ``doc``; the run folder.

    The design goes to ``build_dir/design.json`` and the firmware is built in
    ``build_dir`` (``--design``, ``--build-dir``); no figure is drawn. Exit
    status 1 (a paper claim does not hold: paper-3's torque settling time,
    README) is a complete run.
    """
    from pipebot.designer.design_file import canonical_json

    build_dir.mkdir(parents=True, exist_ok=True)
    design = build_dir / "design.json"
    design.write_text(canonical_json(doc))
    run_tool([sys.executable, "-m", "pipebot", "hil", "--scenario", "paper-3", "--transport", "sil", "-o", str(out),
          "--design", str(design), "--build-dir", str(build_dir), "--plots", "none"],
         "pipebot hil --scenario paper-3 --transport sil", timeout=RUN_TIMEOUT_S, ok=(0, 1), cwd=REPO)
    if not (out / "can.log").is_file():
        raise BenchError(f"pipebot hil wrote no {out / 'can.log'}")
    return out


def read_recording(run: Path, dbc: Path) -> Recording:
    """Per control step: the raw IMU, wheel speeds and set-point the firmware stepped on, and its torques.

    From the run's candump log: every WHEELS (STEP k) completes step k with
    the latest IMU and SETPOINT before it; the TORQUE with STEP k is the
    answer. A step the firmware did not run (not in RUN) has no place here:
    such a run is refused.
    """
    import can

    from pipebot.hil.links.wire_codec import Wire

    wire = Wire(dbc)
    imu = sp = None
    rec = Recording([], [], [], [])
    torques: dict[int, list[int]] = {}
    steps: list[int] = []
    for msg in can.CanutilsLogReader(str(run / "can.log")):
        got = wire.decode(msg.arbitration_id, bytes(msg.data))
        if got is None:
            continue
        name, raw = got
        if name == "IMU":
            imu = [raw["PHI"], raw["PHIDOT"], raw["PSI"], raw["PSIDOT"]]
        elif name == "SETPOINT":
            sp = raw["V_REF"]
        elif name == "WHEELS":
            if imu is None or sp is None:
                raise BenchError(f"{run}/can.log: WHEELS before IMU and SETPOINT")
            rec.x.append(imu)
            rec.omega.append([raw["OMEGA1"], raw["OMEGA2"], raw["OMEGA3"]])
            rec.v_ref.append(sp)
            steps.append(raw["STEP"])
        elif name == "TORQUE":
            torques[raw["STEP"]] = [raw["TAU1"], raw["TAU2"], raw["TAU3"]]
        elif name == "STATUS" and raw["STATE"] not in (0, 1):  # INIT, RUN
            raise BenchError(f"{run}: the firmware left RUN (state {raw['STATE']}); take a nominal run")
    if not steps or steps != list(range(len(steps))):
        raise BenchError(f"{run}/can.log: steps are not 0, 1, 2, ...")
    rec.tau = [torques[k] for k in steps]
    return rec


def stall_inputs(doc, stall: int, release: int) -> tuple[list, list, list]:
    """x = 0; wheels stopped while V_d = STALL_V_REF_MPS for ``stall`` steps, then turning at V_d / R."""
    f = doc["fixed_point"]["formats"]
    radius = doc["inputs"]["config"]["robot"]["wheel_radius_m"]
    v = round(STALL_V_REF_MPS * 2 ** f["v_ref"]["frac_bits"])
    turning = round(STALL_V_REF_MPS / radius * 2 ** f["omega"]["frac_bits"]) if release else 0
    n = stall + release
    return ([[0, 0, 0, 0]] * n, [[0, 0, 0]] * stall + [[turning] * 3] * release, [v] * n)
