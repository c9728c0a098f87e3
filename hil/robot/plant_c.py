"""The plant's equations as compiled C, generated from designer/model.py.

Interface (issue 11, shared with hil/batch; change it only with a note here
and in the status file):

- ``PLANT_PARAMS``: names of the float64 constants the equations read, in the
  order of the C's ``params`` array (``designer.model.ModelConstants``).
- ``plant_params(p)``: those constants for one robot, a float64 array.
- ``write_plant_source(out_dir)``: writes ``pb_plant_model.c`` and
  ``pb_plant_model.h``, traced from the Python source by
  hil/robot/model_trace.py. The header declares ::

      void pb_plant_derivatives(const double *params, const double y[6], const double tau[3], double dy[6]);
      void pb_plant_substep(const double *params, double y[6], const double tau[3], double h);
      void pb_plant_period(const double *params, double y[6], const double tau[3], double dt, unsigned substeps);

  ``pb_plant_substep`` is ``designer.model.rk4_substep`` operation for
  operation; ``pb_plant_period`` is ``designer.model.rk4_period``.
- ``CFLAGS_PLANT``: the flags that keep the C bit-exact with the Python.
- ``compiled_plant(build_dir)``: the compiled library loaded with ctypes
  (cached by source hash under ``build_dir/plant/``), or None when it cannot
  be built (``why_no_compiled_plant`` says why).

Where the library lives: only in a folder the caller names (a run's ``--build-dir``, the
plug-in's ``--pipebot-out``/build), or, when none is named (``build_dir=None``), in a folder of
this process's own (``mkdtemp``, mode 0700, removed at exit). Never a default folder under the
working directory: a library loaded with ctypes runs its constructors, so one planted in a
folder the user did not name would run its code (issue 17). A library there that lacks the
plant's functions is a one-line :class:`~pipebot.common.errors.UserError`, not an AttributeError.
"""
from __future__ import annotations

import atexit
import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipebot.designer.model import STATE_NAMES, ModelConstants, RobotParams, _derivatives, rk4_substep
from pipebot.hil.robot.model_trace import TRACE_MATH, Trace, c_function
from pipebot.common.errors import UserError

PLANT_PARAMS: tuple[str, ...] = ModelConstants._fields

# -ffp-contract=off: no fused multiply-add (a*b+c rounded once would differ
# from Python's two roundings). -fno-builtin-sin/-cos: gcc may otherwise merge
# sin(x) and cos(x) into one sincos() call, a different glibc entry point than
# the sin() and cos() CPython's math module calls. No -ffast-math (it would
# reassociate and drop signed zeros); -fno-fast-math undoes one that CFLAGS add.
CFLAGS_PLANT: tuple[str, ...] = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math",
                                 "-fno-builtin-sin", "-fno-builtin-cos")
_SHARED_FLAGS = ("-fPIC", "-shared")
_COMPILE_TIMEOUT_S = 120.0
_LIBRARY = "libpb_plant.so"

_GENERATED = ("generated from designer/model.py by hil/robot/model_trace.py, do not edit\n"
              " * (hil.robot.plant_c.write_plant_source writes it again).")
_UNITS = (
    "Scaling: none. IEEE-754 binary64 throughout, SI units:",
    "  params[PB_PLANT_N_PARAMS]: the constants of designer.model.ModelConstants, in the",
    "    order of the PB_PLANT_P_* indices (kg, m, 1/m, kg*m^2, N/(m/s)^2, m/s);",
    "  y[6] = [x m, v m/s, phi rad, phidot rad/s, psi rad, psidot rad/s];",
    "  tau[3] = wheel torques N*m, held over the call (zero-order hold);",
    "  h, dt = s; dy[6] in the units of y per second.",
    "Overflow: none handled. No saturation or range check: a non-finite input",
    "or constant propagates (inf/NaN), as in the Python model; callers validate",
    "(hil.robot.plant.Plant refuses non-finite torques and states).",
    "Bit-exactness: the same double operations in the same order as the Python",
    "source, with glibc's sin/cos; compile with CFLAGS_PLANT (hil/robot/plant_c.py):",
    "no FMA contraction, no -ffast-math, no sin+cos -> sincos merging.",
)


