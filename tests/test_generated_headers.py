"""The generated folder, alone, in a user's C or C++ project (issue 10, section 4).

A firmware engineer copies ``pipebot generate``'s output into their own tree:
the headers must compile as C99, C11 and C++17, pb_messages.c (compiled as C)
must link into a C++ program (``extern "C"``), and nothing may reach for a
header outside the folder. Each program below packs and unpacks a TORQUE
message and prints design constants; the test checks what it printed against
cantools and design.json.
"""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import cantools
import pytest

import ctools
from pipebot.designer import generator_stamp
from pipebot.designer.codegen import OUTPUTS, generate

TIMEOUT_S = 60.0

# Valid C99, C11 and C++17 alike: no designated initializers (C++20), declarations before use.
PROGRAM = r"""
#include <stdio.h>

#include "pb_design.h"
#include "pb_messages.h"

int main(void)
{
    pb_msg_torque_t m;
    pb_msg_torque_t back;
    uint8_t buf[PB_MSG_TORQUE_DLC];
    const long gains[3][4] = {
        { PB_LQR_G00, PB_LQR_G01, PB_LQR_G02, PB_LQR_G03 },
        { PB_LQR_G10, PB_LQR_G11, PB_LQR_G12, PB_LQR_G13 },
        { PB_LQR_G20, PB_LQR_G21, PB_LQR_G22, PB_LQR_G23 } };
    unsigned saturated;
    int rc;
    size_t i;
    int j;

    m.tau1 = 1000;
    m.tau2 = -2000;
    m.tau3 = PB_MSG_TORQUE_TAU3_RAW_MAX + 5000; /* saturates */
    m.step = 7;
    saturated = pb_msg_torque_pack(buf, &m);
    rc = pb_msg_torque_unpack(&back, buf, sizeof buf);
    printf("pack %u unpack %d back %ld %ld %ld %ld\n", saturated, rc, (long)back.tau1, (long)back.tau2,
           (long)back.tau3, (long)back.step);
    printf("bytes");
    for (i = 0; i < sizeof buf; ++i) {
        printf(" %02x", (unsigned)buf[i]);
    }
    printf("\nrate %lu hash32 %08lx hash %s tau_limit %ld dlc %d\ngains", (unsigned long)PB_CONTROL_RATE_HZ,
           (unsigned long)PB_DESIGN_HASH32, PB_DESIGN_HASH, (long)PB_TAU_LIMIT, pb_msg_dlc(PB_MSG_TORQUE_ID));
    for (j = 0; j < 12; ++j) {
        printf(" %ld", gains[j / 4][j % 4]);
    }
    printf("\n");
    return 0;
}
"""

WARN = ("-Wall", "-Wextra", "-pedantic", "-Werror")


def _run(cmd: list[str]) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S, check=False)
    assert proc.returncode == 0, f"$ {' '.join(cmd)}\n{proc.stdout}{proc.stderr}"
    return proc.stdout


@pytest.fixture(scope="module")
def alone(paper_design, tmp_path_factory) -> Path:
    """The generated folder copied on its own: nothing of the repository beside it."""
    rendered = tmp_path_factory.mktemp("rendered")
    generate(paper_design.doc, rendered)
    folder = tmp_path_factory.mktemp("user") / "generated"
    shutil.copytree(rendered, folder)
    # every generated source, and the stamp of the generator that rendered them (designer/generator_stamp.py)
    assert sorted(p.name for p in folder.iterdir()) == sorted([*OUTPUTS, generator_stamp.STAMP])
    return folder


def _expected(paper_design, folder: Path) -> str:
    doc = paper_design.doc
    db = cantools.database.load_file(str(folder / "pipebot.dbc"))
    tau_max = round(db.get_message_by_name("TORQUE").get_signal_by_name("TAU3").maximum
                    / db.get_message_by_name("TORQUE").get_signal_by_name("TAU3").scale)
    data = db.encode_message("TORQUE", {"TAU1": 1000, "TAU2": -2000, "TAU3": tau_max, "STEP": 7},
                             scaling=False, strict=True)
    gains = " ".join(str(g) for row in doc["fixed_point"]["lqr_coefficients"] for g in row)
    return (f"pack 1 unpack 0 back 1000 -2000 {tau_max} 7\n"
            f"bytes {data.hex(' ')}\n"
            f"rate {round(doc['sampled']['rate_hz'])} hash32 {doc['design_hash'][:8]} hash {doc['design_hash']} "
            f"tau_limit {doc['fixed_point']['pid_coefficients']['tau_limit']} dlc {len(data)}\n"
            f"gains {gains}\n")


def _need(tool: str) -> None:
    if shutil.which(tool) is None:
        pytest.skip(f"{tool} is not installed")


def test_a_cplusplus_program_links_the_c_codec_and_reads_the_design(paper_design, alone, tmp_path):
    """g++ -std=c++17 links pb_messages.c compiled by gcc as C: without extern "C" the link fails
    (undefined reference to `pb_msg_torque_pack(unsigned char*, ...)`)."""
    _need("g++")
    src = tmp_path / "user.cpp"
    src.write_text(PROGRAM)
    obj = tmp_path / "pb_messages.o"
    _run(["gcc", "-std=c11", *WARN, "-c", f"-I{alone}", str(alone / "pb_messages.c"), "-o", str(obj)])
    exe = tmp_path / "user_cpp"
    _run(["g++", "-std=c++17", *WARN, f"-I{alone}", str(src), str(obj), "-o", str(exe)])
    assert _run([str(exe)]) == _expected(paper_design, alone)


@pytest.mark.parametrize("std", ["c99", "c11"])
def test_a_c_program_builds_against_the_folder_alone(paper_design, alone, tmp_path, std):
    """The headers and the codec in strict ISO C99 and C11 (-pedantic -Werror), from -I of that folder only."""
    src = tmp_path / "user.c"
    src.write_text(PROGRAM)
    exe = tmp_path / f"user_{std}"
    _run(["gcc", f"-std={std}", *WARN, "-Wconversion", f"-I{alone}", str(src), str(alone / "pb_messages.c"),
          "-o", str(exe)])
    assert _run([str(exe)]) == _expected(paper_design, alone)


def test_the_specialised_step_builds_from_the_folder_and_the_core_header_alone(alone, tmp_path):
    """pb_ctrl_step_design.c is the firmware core's step (pb_ctrl_step_design_q on the core's pb_ctrl_q_t):
    it needs firmware/core/pb_control.h, which declares that instance, and nothing else of the firmware."""
    core = tmp_path / "core"
    core.mkdir()
    shutil.copy(ctools.REPO / "firmware" / "core" / "pb_control.h", core)
    _run(["gcc", "-std=c11", *WARN, "-c", f"-I{alone}", f"-I{core}", str(alone / "pb_ctrl_step_design.c"),
          "-o", str(tmp_path / "step.o")])
