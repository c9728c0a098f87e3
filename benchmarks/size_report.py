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
  image in QEMU with ``-icount shift=7``: hil/links/pil/, PIL_CYCLES; every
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
import platform
import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
for _path in (REPO, REPO / "benchmarks"):  # the parts are the packages fw_size and cmsis_dsp (benchmarks/)
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))

from fw_size import image_sizes, step_costs  # noqa: E402
from fw_size.image_sizes import (CORE_FLASH_BUDGET, FLASH_BUDGET, RAM_BUDGET, SIZE, STEP_LABEL,  # noqa: E402
                                 TargetSize, run_tool)
from fw_size.step_costs import StepCost  # noqa: E402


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
        from pipebot.hil.results.markdown_table import md_row  # cells escaped: a "|" cannot split a row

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
    doc, sizes = image_sizes.build_and_measure(build, args.config)
    try:
        costs = step_costs.step_costs(doc, sizes, build, not args.no_run, Path(args.cmsis_dsp) if args.cmsis_dsp else None)
    except Exception as exc:  # noqa: BLE001 - one line for any failed stage (QEMU, the recording, a build)
        print(f"size_report: {exc}", file=sys.stderr)
        return 2
    gcc = run_tool(["arm-none-eabi-gcc", "--version"]).splitlines()[0]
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
