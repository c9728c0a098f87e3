"""What CMSIS-DSP's arm_mat_vec_mult_q31 + arm_pid_q31 would cost for pipebot's step, and what they would compute.

    python benchmarks/bench_cmsis_compare.py [--build DIR] [--run DIR] [--cores cortex-m3,cortex-m4] [--json]

Measured, not quoted:

1. builds the comparison image (benchmarks/cmsis_dsp/cl_bench_main.c) for
   each core with the product's compiler and flags (``make -s
   cortex-mN-flags`` / ``cortex-m-ldflags`` in firmware/): the CMSIS-style
   step (benchmarks/cmsis_dsp/cl_ctrl.h: one q31 matrix-vector product for
   u = -K x_s, three q31 PIDs on the wheel velocity errors, summed and
   saturated; the CMSIS functions re-implemented from their documented
   algorithms), pipebot's generic ``pb_ctrl_step_q`` and its step
   specialised to the design ``pb_ctrl_step_design_q``, side by side;
2. records paper-3 over sil (``pipebot hil --scenario paper-3 --transport
   sil -o RUN``; or ``--run`` names a run folder) and reads the raw inputs
   and pipebot's torques back from its ``can.log``;
3. runs the image in QEMU (``-icount shift=7``) on those inputs: every step
   of every variant is timed with SysTick as the PIL link times the product
   (instructions = round(ticks * 40 / 128)), and its torques returned;
4. checks that pipebot's two steps give exactly the recorded torques and
   that the CMSIS-style torques are those of its bit-true model
   (benchmarks/cmsis_dsp/cmsis_like.py), then measures how far the
   CMSIS-style torques are from pipebot's and splits each difference into
   its sources (stabilizer product, P, I, D, truncation drift, rounding);
5. runs two stress inputs: a stalled wheel (error held, the integral winds
   up and wraps) and a stall released (wind-up).

Prints the tables (``--json``: the figures). Exit 2 with one line when a
tool is missing or a step fails.
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
for _path in (REPO, REPO / "benchmarks"):  # the stages are the package cmsis_dsp (benchmarks/cmsis_dsp/)
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))

from cmsis_dsp import cl_compare, cl_image, cl_inputs, cl_run, cmsis_like, qemu_console  # noqa: E402
from cmsis_dsp.cl_tools import BenchError, run_tool  # noqa: E402

from pipebot.common.errors import UserError  # noqa: E402 - after the sys.path lines above

CORES = ("cortex-m3", "cortex-m4")


@dataclass
class LibraryCheck:
    """The CMSIS-style step on CMSIS-DSP itself (--cmsis-dsp), against the re-implementation."""

    source: str
    cost: tuple[int, float, int]
    flash: int
    stack: int
    equal: bool  # its torques == the re-implementation's on every step (paper-3 from zero and primed)


@dataclass
class CoreResult:
    core: str
    overhead: int                              # instructions of the timing around an empty call
    cost: dict[str, tuple[int, float, int]]    # variant -> min / median / max instructions
    flash: dict[str, int]
    stack: dict[str, int]
    pipebot_equal: bool                        # generic and design == the recorded torques
    diff_zero: cl_compare.Difference
    diff_primed: cl_compare.Difference
    stall_first_negative: int | None           # CMSIS-style: first step a torque < 0 under a stall
    stall_pipebot: list[int]                   # pipebot's torques at the end of the stall
    windup: dict[str, list[int]]               # variant -> torques at the end of the release
    library: LibraryCheck | None = None


def _cost(*ticks: list[int]) -> tuple[int, float, int]:
    ins = cl_run.instructions([t for tk in ticks for t in tk])
    return min(ins), statistics.median(ins), max(ins)


def _open(doc, image: cl_image.Image):
    q = qemu_console.QemuConsole(image.elf, image.core).__enter__()
    if not q.ready.startswith(f"CLB READY core={image.core[-1]} design={doc['design_hash'][:8]}"):
        q.close()
        raise BenchError(f"{image.elf.name}: unexpected greeting {q.ready!r}")
    return q


def library_check(doc, image: cl_image.Image, rec: cl_inputs.Recording, zero: cl_run.Trace, primed: cl_run.Trace,
                  source: str) -> LibraryCheck:
    """The library image on paper-3 from zero and primed: cost, and torques equal to the re-implementation's."""
    q = _open(doc, image)
    try:
        inputs = (rec.x, rec.omega, rec.v_ref)
        lz, lp = cl_run.run_inputs(q, *inputs, prime=False), cl_run.run_inputs(q, *inputs, prime=True)
    finally:
        q.close()
    return LibraryCheck(source, _cost(lz.ticks["cmsis"], lp.ticks["cmsis"]), image.flash["cmsis"],
                        image.stack["cmsis"], lz.tau["cmsis"] == zero.tau["cmsis"] and lp.tau["cmsis"] == primed.tau["cmsis"])