def plant_params(p: RobotParams) -> np.ndarray:
    """The constants the traced equations read, for one robot, pipe and flow.

    Parameters
    ----------
    p : RobotParams

    Returns
    -------
    ndarray of float64, shape (len(PLANT_PARAMS),)
        ``p.model_constants`` in the order of ``PLANT_PARAMS``.
    """
    return np.array(p.model_constants, dtype=np.float64)


def _symbols(t: Trace) -> tuple[ModelConstants, tuple, tuple]:
    P = ModelConstants(*(t.input(name, f"params[PB_PLANT_P_{name.upper()}]") for name in PLANT_PARAMS))
    y = tuple(t.input(name, f"y[{i}]") for i, name in enumerate(STATE_NAMES))
    u = tuple(t.input(f"tau{i + 1}_Nm", f"tau[{i}]") for i in range(3))
    return P, y, u


def _trace_derivatives() -> Trace:
    t = Trace()
    P, y, u = _symbols(t)
    for i, value in enumerate(_derivatives(P, y, u, TRACE_MATH)):
        t.store(f"dy[{i}]", value)
    return t


def _trace_substep() -> Trace:
    t = Trace()
    P, y, u = _symbols(t)
    for i, value in enumerate(rk4_substep(P, y, u, t.input("h"), TRACE_MATH)):
        t.store(f"y[{i}]", value)
    return t


def _sources() -> tuple[str, str]:
    """The text of pb_plant_model.c and pb_plant_model.h (deterministic: no date)."""
    deriv, sub = _trace_derivatives(), _trace_substep()
    units = "".join(f" * {line}\n" for line in _UNITS)
    indices = "".join(f"#define PB_PLANT_P_{name.upper()} {i}\n" for i, name in enumerate(PLANT_PARAMS))
    h = (f"/*\n * pb_plant_model.h: {_GENERATED}\n *\n"
         f" * The robot's nonlinear model, eqs. (1)-(4) of the paper (docs/model.md), and\n"
         f" * its classical RK4 integration.\n *\n{units} */\n"
         "#ifndef PB_PLANT_MODEL_H\n#define PB_PLANT_MODEL_H\n\n"
         f"#define PB_PLANT_N_PARAMS {len(PLANT_PARAMS)}\n#define PB_PLANT_N_STATE 6\n"
         f"/* Index of each constant in params[] (designer.model.ModelConstants). */\n{indices}\n"
         "/* dy = f(y, tau), eqs. (2)-(4): designer.model._derivatives. */\n"
         "void pb_plant_derivatives(const double *params, const double y[6], const double tau[3], double dy[6]);\n\n"
         "/* One classical RK4 step of h, in place: designer.model.rk4_substep. */\n"
         "void pb_plant_substep(const double *params, double y[6], const double tau[3], double h);\n\n"
         "/* substeps RK4 steps of h = dt / substeps, in place: designer.model.rk4_period\n"
         " * (substeps = 0 leaves y as it is). */\n"
         "void pb_plant_period(const double *params, double y[6], const double tau[3], double dt, "
         "unsigned substeps);\n\n"
         "#endif\n")
    c = (f"/*\n * pb_plant_model.c: {_GENERATED}\n *\n"
         f"{units} *\n * Traced: pb_plant_derivatives {deriv.operations} operations, "
         f"pb_plant_substep {sub.operations}.\n */\n"
         '#include <math.h>\n\n#include "pb_plant_model.h"\n\n'
         + c_function("void pb_plant_derivatives(const double *params, const double y[6], "
                      "const double tau[3], double dy[6])", deriv)
         + "\n"
         + c_function("void pb_plant_substep(const double *params, double y[6], const double tau[3], double h)", sub)
         + "\n"
         "/* The loop of designer.model.rk4_period: the same division for h (the\n"
         " * unsigned converts to double exactly, as Python's int does). */\n"
         "void pb_plant_period(const double *params, double y[6], const double tau[3], double dt, unsigned substeps)\n"
         "{\n    const double h = dt / (double)substeps;\n"
         "    for (unsigned i = 0; i < substeps; ++i) {\n        pb_plant_substep(params, y, tau, h);\n    }\n}\n")
    return c, h


