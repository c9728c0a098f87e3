"""Flash, RAM and the cost of one control step of the Cortex-M firmware images, against the budget.

    python benchmarks/size_report.py [--build DIR] [--config FILE] [--markdown] [--no-run] [--cmsis-dsp DIR]

Builds ``cortex-m3`` and ``cortex-m4``, each with the step specialised to the
design (the default, ``pb_ctrl_step_design_q``) and with the generic step
(``CTRL=generic``, ``pb_ctrl_step_q``), through
designer.firmware_build.build_firmware (exactly what ``pipebot build
--target`` runs; default design: the built-in ``paper`` preset) and prints:

- per image (``arm-none-eabi-size -A`` on the ELF): flash = .text (vectors,
  code, constants) + .ARM.exidx + .data's load image; RAM = .data + .bss +
  .stack (the reserved stack, PB_STACK_SIZE in pb_cm.ld);
- per object file of the default images (``arm-none-eabi-size`` on the .o,
  before the linker drops unused sections) and what of it the linker kept
  (from the link map), and the library members linked;
- the controller core's share: what the image keeps of core/pb_control.o
  (pb_ctrl_init_q, pb_ctrl_reset_q and, when called, pb_ctrl_step_q, with
  every pb_q.h primitive inlined) and of gen/pb_ctrl_step_design.o;
- per core and step, side by side: instructions per control step (min,
  median, max) measured over processor-in-the-loop on the paper-3 inputs
  (paper-3 recorded over sil, its raw inputs replayed in lockstep to the
  image in QEMU with ``-icount shift=7``: hil.links.pil, PIL_CYCLES; every
  torque must equal the recording's), the step function's flash
  (``arm-none-eabi-nm -S``), its stack (gcc ``-fstack-usage``, static) and
  the whole image's stack high-water mark after the run (PIL_HELLO); and the
  same figures for the CMSIS-DSP-style step of benchmarks/bench_cmsis_compare.py
  on the same inputs (``--cmsis-dsp DIR``: also on CMSIS-DSP itself).
  ``--no-run`` leaves out what needs QEMU.

Budget: every image within 16 KiB of flash and 4 KiB of RAM (the linker
script's regions are exactly that, so a larger image does not even link),
the core within 2 KiB of flash. Exit status 1 when over budget, 2 when a
tool is missing or a run fails.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

TARGETS = ("cortex-m3", "cortex-m4")
CTRLS = ("design", "generic")
"""The step the application calls: specialised to the design (default) or generic (CTRL=generic)."""
STEP_FUNCTION = {"design": "pb_ctrl_step_design_q", "generic": "pb_ctrl_step_q"}
STEP_LABEL = {"design": "specialised pb_ctrl_step_design_q", "generic": "generic pb_ctrl_step_q"}
SIZE = "arm-none-eabi-size"
NM = "arm-none-eabi-nm"
FLASH_BUDGET = 16 * 1024
RAM_BUDGET = 4 * 1024
CORE_FLASH_BUDGET = 2 * 1024
CORE_OBJECT = "core/pb_control.o"
CORE_OBJECTS = (CORE_OBJECT, "gen/pb_ctrl_step_design.o")
"""The controller core in an image: the hand-written step and its init/reset, and the generated step."""
REPLY_TIMEOUT_S = 5.0
FLASH_SECTIONS = (".text", ".ARM.exidx", ".data")
RAM_SECTIONS = (".data", ".bss", ".stack")
TOOL_TIMEOUT_S = 60.0


@dataclass
class TargetSize:
    target: str
    elf: Path
    sections: dict[str, int]
    objects: dict[str, tuple[int, int, int]]   # name -> (text, data, bss) of the .o
    linked: dict[str, tuple[int, int]]         # name -> (flash, RAM) bytes kept in the image
    archive_members: list[str] = field(default_factory=list)
    ctrl: str = "design"

    @property
    def label(self) -> str:
        return self.target if self.ctrl == "design" else f"{self.target} CTRL={self.ctrl}"

    @property
    def flash(self) -> int:
        return sum(self.sections.get(s, 0) for s in FLASH_SECTIONS)

    @property
    def ram(self) -> int:
        return sum(self.sections.get(s, 0) for s in RAM_SECTIONS)

    @property
    def core_flash(self) -> int:
        """Flash the image keeps of the core's objects (CORE_OBJECTS)."""
        return sum(self.linked.get(o, (0, 0))[0] for o in CORE_OBJECTS)

    def over_budget(self) -> list[str]:
        out = []
        if self.flash > FLASH_BUDGET:
            out.append(f"{self.label}: flash {self.flash} B > {FLASH_BUDGET} B")
        if self.ram > RAM_BUDGET:
            out.append(f"{self.label}: RAM {self.ram} B > {RAM_BUDGET} B")
        if self.core_flash > CORE_FLASH_BUDGET:
            out.append(f"{self.label}: core {self.core_flash} B > {CORE_FLASH_BUDGET} B")
        return out