def measure_core(doc, fx, image: cl_image.Image, rec: cl_inputs.Recording,
                 library: tuple[cl_image.Image, str] | None = None) -> CoreResult:
    """Every figure of one core: the steps' cost, flash and stack, the torques against pipebot's, the stress runs."""
    q = _open(doc, image)
    try:
        n = q.ask("N", cl_run.STEP_TIMEOUT_S).split()
        overhead = cl_run.instructions([int(n[1])])[0]
        inputs = (rec.x, rec.omega, rec.v_ref)
        zero = cl_run.run_inputs(q, *inputs, prime=False)
        primed = cl_run.run_inputs(q, *inputs, prime=True)
        stall_in = cl_inputs.stall_inputs(doc, cl_inputs.STALL_STEPS, 0)
        windup_in = cl_inputs.stall_inputs(doc, cl_inputs.WINDUP_STALL, cl_inputs.WINDUP_RELEASE)
        stall = cl_run.run_inputs(q, *stall_in, prime=True)
        windup = cl_run.run_inputs(q, *windup_in, prime=True)
    finally:
        q.close()
    equal = zero.tau["generic"] == rec.tau and zero.tau["design"] == rec.tau
    cost = {v: _cost(zero.ticks[v], primed.ticks[v]) for v in cl_run.VARIANTS}
    neg = next((k for k, t in enumerate(stall.tau["cmsis"]) if min(t) < 0), None)
    for tr, ins in ((stall, stall_in), (windup, windup_in)):
        cl_compare.compare(doc, fx, ins, tr.tau["cmsis"], prime=True)  # the model agrees on the stress inputs too
    return CoreResult(image.core, overhead, cost, image.flash, image.stack, equal,
                      cl_compare.compare(doc, fx, inputs, zero.tau["cmsis"], prime=False),
                      cl_compare.compare(doc, fx, inputs, primed.tau["cmsis"], prime=True),
                      neg, stall.tau["generic"][-1], {v: windup.tau[v][-1] for v in cl_run.VARIANTS},
                      library_check(doc, *library[:1], rec, zero, primed, library[1]) if library else None)


@dataclass
class Report:
    design: str
    run: str
    steps: int
    scales: dict[str, int]
    cores: list[CoreResult] = field(default_factory=list)


def _describe(root: Path) -> str:
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        commit = ""
    return f"{root}" + (f" at {commit}" if commit else "")


def measure(build_dir: Path, run_dir: Path | None, cores: tuple[str, ...] = CORES,
            config_path: str | None = None, cmsis_dsp: Path | None = None) -> Report:
    """Build, record (unless ``run_dir`` holds a run), run on every core; the figures.

    ``cmsis_dsp``: a CMSIS-DSP checkout, to run the same step on the library
    itself beside the re-implementation (:class:`LibraryCheck`).
    """
    from pipebot.designer import config
    from pipebot.designer.design import make_design

    cfg = config.load(path=config_path) if config_path else config.load(preset="paper")
    design = make_design(cfg)
    doc, fx = design.doc, design.fixed
    build_dir = build_dir.resolve()
    images = [cl_image.build(doc, build_dir, c) for c in cores]
    libs = [(cl_image.build(doc, build_dir, c, cmsis_dsp.resolve()), _describe(cmsis_dsp)) for c in cores] \
        if cmsis_dsp else [None] * len(cores)
    run = run_dir if run_dir is not None and (run_dir / "can.log").is_file() else \
        cl_inputs.record_paper3(doc, build_dir, (run_dir or build_dir / "cmsis_dsp" / "paper-3").resolve())
    rec = cl_inputs.read_recording(run, build_dir / "generated" / "pipebot.dbc")
    s = cmsis_like.scales(doc)
    rep = Report(design.hash[:16], str(run), len(rec.x),
                 {"u_full_scale_Nm": 1 << s.su, "e_full_scale_mps": 1 << s.se, "kp": s.kp, "ki": s.ki, "kd": s.kd})
    rep.cores = [measure_core(doc, fx, img, rec, lib) for img, lib in zip(images, libs)]
    return rep


# ---- output ------------------------------------------------------------------------------

def _table(rows: list[tuple[str, ...]]) -> list[str]:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in rows]


def _fmt_sources(d: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:+.2f}" for k, v in d.items())


