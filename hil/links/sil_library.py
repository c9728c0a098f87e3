"""The firmware's SIL library (firmware/ports/sil) through ctypes.

:class:`SilController` steps the bare control core (the generic step or the
one specialised to the library's design), for bit-exact checks against
designer/bittrue.py; :class:`SilApp` feeds wire messages to the
firmware application (supervisor + codec + core), as the host program does.
"""
from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Sequence

from pipebot.designer.fixedpoint import FixedPointDesign

MAX_OUT = 4  # PB_APP_MAX_OUT


class Coeffs(ctypes.Structure):
    """Mirror of ``pb_ctrl_coeffs_q_t`` (firmware/core/pb_control.h)."""

    _fields_ = [
        ("lqr", (ctypes.c_int32 * 4) * 3),
        ("pv", ctypes.c_int32), ("pw", ctypes.c_int32),
        ("iv", ctypes.c_int32), ("iw", ctypes.c_int32),
        ("dv", ctypes.c_int32), ("dw", ctypes.c_int32),
        ("a", ctypes.c_int32),
        ("a_frac", ctypes.c_uint8), ("out_shift", ctypes.c_uint8), ("round_nearest", ctypes.c_uint8),
        ("i_limit", ctypes.c_int32), ("d_limit", ctypes.c_int32),
        ("tau_limit", ctypes.c_int16),
    ]

    @classmethod
    def from_design(cls, d: FixedPointDesign) -> "Coeffs":
        """The coefficients of a designer fixed-point design."""
        c = cls()
        for i in range(3):
            for j in range(4):
                c.lqr[i][j] = d.lqr[i][j]
        for name in ("pv", "pw", "iv", "iw", "dv", "dw", "a", "i_limit", "d_limit", "tau_limit"):
            setattr(c, name, d.pid[name])
        c.a_frac, c.out_shift = d.a_frac_bits, d.out_shift
        c.round_nearest = 1 if d.rounding == "nearest" else 0
        return c


def load_library(path: str | Path) -> ctypes.CDLL:
    """Load the SIL library and declare its functions' types."""
    lib = ctypes.CDLL(str(Path(path).resolve()))
    i16p, i32p = ctypes.POINTER(ctypes.c_int16), ctypes.POINTER(ctypes.c_int32)
    sigs = {
        "pb_sil_design_hash32": (ctypes.c_uint32, []),
        "pb_sil_ctrl_size": (ctypes.c_size_t, []),
        "pb_sil_coeffs_size": (ctypes.c_size_t, []),
        "pb_sil_ctrl_init": (None, [ctypes.c_void_p]),
        "pb_sil_ctrl_init_coeffs": (None, [ctypes.c_void_p, ctypes.POINTER(Coeffs)]),
        "pb_sil_ctrl_step": (None, [ctypes.c_void_p, i16p, i16p, ctypes.c_int16, i16p]),
        "pb_sil_ctrl_step_design": (None, [ctypes.c_void_p, i16p, i16p, ctypes.c_int16, i16p]),
        "pb_sil_ctrl_set_wheel": (None, [ctypes.c_void_p, ctypes.c_uint, ctypes.c_int32, ctypes.c_int32,
                                         ctypes.c_int16, ctypes.c_int16, ctypes.c_int8]),
        "pb_sil_ctrl_get_wheel": (None, [ctypes.c_void_p, ctypes.c_uint, i32p, i32p, i16p, i16p,
                                         ctypes.POINTER(ctypes.c_int8)]),
        "pb_sil_ctrl_flags": (ctypes.c_uint8, [ctypes.c_void_p]),
        "pb_sil_app_size": (ctypes.c_size_t, []),
        "pb_sil_app_init": (None, [ctypes.c_void_p, ctypes.c_int]),
        "pb_sil_app_on_message": (ctypes.c_uint, [ctypes.c_void_p, ctypes.c_uint32, ctypes.c_char_p, ctypes.c_size_t,
                                                  ctypes.POINTER(ctypes.c_uint32), ctypes.POINTER(ctypes.c_uint8),
                                                  ctypes.POINTER(ctypes.c_uint8)]),
        "pb_sil_app_on_tick": (ctypes.c_uint, [ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint32),
                                               ctypes.POINTER(ctypes.c_uint8), ctypes.POINTER(ctypes.c_uint8)]),
    }
    for name, (res, args) in sigs.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    if lib.pb_sil_coeffs_size() != ctypes.sizeof(Coeffs):
        raise RuntimeError("the SIL library's pb_ctrl_coeffs_q_t differs from hil/links/sil_library.py's mirror")
    return lib