def _run(cmd: list[str]) -> str:
    return subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=TOOL_TIMEOUT_S).stdout


def elf_sections(elf: Path) -> dict[str, int]:
    """Section name -> size, from ``arm-none-eabi-size -A``."""
    out = {}
    for line in _run([SIZE, "-A", str(elf)]).splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0].startswith(".") and parts[1].isdigit():
            out[parts[0]] = int(parts[1])
    return out


def object_sizes(objs: list[Path], root: Path) -> dict[str, tuple[int, int, int]]:
    """Object (relative to root) -> (text, data, bss), from ``arm-none-eabi-size`` (Berkeley)."""
    out = {}
    for line in _run([SIZE, *map(str, objs)]).splitlines()[1:]:
        text, data, bss, _dec, _hex, name = line.split(None, 5)
        out[Path(name).resolve().relative_to(root.resolve()).as_posix()] = (int(text), int(data), int(bss))
    return out


_MAP_ENTRY = re.compile(r"^\s+(?:\S+\s+)?0x([0-9a-f]+)\s+0x([0-9a-f]+)\s+(\S+)$")
_MAP_OUTPUT = re.compile(r"^(\.\S+)(?:\s+0x[0-9a-f]+\s+0x[0-9a-f]+(?:\s+load address 0x[0-9a-f]+)?)?\s*$")
_FLASH_OUT = {".text", ".ARM.exidx"}
_RAM_OUT = {".bss", ".stack"}
_BOTH_OUT = {".data"}  # runs from RAM, its initial image is in flash


def linked_by_object(map_file: Path, root: Path) -> tuple[dict[str, tuple[int, int]], list[str]]:
    """(flash, RAM) bytes each input file keeps in the image, and the archive members pulled in.

    From the GNU ld map: under "Linker script and memory map", each output
    section (a line starting with its name) lists its input sections
    (``.text.x  0xADDR  0xSIZE  file``, the name possibly on the line
    before); only the image's sections count (.text, .ARM.exidx, .data,
    .bss, .stack), not .comment, attributes or debug information. Archive
    members come from "Archive member included ...".
    """
    text = map_file.read_text()
    members = []
    head, _, rest = text.partition("Discarded input sections")
    for line in head.splitlines():
        m = re.match(r"^(\S+\.a)\((\S+)\)$", line.strip())
        if m:
            members.append(f"{Path(m.group(1)).name}({m.group(2)})")
    _, _, layout = rest.partition("Linker script and memory map")
    kept: dict[str, tuple[int, int]] = {}
    out_section = ""
    for line in layout.splitlines():
        o = _MAP_OUTPUT.match(line)
        if o:
            out_section = o.group(1)
            continue
        m = _MAP_ENTRY.match(line)
        if not m or out_section not in _FLASH_OUT | _RAM_OUT | _BOTH_OUT:
            continue
        size, name = int(m.group(2), 16), m.group(3)
        if size == 0 or not (name.endswith(".o") or name.endswith(")")):
            continue
        try:
            key = Path(name).resolve().relative_to(root.resolve()).as_posix()
        except ValueError:
            key = re.sub(r"^.*/", "", name)  # a library member: libc_nano.a(lib_a-memcpy.o)
        flash, ram = kept.get(key, (0, 0))
        if out_section in _FLASH_OUT | _BOTH_OUT:
            flash += size
        if out_section in _RAM_OUT | _BOTH_OUT:
            ram += size
        kept[key] = (flash, ram)
    return kept, members


