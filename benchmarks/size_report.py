"""Flash and RAM of the Cortex-M firmware images, against the budget.

    python benchmarks/size_report.py [--build DIR] [--config FILE] [--markdown]

Builds ``cortex-m3`` and ``cortex-m4`` (designer.firmware_build.build_firmware,
exactly what ``pipebot build --target`` runs; default design: the built-in
``paper`` preset) and prints per target:

- the image (``arm-none-eabi-size -A`` on the ELF): flash = .text (vectors,
  code, constants) + .ARM.exidx + .data's load image; RAM = .data + .bss +
  .stack (the reserved stack, PB_STACK_SIZE in pb_cm.ld);
- per object file (``arm-none-eabi-size`` on the .o, before the linker drops
  unused sections) and what of it the linker kept (from the link map);
- the controller core's share: pb_control.o, which holds pb_ctrl_step_q and
  every pb_q.h primitive (static inline, so inlined into it: pb_q has no
  object of its own);
- the libraries linked (archive members from the map: which libc and libgcc
  helpers).

Budget: the whole image within 16 KiB of flash and 4 KiB of RAM (the
linker script's regions are exactly that, so a larger image does not even
link), the core within 2 KiB of flash. Exit status 1 when over budget.
"""
from __future__ import annotations

import argparse
import platform
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

TARGETS = ("cortex-m3", "cortex-m4")
SIZE = "arm-none-eabi-size"
FLASH_BUDGET = 16 * 1024
RAM_BUDGET = 4 * 1024
CORE_FLASH_BUDGET = 2 * 1024
CORE_OBJECT = "core/pb_control.o"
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

    @property
    def flash(self) -> int:
        return sum(self.sections.get(s, 0) for s in FLASH_SECTIONS)

    @property
    def ram(self) -> int:
        return sum(self.sections.get(s, 0) for s in RAM_SECTIONS)

    @property
    def core_flash(self) -> int:
        text, data, _ = self.objects[CORE_OBJECT]
        return text + data

    def over_budget(self) -> list[str]:
        out = []
        if self.flash > FLASH_BUDGET:
            out.append(f"{self.target}: flash {self.flash} B > {FLASH_BUDGET} B")
        if self.ram > RAM_BUDGET:
            out.append(f"{self.target}: RAM {self.ram} B > {RAM_BUDGET} B")
        if self.core_flash > CORE_FLASH_BUDGET:
            out.append(f"{self.target}: core {self.core_flash} B > {CORE_FLASH_BUDGET} B")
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


def measure(target: str, out_dir: Path) -> TargetSize:
    elf = out_dir / f"pipebot-fw-{target}.elf"
    objroot = out_dir / f"obj-{target}"
    objs = sorted(objroot.rglob("*.o"))
    kept, members = linked_by_object(out_dir / f"pipebot-fw-{target}.map", objroot)
    return TargetSize(target, elf, elf_sections(elf), object_sizes(objs, objroot), kept, members)


def build_and_measure(build_dir: Path, config_path: str | None = None) -> list[TargetSize]:
    from designer import config
    from designer.design import make_design
    from designer.firmware_build import build_firmware

    cfg = config.load(path=config_path) if config_path else config.load(preset="paper")
    doc = make_design(cfg).doc
    out = []
    for target in TARGETS:
        art = build_firmware(doc, build_dir, target=target)
        assert art.elf is not None
        out.append(measure(target, art.elf.parent))
    return out


def _pct(a: int, b: int) -> str:
    return f"{100.0 * a / b:.0f}%"


def render(sizes: list[TargetSize], markdown: bool = False) -> str:
    lines = []
    rows = [("target", "flash B", "of 16 KiB", "RAM B", "of 4 KiB", "text", "data", "bss", "stack",
             "core B", "of 2 KiB")]
    for s in sizes:
        sec = s.sections
        rows.append((s.target, str(s.flash), _pct(s.flash, FLASH_BUDGET), str(s.ram), _pct(s.ram, RAM_BUDGET),
                     str(sec.get(".text", 0) + sec.get(".ARM.exidx", 0)), str(sec.get(".data", 0)),
                     str(sec.get(".bss", 0)), str(sec.get(".stack", 0)), str(s.core_flash),
                     _pct(s.core_flash, CORE_FLASH_BUDGET)))
    lines += _table(rows, markdown)
    lines.append("")
    names = sorted({n for s in sizes for n in s.objects} | {n for s in sizes for n in s.linked if "(" in n})
    rows = [("object", *(f"{s.target} .o text/data/bss" for s in sizes),
             *(f"{s.target} linked flash/RAM" for s in sizes))]
    for n in names:
        cells = []
        for s in sizes:
            o = s.objects.get(n)
            cells.append("/".join(map(str, o)) if o else "-")
        for s in sizes:
            cells.append("/".join(map(str, s.linked.get(n, (0, 0)))))
        rows.append((n, *cells))
    lines += _table(rows, markdown)
    lines.append("")
    for s in sizes:
        libs = ", ".join(s.archive_members) or "none"
        lines.append(f"{s.target}: library members linked: {libs}")
    return "\n".join(lines)


def _table(rows, markdown: bool) -> list[str]:
    if markdown:
        out = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
        out += ["| " + " | ".join(r) + " |" for r in rows[1:]]
        return out
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
            for r in rows]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--build", default=str(REPO / "build"), help="build folder (default: build/)")
    ap.add_argument("--config", default=None, help="design TOML (default: the paper preset)")
    ap.add_argument("--markdown", action="store_true", help="tables in Markdown")
    args = ap.parse_args(argv)
    if shutil.which("arm-none-eabi-gcc") is None or shutil.which(SIZE) is None:
        print("size_report: arm-none-eabi-gcc is not installed; `apt-get install --no-install-recommends "
              "gcc-arm-none-eabi libnewlib-arm-none-eabi`", file=sys.stderr)
        return 2
    sizes = build_and_measure(Path(args.build), args.config)
    gcc = _run(["arm-none-eabi-gcc", "--version"]).splitlines()[0]
    print(f"machine: {platform.machine()} {platform.system()} {platform.release()}; {gcc}")
    print(render(sizes, args.markdown))
    over = [line for s in sizes for line in s.over_budget()]
    for line in over:
        print(f"OVER BUDGET: {line}")
    if not over:
        print(f"within budget: flash <= {FLASH_BUDGET} B, RAM <= {RAM_BUDGET} B, core <= {CORE_FLASH_BUDGET} B")
    return 1 if over else 0


if __name__ == "__main__":
    sys.exit(main())