STEPS = ("generic", "design")
"""The two control steps: ``pb_ctrl_step_q`` and ``pb_ctrl_step_design_q``."""


class SilController:
    """One controller instance inside the SIL library.

    Parameters
    ----------
    lib : ctypes.CDLL
        From :func:`load_library`.
    coeffs : Coeffs, optional
        Coefficients of another design; default the library's own.
    step : {"generic", "design"}
        Which step :meth:`step` calls: the generic ``pb_ctrl_step_q`` (the
        default) or ``pb_ctrl_step_design_q``, specialised to the library's
        own design (so not with ``coeffs``).
    """

    def __init__(self, lib: ctypes.CDLL, coeffs: Coeffs | None = None, step: str = "generic") -> None:
        if step not in STEPS:
            raise ValueError(f"step {step!r}: choose one of {', '.join(STEPS)}")
        if step == "design" and coeffs is not None:
            raise ValueError("the design step has the library's own coefficients built in: no coeffs with it")
        self._step = lib.pb_sil_ctrl_step_design if step == "design" else lib.pb_sil_ctrl_step
        self._lib = lib
        self._mem = ctypes.create_string_buffer(lib.pb_sil_ctrl_size())
        if coeffs is None:
            lib.pb_sil_ctrl_init(self._mem)
        else:
            self._coeffs = coeffs
            lib.pb_sil_ctrl_init_coeffs(self._mem, ctypes.byref(coeffs))
        self._x = (ctypes.c_int16 * 4)()
        self._w = (ctypes.c_int16 * 3)()
        self._tau = (ctypes.c_int16 * 3)()

    def step(self, x: Sequence[int], omega: Sequence[int], v_ref: int) -> list[int]:
        """One control step (the one chosen at construction); returns the raw torques."""
        self._x[:] = list(x)
        self._w[:] = list(omega)
        self._step(self._mem, self._x, self._w, v_ref, self._tau)
        return list(self._tau)

    def set_wheel(self, i: int, integ: int, deriv: int, omega_prev: int, v_ref_prev: int, sat_prev: int) -> None:
        self._lib.pb_sil_ctrl_set_wheel(self._mem, i, integ, deriv, omega_prev, v_ref_prev, sat_prev)

    def get_wheel(self, i: int) -> tuple[int, int, int, int, int]:
        vals = [ctypes.c_int32(), ctypes.c_int32(), ctypes.c_int16(), ctypes.c_int16(), ctypes.c_int8()]
        self._lib.pb_sil_ctrl_get_wheel(self._mem, i, *(ctypes.byref(v) for v in vals))
        return tuple(v.value for v in vals)  # type: ignore[return-value]

    @property
    def flags(self) -> int:
        return int(self._lib.pb_sil_ctrl_flags(self._mem))


class SilApp:
    """One firmware application instance: wire messages in, wire messages out."""

    def __init__(self, lib: ctypes.CDLL, realtime: bool = False) -> None:
        self._lib = lib
        self._mem = ctypes.create_string_buffer(lib.pb_sil_app_size())
        lib.pb_sil_app_init(self._mem, 1 if realtime else 0)
        self._ids = (ctypes.c_uint32 * MAX_OUT)()
        self._lens = (ctypes.c_uint8 * MAX_OUT)()
        self._data = (ctypes.c_uint8 * (8 * MAX_OUT))()

    def _collect(self, n: int) -> list[tuple[int, bytes]]:
        return [(int(self._ids[j]), bytes(self._data[8 * j: 8 * j + self._lens[j]])) for j in range(n)]

    def on_message(self, can_id: int, data: bytes) -> list[tuple[int, bytes]]:
        """Deliver one message; returns the ``(can_id, data)`` the firmware sends."""
        n = self._lib.pb_sil_app_on_message(self._mem, can_id, data, len(data), self._ids, self._lens, self._data)
        return self._collect(n)

    def on_tick(self) -> list[tuple[int, bytes]]:
        """One real-time control period."""
        return self._collect(self._lib.pb_sil_app_on_tick(self._mem, self._ids, self._lens, self._data))
