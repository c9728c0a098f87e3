"""The Cortex-M3/M4 firmware images (firmware/ports/cortex-m), as built by the Makefile.

Both images are built from the paper design with
:func:`pipebot.designer.firmware_build.build_firmware` (``target=``, what ``pipebot
build --target`` runs) and checked without running them: the strict flags
and -Werror, the same core and codec sources as the host, no floating point,
no heap, nothing from the C library but memcpy/memset, the integer helpers
from libgcc listed, the sizes within budget, and the application's call of
the selected control step (pb_ctrl_step_design_q; pb_ctrl_step_q with
CTRL=generic) routed through the port's instruction counter.
Running them is tests/test_pil.py. Skipped, saying why, without
arm-none-eabi-gcc.
"""
from __future__ import annotations

import re
import shutil
import subprocess

import pytest

import ctools
from pipebot.designer import config
from pipebot.designer.design import make_design
from pipebot.common.errors import UserError

TARGETS = ("cortex-m3", "cortex-m4")
FIRMWARE = ctools.REPO / "firmware"
TOOL_TIMEOUT_S = 60.0
STEP = "pb_ctrl_step_design_q"  # the step the application calls (pb_control.h PB_CTRL_STEP)
GENERIC_STEP = "pb_ctrl_step_q"

# Soft-float helpers of the ARM run-time ABI and of libgcc, and libm.
SOFT_FLOAT = re.compile(r"^__aeabi_(?:[fd][a-z0-9_]+|u?[il]2[fd])$|^__\w*(?:sf|df|tf)\w*$"
                        r"|^(?:sqrt|sin|cos|tan|exp|log|pow|floor|ceil|fabs)f?$")
HEAP = re.compile(r"^_?(?:malloc|free|calloc|realloc|_malloc_r|_free_r|sbrk|_sbrk|_sbrk_r|__malloc\w*)$")
VFP_INSN = re.compile(r"\tv[a-z]+(?:\.[a-z0-9.]+)?\t")
# libgcc's integer helpers that the core's int64 arithmetic may call (none on ARMv7-M so far).
INTEGER_HELPERS = {"_arm_muldi3.o", "_muldi3.o", "_ashldi3.o", "_lshrdi3.o", "_ashrdi3.o", "_aeabi_ldivmod.o",
                   "_aeabi_uldivmod.o", "_divdi3.o", "_udivdi3.o", "_udivmoddi4.o", "_dvmd_tls.o",
                   "_clzsi2.o", "_clzdi2.o", "_ctzsi2.o"}


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.skip(f"{name} is not installed (apt-get install --no-install-recommends gcc-arm-none-eabi "
                    "libnewlib-arm-none-eabi)")
    return path


def _run(*cmd: str) -> str:
    return subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=TOOL_TIMEOUT_S).stdout


def _size_report():
    return ctools.benchmark_module("size_report.py", "pipebot_size_report")


@pytest.fixture(scope="module")
def design():
    return make_design(config.load(preset="paper"))


@pytest.fixture(scope="module")
def images(design, tmp_path_factory):
    """target -> Artifacts of both images, built into one temporary build folder."""
    _tool("arm-none-eabi-gcc")
    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    from pipebot.designer.firmware_build import build_firmware

    root = tmp_path_factory.mktemp("cortex-m")
    out = {}
    for t in TARGETS:
        try:
            out[t] = build_firmware(design.doc, root, target=t)
        except UserError as exc:
            raise AssertionError(f"the {t} build failed: {exc}") from None
        assert out[t].elf is not None and out[t].elf.is_file()
        assert out[t].elf == root / f"fw-{t}" / f"pipebot-fw-{t}.elf"
    return out


def _symbols(elf) -> list[str]:
    return [line.split()[-1] for line in _run(_tool("arm-none-eabi-nm"), str(elf)).splitlines() if line.strip()]


def _members(elf) -> list[str]:
    """Archive members the link pulled in, as ``lib.a(member.o)``."""
    return _size_report().image_sizes.linked_by_object(elf.with_suffix(".map"), elf.parent)[1]


@pytest.mark.parametrize("target", TARGETS)
def test_the_image_builds_with_the_strict_flags_from_the_host_sources(images, target, tmp_path):
    art = images[target]
    cmd = ["make", "-n", "-B", "-C", str(FIRMWARE), f"BUILD={tmp_path}", f"GEN={art.generated}",
           f"OUT={tmp_path / 'out'}", target]
    lines = subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=TOOL_TIMEOUT_S).stdout
    compiles = [ln for ln in lines.splitlines() if "arm-none-eabi-gcc" in ln and " -c " in ln]
    sources = {ln.split()[-1] for ln in compiles}
    for ln in compiles:
        for flag in (*ctools.STRICT_FLAGS, f"-mcpu={target}", "-mthumb", "-mfloat-abi=soft"):
            assert f" {flag} " in f" {ln} ", f"{flag} missing: {ln}"
    # the same core and codec files as the host program, only the port differs
    for src in ("core/pb_control.c", "core/pb_supervisor.c", "app/pb_app.c", "app/pb_app_period.c",
                "codec/pb_crc16.c", "codec/pb_cobs.c", "codec/pb_serial_frame.c", f"{art.generated}/pb_messages.c",
                f"{art.generated}/pb_ctrl_step_design.c"):
        assert src in sources, (src, sorted(sources))
    assert not any("ports/posix" in s for s in sources)
    assert not any("-DPB_CTRL_GENERIC" in ln for ln in compiles)
    link = [ln for ln in lines.splitlines() if "arm-none-eabi-gcc" in ln and " -o " in ln and ".elf" in ln]
    assert len(link) == 1 and "-nostdlib" in link[0] and f"-Wl,--wrap={STEP} " in f"{link[0]} ", link
    # CTRL=generic: the generic step, counted the same way, in folders of its own
    generic = subprocess.run([*cmd, "CTRL=generic"], capture_output=True, text=True, check=True,
                             timeout=TOOL_TIMEOUT_S).stdout.splitlines()
    assert all("-DPB_CTRL_GENERIC" in ln for ln in generic if "arm-none-eabi-gcc" in ln and " -c " in ln)
    assert any(f"-Wl,--wrap={GENERIC_STEP} " in f"{ln} " for ln in generic if ".elf" in ln and " -o " in ln)