def write_plant_source(out_dir: Path) -> tuple[Path, Path]:
    """Write ``pb_plant_model.c`` and ``pb_plant_model.h``, traced from designer/model.py.

    Parameters
    ----------
    out_dir : Path
        Created if missing. The files are replaced atomically, so processes
        writing the same folder at once each leave complete files.

    Returns
    -------
    (Path, Path)
        The .c and the .h.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    c_text, h_text = _sources()
    paths = (out_dir / "pb_plant_model.c", out_dir / "pb_plant_model.h")
    for path, text in zip(paths, (c_text, h_text)):
        _write_atomic(path, text.encode())
    return paths


def source_hash(cc: str = "gcc") -> str:
    """16 hex digits of the sha256 of the generated C, the header, the flags and the compiler name."""
    c_text, h_text = _sources()
    blob = "\0".join((c_text, h_text, " ".join(CFLAGS_PLANT + _SHARED_FLAGS), cc))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


class PlantBuildError(RuntimeError):
    """The C plant could not be compiled or loaded (the message says why)."""


class PlantLibraryError(UserError):
    """A ``libpb_plant.so`` in the named folder is not the plant pipebot builds (its functions are missing)."""


_FUNCTIONS = ("pb_plant_derivatives", "pb_plant_substep", "pb_plant_period")
_private: dict[int, Path] = {}
_private_lock = threading.Lock()


def private_build_dir() -> Path:
    """This process's own folder for the library when the caller names none (made once, 0700, removed at exit).

    Per process id: a forked worker makes its own (its parent removes the parent's at exit).
    """
    pid = os.getpid()
    with _private_lock:
        if pid not in _private:
            folder = Path(tempfile.mkdtemp(prefix="pipebot-plant-"))
            _private[pid] = folder
            atexit.register(_remove_private, pid, folder)
        return _private[pid]


def _remove_private(pid: int, folder: Path) -> None:
    if os.getpid() == pid:  # not from a forked child that inherited the handler
        shutil.rmtree(folder, ignore_errors=True)


def _folder(build_dir: str | Path | None) -> Path:
    return private_build_dir() if build_dir is None else Path(build_dir)


_DOUBLE_P = ctypes.POINTER(ctypes.c_double)


@dataclass(frozen=True)
class CompiledPlant:
    """The loaded library: the three C functions with their argument types set.

    ``period_unchecked`` is ``pb_plant_period`` without ``argtypes``, for a
    caller that passes exactly ``(LP_c_double, LP_c_double, LP_c_double,
    c_double, c_uint)`` objects it made once: ctypes' per-call conversion costs
    more than the C's 0.9 us (hil.robot.plant.Plant uses it).
    """

    path: Path
    lib: ctypes.CDLL
    derivatives: ctypes._CFuncPtr
    substep: ctypes._CFuncPtr
    period: ctypes._CFuncPtr
    period_unchecked: ctypes._CFuncPtr


def build_plant(build_dir: str | Path | None = None, cc: str = "gcc") -> CompiledPlant:
    """Generate, compile (if not cached) and load the C plant.

    Parameters
    ----------
    build_dir : path, optional
        The library goes to ``build_dir/plant/<source_hash>/libpb_plant.so``; None: under
        :func:`private_build_dir` (never a folder the caller did not name).
    cc : str
        The C compiler (gcc or one that takes its flags).

    Returns
    -------
    CompiledPlant

    Raises
    ------
    PlantBuildError
        No compiler, a failed or timed-out compile, or an unloadable library.
    PlantLibraryError
        The library found there lacks the plant's functions (not one pipebot built).
    """
    folder = _folder(build_dir) / "plant" / source_hash(cc)
    lib_path = folder / _LIBRARY
    if not lib_path.is_file():
        if shutil.which(cc) is None:
            raise PlantBuildError(f"no C compiler {cc!r} on PATH: the plant runs its Python equations")
        c_path, _ = write_plant_source(folder)
        fd, tmp = tempfile.mkstemp(prefix=".libpb_plant.", suffix=".so", dir=folder)
        os.close(fd)
        cmd = [cc, *CFLAGS_PLANT, *_SHARED_FLAGS, "-o", tmp, str(c_path), "-lm"]
        try:
            run = subprocess.run(cmd, capture_output=True, text=True, timeout=_COMPILE_TIMEOUT_S)
        except (OSError, subprocess.TimeoutExpired) as exc:
            Path(tmp).unlink(missing_ok=True)
            raise PlantBuildError(f"compiling the C plant failed: {exc}") from None
        if run.returncode != 0:
            Path(tmp).unlink(missing_ok=True)
            first = (run.stderr.strip().splitlines() or ["(no output)"])[0]
            raise PlantBuildError(f"compiling the C plant failed ({' '.join(cmd)}): {first}")
        os.replace(tmp, lib_path)
    try:
        lib = ctypes.CDLL(str(lib_path.resolve()))
    except OSError as exc:
        raise PlantBuildError(f"loading {lib_path} failed: {exc}") from None
    missing = [name for name in _FUNCTIONS if not hasattr(lib, name)]
    if missing:
        raise PlantLibraryError(f"{lib_path} is not the plant library pipebot builds (no {', '.join(missing)}): "
                                f"delete {folder}/ or choose another build folder")
    d, s, p = lib.pb_plant_derivatives, lib.pb_plant_substep, lib.pb_plant_period
    d.argtypes = [_DOUBLE_P, _DOUBLE_P, _DOUBLE_P, _DOUBLE_P]
    s.argtypes = [_DOUBLE_P, _DOUBLE_P, _DOUBLE_P, ctypes.c_double]
    p.argtypes = [_DOUBLE_P, _DOUBLE_P, _DOUBLE_P, ctypes.c_double, ctypes.c_uint]
    raw = lib["pb_plant_period"]  # a second function object: argtypes stay unset on it
    for f in (d, s, p, raw):
        f.restype = None
    return CompiledPlant(lib_path, lib, d, s, p, raw)


_cache: dict[tuple[str, str], CompiledPlant | str | PlantLibraryError] = {}
_lock = threading.Lock()


def compiled_plant(build_dir: str | Path | None = None, cc: str = "gcc") -> CompiledPlant | None:
    """:func:`build_plant`, once per process and folder; None when it cannot be built.

    The reason for a None is :func:`why_no_compiled_plant` (same arguments). ``build_dir`` None:
    this process's own folder (:func:`private_build_dir`).

    Raises
    ------
    PlantLibraryError
        A library in ``build_dir`` that is not the plant's (every call says so again).
    """
    folder = _folder(build_dir)
    key = (str(folder.resolve()), cc)
    with _lock:
        if key not in _cache:
            try:
                _cache[key] = build_plant(folder, cc)
            except PlantBuildError as exc:
                _cache[key] = str(exc)
            except PlantLibraryError as exc:
                _cache[key] = exc
        got = _cache[key]
    if isinstance(got, PlantLibraryError):
        raise PlantLibraryError(str(got))
    return got if isinstance(got, CompiledPlant) else None


def why_no_compiled_plant(build_dir: str | Path | None = None, cc: str = "gcc") -> str | None:
    """Why :func:`compiled_plant` returned None for these arguments (None if it did not)."""
    got = _cache.get((str(_folder(build_dir).resolve()), cc))
    return got if isinstance(got, str) else None


def _write_atomic(path: Path, data: bytes) -> None:
    if path.is_file() and path.read_bytes() == data:
        return
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)
