"""The batched engine's C library (hil/batch/c/pb_sil_batch.h) through ctypes.

:func:`batch_library` builds it (hil/batch/build.py; cached by make, like the SIL library) or loads
a built one, and checks that this module's mirrors of the C structs have the
library's sizes and field offsets (``pb_batch_layout``), so a struct changed
on one side only is refused at load, not misread at run time.
"""
from __future__ import annotations

import contextlib
import ctypes
import fcntl
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from pipebot.designer.design_file import short_hash
from pipebot.common.errors import UserError
from pipebot.designer.firmware_build import Artifacts
from pipebot.hil.batch.build import build_batch_library

BUILD_LOCK_TIMEOUT_S = 330.0
"""Longest wait for another process's build of the same folder (make itself is bounded at 300 s)."""
PLANT_FOLDER = "batch-plant"
"""Where, in a build folder, the generated plant model (pb_plant_model.c/.h) is written for the library."""

N_COLUMNS = 8  # PB_BATCH_COLUMNS
CHANNELS = 7   # PB_BATCH_CHANNELS
N_ABS = 17     # PB_BATCH_N_ABS
MAX_SEEN = 16  # PB_BATCH_MAX_SEEN
FRAMES_PER_STEP = 9
"""Most frames one step of one robot crosses: SETPOINT and its STATUS, IMU, WHEELS, SYNC and its four answers."""

# pb_batch_result_t.status
RUNNING, DONE, DIVERGED, NO_STATUS, NAN, BAD_CALL = range(6)

CFG_DTYPE = np.dtype([
    ("y0", "f8", 6), ("wheel_radius_m", "f8"), ("imu_bias", "f8", 4), ("imu_std", "f8", 4),
    ("enc_bias", "f8"), ("enc_std", "f8"), ("enc_cpr", "f8"), ("enc_lsb_radps", "f8"),
    ("imu_noise_row", "i4"), ("enc_noise_row", "i4"), ("imu_latency", "u4"), ("enc_latency", "u4"),
    ("imu_fifo_off", "u4"), ("enc_fifo_off", "u4"), ("n_steps", "u4"), ("hold_periods", "u4"),
    ("seg_off", "u4"), ("seg_n", "u4"),
], align=True)
"""pb_batch_robot_cfg_t."""

RESULT_DTYPE = np.dtype([
    ("y", "f8", 6), ("max_abs", "i4", N_ABS), ("steps_done", "u4"), ("sat_steps", "u4"), ("missed_steps", "u4"),
    ("late_answers", "u4"), ("status", "i4"), ("n_seen", "u4"), ("seen", "u1", MAX_SEEN),
    ("last_state", "u1"), ("last_reason", "u1"), ("pad", "u1", 2),
], align=True)
"""pb_batch_result_t."""

FRAME_DTYPE = np.dtype([
    ("step", "u4"), ("can_id", "u4"), ("len", "u1"), ("tx", "u1"), ("handshake", "u1"), ("pad", "u1"),
    ("data", "u1", 8),
], align=True)
"""pb_batch_frame_t."""


class Chan(ctypes.Structure):
    """pb_batch_chan_t: one channel's quantization (Channel.to_raw)."""

    _fields_ = [("scale", ctypes.c_double), ("bound", ctypes.c_double), ("fmt_min", ctypes.c_int32),
                ("fmt_max", ctypes.c_int32), ("sig_min", ctypes.c_int32), ("sig_max", ctypes.c_int32)]


class Batch(ctypes.Structure):
    """pb_batch_t: sizes, the design's constants and the caller's arrays (as addresses)."""

    _fields_ = [
        ("n_robots", ctypes.c_uint32), ("n_params", ctypes.c_uint32), ("substeps", ctypes.c_uint32),
        ("capture_robot", ctypes.c_int32), ("period_s", ctypes.c_double), ("tau_lsb", ctypes.c_double),
        ("chan", Chan * CHANNELS), ("cfg", ctypes.c_void_p), ("params", ctypes.c_void_p),
        ("seg_step", ctypes.c_void_p), ("seg_raw", ctypes.c_void_p), ("imu_fifo", ctypes.c_void_p),
        ("enc_fifo", ctypes.c_void_p), ("imu_noise", ctypes.c_void_p), ("enc_noise", ctypes.c_void_p),
        ("noise_steps", ctypes.c_uint32), ("noise_k0", ctypes.c_uint32), ("out_stride", ctypes.c_uint32),
        ("out_k0", ctypes.c_uint32), ("out_col", ctypes.c_void_p * N_COLUMNS), ("out_fw_state", ctypes.c_void_p),
        ("out_fw_reason", ctypes.c_void_p), ("out_tau_raw", ctypes.c_void_p), ("capture", ctypes.c_void_p),
        ("capture_cap", ctypes.c_uint32), ("capture_n", ctypes.c_uint32),
    ]


def _ctypes_layout(s: type[ctypes.Structure]) -> tuple[int, list[int]]:
    return ctypes.sizeof(s), [getattr(s, name).offset for name, _ in s._fields_]


def _dtype_layout(d: np.dtype) -> tuple[int, list[int]]:
    return d.itemsize, [d.fields[name][1] for name in d.names if name != "pad"]


MIRRORS = {0: ("pb_batch_t", lambda: _ctypes_layout(Batch)), 1: ("pb_batch_robot_cfg_t", lambda: _dtype_layout(CFG_DTYPE)),
           2: ("pb_batch_result_t", lambda: _dtype_layout(RESULT_DTYPE)),
           3: ("pb_batch_frame_t", lambda: _dtype_layout(FRAME_DTYPE)), 4: ("pb_batch_chan_t", lambda: _ctypes_layout(Chan))}


