"""Flash and RAM of the Cortex-M images, per image, per object file and per library member, against the budget.

Per image (``arm-none-eabi-size -A`` on the ELF): flash = .text (vectors,
code, constants) + .ARM.exidx + .data's load image; RAM = .data + .bss +
.stack (the reserved stack, PB_STACK_SIZE in pb_cm.ld). Per object file
(``arm-none-eabi-size`` on the .o, before the linker drops unused sections)
and what of it the linker kept (from the link map), and the library members
linked. The controller core's share: what the image keeps of
core/pb_control.o and of gen/pb_ctrl_step_design.o.
"""
from __future__ import annotations

import re
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent.parent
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


def run_tool(cmd: list[str]) -> str:
    """``cmd``'s standard output (a failure raises; every run bounded by TOOL_TIMEOUT_S)."""
    return subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=TOOL_TIMEOUT_S).stdout


def elf_sections(elf: Path) -> dict[str, int]:
    """Section name -> size, from ``arm-none-eabi-size -A``."""
    out = {}
    for line in run_tool([SIZE, "-A", str(elf)]).splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0].startswith(".") and parts[1].isdigit():
            out[parts[0]] = int(parts[1])
    return out


def object_sizes(objs: list[Path], root: Path) -> dict[str, tuple[int, int, int]]:
    """Object (relative to root) -> (text, data, bss), from ``arm-none-eabi-size`` (Berkeley)."""
    out = {}
    for line in run_tool([SIZE, *map(str, objs)]).splitlines()[1:]:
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