def measure(target: str, out_dir: Path, ctrl: str = "design") -> TargetSize:
    elf = out_dir / f"pipebot-fw-{target}.elf"
    objroot = out_dir / f"obj-{target}"
    objs = sorted(objroot.rglob("*.o"))
    kept, members = linked_by_object(out_dir / f"pipebot-fw-{target}.map", objroot)
    return TargetSize(target, elf, elf_sections(elf), object_sizes(objs, objroot), kept, members, ctrl)


def build_and_measure(build_dir: Path, config_path: str | None = None) -> tuple[dict[str, Any], list[TargetSize]]:
    """The design document and the size of every image (each target, each step)."""
    from pipebot.designer import config
    from pipebot.designer.design import make_design
    from pipebot.designer.firmware_build import build_firmware

    cfg = config.load(path=config_path) if config_path else config.load(preset="paper")
    doc = make_design(cfg).doc
    out = []
    for target in TARGETS:
        for ctrl in CTRLS:
            art = build_firmware(doc, build_dir, target=target, ctrl=ctrl)
            assert art.elf is not None
            out.append(measure(target, art.elf.parent, ctrl))
    return doc, out


# ---- the control step: flash, stack, instructions ---------------------------------

def _bench():
    """benchmarks/bench_cmsis_compare.py (not a package: loaded from its path, once)."""
    name = "pipebot_bench_cmsis_compare"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, REPO / "benchmarks" / "bench_cmsis_compare.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]


def symbol_size(elf: Path, name: str) -> int:
    """Bytes of a function in the image (``arm-none-eabi-nm -S``); 0 if the linker dropped it."""
    for line in _run([NM, "-S", str(elf)]).splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[3] == name:
            return int(parts[1], 16)
    return 0


def step_stack(target: str, gen: Path) -> dict[str, int]:
    """Static stack of each step function: its source compiled alone with the image's flags and -fstack-usage."""
    fw = REPO / "firmware"
    env = {k: v for k, v in os.environ.items() if k not in ("CFLAGS", "CPPFLAGS", "CM_CFLAGS")}
    flags = subprocess.run(["make", "-s", "-C", str(fw), f"{target}-flags"], capture_output=True, text=True,
                           check=True, timeout=TOOL_TIMEOUT_S, env=env).stdout.split()
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for ctrl, src in (("generic", fw / "core" / "pb_control.c"), ("design", gen / "pb_ctrl_step_design.c")):
            obj = Path(tmp) / f"{ctrl}.o"
            _run(["arm-none-eabi-gcc", f"-I{fw / 'core'}", f"-I{gen}", *flags, "-fstack-usage", "-c", "-o",
                  str(obj), str(src)])
            for line in obj.with_suffix(".su").read_text().splitlines():
                loc, nbytes, _kind = line.rsplit(None, 2)
                if loc.rsplit(":", 1)[-1] == STEP_FUNCTION[ctrl]:
                    out[ctrl] = int(nbytes)
    return out


@dataclass
class StepCost:
    target: str
    step: str                      # "design", "generic", "cmsis", "cmsis-dsp"
    instructions: tuple[int, float, int] | None  # min / median / max; None with --no-run
    flash: int
    stack: int
    image_stack: int | None = None  # the image's stack high-water mark after the run (PIL_HELLO)
    steps: int = 0
    bit_identical: bool | None = None  # the torques equal the recording's


def pil_paper3(elf: Path, target: str, wire, rec) -> tuple[list[int], int, bool]:
    """Replay the recorded inputs to the image in lockstep over PIL: instructions per step, stack, torques equal."""
    from pipebot.hil.links import pil
    from pipebot.hil.links.serial_link import SerialLink

    def recv(link, deadline):
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise RuntimeError(f"{elf.name}: no answer from the firmware in QEMU within {REPLY_TIMEOUT_S:g} s")
            got = link.recv(left)
            if got is not None:
                return wire.decode(*got)

    equal, v_ref = True, None
    with pil.QemuFirmware(elf, target, wire=wire) as q:
        link = SerialLink(q.port, {m.can_id & 0xFF: m.can_id for m in wire.by_name.values()})
        for k, (x, w, v) in enumerate(zip(rec.x, rec.omega, rec.v_ref)):
            if v != v_ref:
                link.send(*wire.encode("SETPOINT", {"V_REF": v, "MODE": 0}))
                name, _ = recv(link, time.monotonic() + REPLY_TIMEOUT_S)
                assert name == "STATUS", name
                v_ref = v
            link.send(*wire.encode("IMU", {"PHI": x[0], "PHIDOT": x[1], "PSI": x[2], "PSIDOT": x[3]}))
            link.send(*wire.encode("WHEELS", {"OMEGA1": w[0], "OMEGA2": w[1], "OMEGA3": w[2], "STEP": k}))
            link.send(*wire.encode("SYNC", {"STEP": k}))
            deadline = time.monotonic() + REPLY_TIMEOUT_S
            name, raw = recv(link, deadline)
            while name != "TORQUE":
                name, raw = recv(link, deadline)
            equal = equal and [raw["TAU1"], raw["TAU2"], raw["TAU3"]] == rec.tau[k] and raw["STEP"] == k
        counts = [n for _, n in q.instructions()]
        stack = q.query().stack_used
    return counts, stack, equal