@dataclass(frozen=True)
class BatchLibrary:
    """A loaded libpipebot_batch.so and the folder of the generated sources it was built from."""

    path: Path
    lib: ctypes.CDLL
    generated: Path
    robot_size: int

    @property
    def design_hash32(self) -> int:
        """First 32 bits of the design hash the library was built from."""
        return int(self.lib.pb_sil_design_hash32())


def load(path: str | Path, generated: str | Path | None = None) -> BatchLibrary:
    """Load a built library, declare its functions and check the struct mirrors.

    ``generated`` (the folder with pipebot.dbc) defaults to ``../../generated`` of the library,
    where build_batch_library puts it.
    """
    path = Path(path).resolve()
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as exc:
        raise UserError(f"{path}: cannot load the batch library ({exc})") from None
    sz = ctypes.c_size_t
    sigs = {
        "pb_sil_design_hash32": (ctypes.c_uint32, []),
        "pb_batch_robot_size": (sz, []),
        "pb_batch_layout": (sz, [ctypes.c_uint, ctypes.POINTER(sz), sz]),
        "pb_batch_to_raw": (ctypes.c_int, [ctypes.POINTER(Chan), ctypes.c_double, ctypes.POINTER(ctypes.c_int32)]),
        "pb_batch_init": (None, [ctypes.POINTER(Batch), ctypes.c_void_p]),
        "pb_batch_run": (ctypes.c_uint32, [ctypes.POINTER(Batch), ctypes.c_void_p, ctypes.c_uint32]),
        "pb_batch_results": (None, [ctypes.POINTER(Batch), ctypes.c_void_p, ctypes.c_void_p]),
    }
    for name, (res, args) in sigs.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    for which, (name, mirror) in MIRRORS.items():
        offsets = (sz * 64)()
        size = lib.pb_batch_layout(which, offsets, 64)
        want_size, want_offsets = mirror()
        if size != want_size or list(offsets[:len(want_offsets)]) != want_offsets:
            raise RuntimeError(f"{path}: {name} differs from hil/batch/clib.py's mirror "
                               f"(size {size} vs {want_size}); rebuild the library or fix the mirror")
    gen = Path(generated) if generated is not None else path.parent.parent / "generated"
    return BatchLibrary(path, lib, gen, int(lib.pb_batch_robot_size()))


_loaded: dict[Path, BatchLibrary] = {}
_built: dict[tuple[str, str, str], Path] = {}
_lock = threading.Lock()


def batch_library(doc: dict[str, Any], where: Any, cc: str = "gcc") -> BatchLibrary:
    """The batch library for design ``doc``, built if need be.

    Parameters
    ----------
    where : BatchLibrary, Artifacts, or path
        A loaded library; the :class:`~pipebot.designer.firmware_build.Artifacts` of a
        build (its folder is used); a path to ``libpipebot_batch.so``; or a
        build folder (``pipebot build``'s ``--build-dir``), where the plant
        model is generated and the library made (make rebuilds only what changed).
    cc : str
        The compiler, when it has to be built.

    Raises
    ------
    UserError
        The library was built from another design, or the build failed.
    """
    if isinstance(where, BatchLibrary):
        found = where
    else:
        if isinstance(where, Artifacts):
            where = where.generated.parent
        where = Path(where)
        if where.suffix == ".so":
            key = where.resolve()
        else:
            built = (str(where.resolve()), doc["design_hash"], cc)
            if built not in _built:  # once per process, folder, design and compiler: make is ~30 ms
                from pipebot.hil.robot.plant_c import CFLAGS_PLANT, write_plant_source

                plant_dir = where / PLANT_FOLDER
                with _build_lock(where):  # a sweep's workers may build one folder at once: one make at a time
                    write_plant_source(plant_dir)  # rewrites nothing that did not change: make's timestamps hold
                    _built[built] = build_batch_library(doc, plant_dir, CFLAGS_PLANT, where, cc).resolve()
            key = _built[built]
        with _lock:
            if key not in _loaded:
                _loaded[key] = load(key)
            found = _loaded[key]
    want = short_hash(doc["design_hash"])
    if found.design_hash32 != want:
        raise UserError(f"{found.path}: the batch library was built from design {found.design_hash32:08x}, this "
                        f"design is {want:08x}: build it in another folder (a loaded library is not replaced)")
    return found


@contextlib.contextmanager
def _build_lock(folder: Path) -> Iterator[None]:
    """An exclusive lock on ``folder/.batch-build.lock`` (released when the process dies, too), bounded."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".batch-build.lock", "w") as f:
        deadline = time.monotonic() + BUILD_LOCK_TIMEOUT_S
        while True:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise UserError(f"{folder}: another process has been building the batch library for "
                                    f"{BUILD_LOCK_TIMEOUT_S:g} s; remove {folder / '.batch-build.lock'} "
                                    "if no build runs") from None
                time.sleep(0.05)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def to_raw(lib: BatchLibrary, chan: Chan, value: float) -> int:
    """``pb_batch_to_raw``: the C quantization of one value (for tests and checks).

    Raises
    ------
    ValueError
        For NaN, as ``Channel.to_raw`` does.
    """
    raw = ctypes.c_int32()
    if lib.lib.pb_batch_to_raw(ctypes.byref(chan), float(value), ctypes.byref(raw)) != 0:
        raise ValueError("cannot encode NaN")
    return int(raw.value)