@pytest.mark.parametrize("target", TARGETS)
def test_no_floating_point_is_linked(images, target):
    elf = images[target].elf
    floats = [s for s in _symbols(elf) if SOFT_FLOAT.match(s)]
    assert floats == [], f"floating-point helpers linked: {floats}"
    disasm = _run(_tool("arm-none-eabi-objdump"), "-d", str(elf))
    vfp = VFP_INSN.findall(disasm)
    assert vfp == [], f"FPU instructions in the image: {sorted(set(vfp))[:10]}"
    attrs = _run(_tool("arm-none-eabi-readelf"), "-A", str(elf))
    assert "Tag_FP_arch" not in attrs and "Tag_ABI_HardFP_use" not in attrs, attrs


@pytest.mark.parametrize("target", TARGETS)
def test_no_heap_and_only_memcpy_and_memset_from_the_c_library(images, target):
    elf = images[target].elf
    heap = [s for s in _symbols(elf) if HEAP.match(s)]
    assert heap == [], f"heap functions linked: {heap}"
    members = _members(elf)
    libc = sorted(m for m in members if m.startswith("libc"))
    assert all(re.search(r"-mem(?:cpy|set)\.o\)$", m) for m in libc), libc
    libgcc = sorted(m for m in members if m.startswith("libgcc"))
    for m in libgcc:
        assert m[len("libgcc.a("):-1] in INTEGER_HELPERS, f"unexpected libgcc member {m}"
    print(f"{target}: libc members {libc or 'none'}; libgcc helpers {libgcc or 'none'}")


@pytest.mark.parametrize("target", TARGETS)
def test_sizes_are_within_budget(images, target):
    sr = _size_report()
    s = sr.image_sizes.measure(target, images[target].elf.parent)
    assert s.over_budget() == [], s.over_budget()
    assert s.flash <= 16 * 1024 and s.ram <= 4 * 1024 and s.core_flash <= 2 * 1024
    assert s.sections[".stack"] == 1024
    step = "gen/pb_ctrl_step_design.o"
    assert s.linked[step][0] == s.objects[step][0] <= 2 * 1024  # all of the specialised step is used
    # the generic step is not called, so not linked: pb_control.o keeps only init and reset
    assert s.linked["core/pb_control.o"][0] < s.objects["core/pb_control.o"][0]
    assert GENERIC_STEP not in _symbols(images[target].elf)
    print(f"{target}: flash {s.flash} B, RAM {s.ram} B (stack {s.sections['.stack']}), core {s.core_flash} B")


@pytest.mark.parametrize("target", TARGETS)
def test_the_app_reaches_the_step_only_through_the_instruction_counter(images, target):
    disasm = _run(_tool("arm-none-eabi-objdump"), "-d", str(images[target].elf))
    func = None
    callers_of_step, callers_of_wrap = set(), set()
    for line in disasm.splitlines():
        m = re.match(r"^[0-9a-f]+ <(\w+)>:$", line)
        if m and not m.group(1).startswith("pb_cm_cvr_read_"):  # those label instructions inside the wrapper
            func = m.group(1)
        elif re.search(rf"\tbl?\t[0-9a-f]+ <(?:{STEP}|{GENERIC_STEP})>", line):
            callers_of_step.add(func)
        elif re.search(rf"\tbl?\t[0-9a-f]+ <__wrap_{STEP}>", line):
            callers_of_wrap.add(func)
    assert callers_of_step == {f"__wrap_{STEP}"}, callers_of_step
    assert callers_of_wrap and all(not f.startswith("pb_cm") for f in callers_of_wrap), callers_of_wrap
    syms = set(_symbols(images[target].elf))
    assert {"pb_cm_cvr_read_before", "pb_cm_cvr_read_after"} <= syms
    assert "pb_cm_fault_inject" not in syms  # the test hook is not in the normal image


def test_the_pil_frame_ids_are_not_in_the_dbc(images):
    from pipebot.hil.links.pil import frames
    from pipebot.hil.links.wire_codec import Wire

    wire = Wire(images["cortex-m3"].generated / "pipebot.dbc")
    used = {m.can_id & 0xFF for m in wire.by_name.values()}
    assert used.isdisjoint(frames.PIL_IDS), sorted(used & set(frames.PIL_IDS))


def test_an_unknown_target_is_one_clear_error(design, tmp_path):
    from pipebot.designer.firmware_build import build_firmware

    with pytest.raises(UserError, match="--target cortex-m7: choose one of host, cortex-m3, cortex-m4"):
        build_firmware(design.doc, tmp_path, target="cortex-m7")


def test_a_missing_arm_compiler_is_one_clear_error(design, tmp_path, monkeypatch):
    from pipebot.designer import firmware_build

    real = shutil.which
    monkeypatch.setattr(firmware_build.shutil, "which",
                        lambda name, *a, **k: None if name == "arm-none-eabi-gcc" else real(name, *a, **k))
    with pytest.raises(UserError, match=r"needs arm-none-eabi-gcc.*apt-get install") as err:
        firmware_build.build_firmware(design.doc, tmp_path, target="cortex-m3")
    assert "\n" not in str(err.value)