def _summary(counts: list[int]) -> tuple[int, float, int]:
    return min(counts), statistics.median(counts), max(counts)


def step_costs(doc: dict[str, Any], sizes: list[TargetSize], build_dir: Path, run: bool,
               cmsis_dsp: Path | None = None) -> list[StepCost]:
    """Both pipebot steps and the CMSIS-style step, per target, on the paper-3 inputs."""
    from pipebot.hil.links.wire_codec import Wire

    b = _bench()
    gen = build_dir.resolve() / "generated"
    rec = wire = None
    if run:
        rec_dir = build_dir.resolve() / "size_report" / "paper-3"
        if not (rec_dir / "can.log").is_file():
            b.record_paper3(doc, build_dir.resolve(), rec_dir)
        rec = b.read_recording(rec_dir, gen / "pipebot.dbc")
        wire = Wire(gen / "pipebot.dbc")
    out = []
    for target in TARGETS:
        stack = step_stack(target, gen)
        for s in (s for s in sizes if s.target == target):
            cost = StepCost(target, s.ctrl, None, symbol_size(s.elf, STEP_FUNCTION[s.ctrl]), stack[s.ctrl])
            if run:
                counts, cost.image_stack, cost.bit_identical = pil_paper3(s.elf, target, wire, rec)
                if not cost.bit_identical:
                    raise RuntimeError(f"{s.label}: the torques over PIL differ from the sil recording's")
                cost.instructions, cost.steps = _summary(counts), len(counts)
            out.append(cost)
        images = [("cmsis", b.build(doc, build_dir.resolve(), target))]
        if cmsis_dsp is not None:
            images.append(("cmsis-dsp", b.build(doc, build_dir.resolve(), target, cmsis_dsp.resolve())))
        for step, img in images:
            cost = StepCost(target, step, None, img.flash["cmsis"], img.stack["cmsis"])
            if run:
                with b.qemu_console.QemuConsole(img.elf, target) as q:
                    tr = b.run_inputs(q, rec.x, rec.omega, rec.v_ref, prime=False)
                counts = b.instructions(tr.ticks["cmsis"])
                cost.instructions, cost.steps = _summary(counts), len(counts)
                cost.bit_identical = tr.tau["cmsis"] == rec.tau
            out.append(cost)
    return out


def _pct(a: int, b: int) -> str:
    return f"{100.0 * a / b:.0f}%"


COST_LABEL = {**STEP_LABEL, "cmsis": "CMSIS-style (bench_cmsis_compare re-implementation)",
              "cmsis-dsp": "CMSIS-DSP itself (--cmsis-dsp)"}