def render(rep: Report) -> str:
    out = [f"design {rep.design}; inputs: paper-3 over sil ({rep.steps} steps, {rep.run}/can.log); "
           f"CMSIS-style scales: u, y in q31 of {rep.scales['u_full_scale_Nm']} N*m, e in q31 of "
           f"{rep.scales['e_full_scale_mps']} m/s", ""]
    for c in rep.cores:
        out.append(f"{c.core} (QEMU {qemu_console.MACHINES[c.core]}, -icount shift={qemu_console.ICOUNT_SHIFT}): "
                   f"instructions per call, the call and the timing reads included (an empty function of the "
                   f"same signature measures {c.overhead})")
        rows = [("step", "instructions min", "median", "max", "flash B", "stack B")]
        for v in cl_run.VARIANTS:
            lo, med, hi = c.cost[v]
            rows.append((cl_run.LABELS[v], str(lo), f"{med:g}", str(hi), str(c.flash[v]), str(c.stack[v])))
        if c.library is not None:
            lo, med, hi = c.library.cost
            rows.insert(2, ("CMSIS-DSP itself (its arm_* functions)", str(lo), f"{med:g}", str(hi),
                            str(c.library.flash), str(c.library.stack)))
        out += _table(rows)
        if c.library is not None:
            out.append(f"CMSIS-DSP from {c.library.source}: its torques equal the re-implementation's on every "
                       f"step: {'yes' if c.library.equal else 'NO'}")
        out.append(f"pipebot's two steps on the recorded inputs give the recorded torques: "
                   f"{'yes' if c.pipebot_equal else 'NO'}")
        rows = [("CMSIS-style vs pipebot", "max |dtau| LSB", "at step", "steps != 0",
                 f"max from step {cl_compare.AFTER_STEP}", "median")]
        for name, d in (("state from zero (arm_pid_init_q31)", c.diff_zero), ("primed by hand", c.diff_primed)):
            rows.append((name, str(d.max_lsb), f"{d.at_step} (wheel {d.at_wheel + 1})", f"{d.nonzero_steps}/{d.steps}",
                         str(d.max_after), f"{d.median_abs:g}"))
        out += _table(rows)
        for name, d in (("from zero", c.diff_zero), ("primed", c.diff_primed)):
            out.append(f"  {name}: at the largest difference, LSB: {_fmt_sources(d.sources_at_max)}")
            out.append(f"  {name}: largest |term| over the run, LSB: "
                       + ", ".join(f"{k} {v:.2f}" for k, v in d.sources_max.items()))
            out.append(f"  {name}: largest |term| from step {cl_compare.AFTER_STEP} on, LSB: "
                       + ", ".join(f"{k} {v:.2f}" for k, v in d.sources_max_after.items()))
        neg = "never" if c.stall_first_negative is None else f"from step {c.stall_first_negative}"
        out.append(f"stalled wheels (V_d {cl_inputs.STALL_V_REF_MPS} m/s, w = 0, {cl_inputs.STALL_STEPS} steps): "
                   f"CMSIS-style torque negative {neg} (its integral y wraps); pipebot's stays {c.stall_pipebot}")
        out.append(f"stall {cl_inputs.WINDUP_STALL} steps then turning at V_d/R for {cl_inputs.WINDUP_RELEASE}: "
                   "last torques " + ", ".join(f"{v} {c.windup[v]}" for v in cl_run.VARIANTS))
        out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--build", default=str(REPO / "build"), help="build folder (default: build/)")
    ap.add_argument("--run", default=None, help="a paper-3 run folder with can.log (default: record one)")
    ap.add_argument("--cores", default=",".join(CORES), help="cortex-m3,cortex-m4 (default both)")
    ap.add_argument("--config", default=None, help="design TOML (default: the paper preset)")
    ap.add_argument("--cmsis-dsp", default=None, metavar="DIR",
                    help="a CMSIS-DSP checkout: also run the step on the library itself (never downloaded)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args(argv)
    cores = tuple(c for c in args.cores.split(",") if c)
    bad = [c for c in cores if c not in CORES]
    if bad:
        print(f"bench_cmsis_compare: --cores {','.join(bad)}: choose from {', '.join(CORES)}", file=sys.stderr)
        return 2
    try:
        rep = measure(Path(args.build), Path(args.run) if args.run else None, cores, args.config,
                      Path(args.cmsis_dsp) if args.cmsis_dsp else None)
    except (BenchError, qemu_console.ConsoleError, UserError) as exc:
        print(f"bench_cmsis_compare: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(asdict(rep), indent=2, sort_keys=True, default=str))
        return 0
    gcc = run_tool([cl_image.ARM_CC, "--version"], cl_image.ARM_CC).splitlines()[0]
    print(f"machine: {platform.machine()} {platform.system()} {platform.release()}; {gcc}")
    print(render(rep))
    return 0


if __name__ == "__main__":
    sys.exit(main())