def render(sizes: list[TargetSize], costs: list[StepCost] | None = None, markdown: bool = False) -> str:
    lines = []
    rows = [("image", "flash B", "of 16 KiB", "RAM B", "of 4 KiB", "text", "data", "bss", "stack",
             "core B", "of 2 KiB")]
    for s in sizes:
        sec = s.sections
        rows.append((s.label, str(s.flash), _pct(s.flash, FLASH_BUDGET), str(s.ram), _pct(s.ram, RAM_BUDGET),
                     str(sec.get(".text", 0) + sec.get(".ARM.exidx", 0)), str(sec.get(".data", 0)),
                     str(sec.get(".bss", 0)), str(sec.get(".stack", 0)), str(s.core_flash),
                     _pct(s.core_flash, CORE_FLASH_BUDGET)))
    lines += _table(rows, markdown)
    lines.append("")
    if costs:
        run = any(c.instructions for c in costs)
        head = ("core", "step", *(("instructions min", "median", "max") if run else ()), "step flash B",
                "step stack B", *(("image stack B", "torques = sil") if run else ()))
        rows = [head]
        for c in costs:
            cells = [c.target, COST_LABEL[c.step]]
            if run:
                lo, med, hi = c.instructions or (0, 0, 0)
                cells += [str(lo), f"{med:g}", str(hi)]
            cells += [str(c.flash), str(c.stack)]
            if run:
                same = "-" if c.bit_identical is None else ("yes" if c.bit_identical else "no")
                cells += [str(c.image_stack) if c.image_stack is not None else "-", same]
            rows.append(tuple(cells))
        lines += _table(rows, markdown)
        lines.append("")
    default = [s for s in sizes if s.ctrl == "design"]
    names = sorted({n for s in default for n in s.objects} | {n for s in default for n in s.linked if "(" in n})
    rows = [("object", *(f"{s.target} .o text/data/bss" for s in default),
             *(f"{s.target} linked flash/RAM" for s in default))]
    for n in names:
        cells = []
        for s in default:
            o = s.objects.get(n)
            cells.append("/".join(map(str, o)) if o else "-")
        for s in default:
            cells.append("/".join(map(str, s.linked.get(n, (0, 0)))))
        rows.append((n, *cells))
    lines += _table(rows, markdown)
    lines.append("")
    for s in sizes:
        libs = ", ".join(s.archive_members) or "none"
        lines.append(f"{s.label}: library members linked: {libs}")
    return "\n".join(lines)


def _table(rows, markdown: bool) -> list[str]:
    if markdown:
        from pipebot.hil.results.report import md_row  # cells escaped: a "|" cannot split a row

        return [md_row(rows[0]), "|" + "---|" * len(rows[0])] + [md_row(r) for r in rows[1:]]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
            for r in rows]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--build", default=str(REPO / "build"), help="build folder (default: build/)")
    ap.add_argument("--config", default=None, help="design TOML (default: the paper preset)")
    ap.add_argument("--markdown", action="store_true", help="tables in Markdown")
    ap.add_argument("--no-run", action="store_true", help="sizes only: no QEMU run, no instruction counts")
    ap.add_argument("--cmsis-dsp", default=None, metavar="DIR", help="a CMSIS-DSP checkout: add its step's figures")
    args = ap.parse_args(argv)
    if shutil.which("arm-none-eabi-gcc") is None or shutil.which(SIZE) is None:
        print("size_report: arm-none-eabi-gcc is not installed; `apt-get install --no-install-recommends "
              "gcc-arm-none-eabi libnewlib-arm-none-eabi`", file=sys.stderr)
        return 2
    if not args.no_run and shutil.which("qemu-system-arm") is None:
        print("size_report: qemu-system-arm is not installed (`apt-get install --no-install-recommends "
              "qemu-system-arm`); --no-run gives the sizes without it", file=sys.stderr)
        return 2
    build = Path(args.build)
    doc, sizes = build_and_measure(build, args.config)
    try:
        costs = step_costs(doc, sizes, build, not args.no_run, Path(args.cmsis_dsp) if args.cmsis_dsp else None)
    except Exception as exc:  # noqa: BLE001 - one line for any failed stage (QEMU, the recording, a build)
        print(f"size_report: {exc}", file=sys.stderr)
        return 2
    gcc = _run(["arm-none-eabi-gcc", "--version"]).splitlines()[0]
    print(f"machine: {platform.machine()} {platform.system()} {platform.release()}; {gcc}; "
          f"design {doc['design_hash'][:16]}")
    print(render(sizes, costs, args.markdown))
    over = [line for s in sizes for line in s.over_budget()]
    for line in over:
        print(f"OVER BUDGET: {line}")
    if not over:
        print(f"within budget: flash <= {FLASH_BUDGET} B, RAM <= {RAM_BUDGET} B, core <= {CORE_FLASH_BUDGET} B")
    return 1 if over else 0


if __name__ == "__main__":
    sys.exit(main())
