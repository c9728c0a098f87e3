"""Plots in the layout of the paper's Fig. 4: velocity, phi, psi, torques.

matplotlib costs about 0.4 s to import and a figure about 0.3 s to draw, more
than a whole sil run; so it is imported only when a figure is drawn, and
:class:`FigureWorker` draws in a child process started before the run, so that
the import (and the font cache) overlap the run instead of following it.
"""
from __future__ import annotations

import multiprocessing
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

if TYPE_CHECKING:
    import numpy as np

PLOT_CHOICES = ("all", "summary", "none")
"""``--plots``: every run's figure and the summary, the summary only, or no figure."""
FIGURE_TIMEOUT_S = 60.0
"""The longest wait for one figure from a :class:`FigureWorker` (import and draw take about 1 s)."""
STOP_TIMEOUT_S = 5.0
"""How long a :class:`FigureWorker`'s process may take to exit before it is terminated."""

_DPI = 110
# Fixed margins instead of tight_layout(): tight_layout lays out every text once
# more before the figure is drawn, a third of the drawing time, for the same picture.
_MARGINS = {"left": 0.065, "right": 0.985, "bottom": 0.065, "top": 0.915, "wspace": 0.2, "hspace": 0.3}


def fig4(runs: Sequence[tuple[str, dict[str, np.ndarray]]], torque_run: dict[str, np.ndarray] | None,
         path: Path, title: str = "", claims: bool = True) -> Path:
    """Four panels as Fig. 4: (a) velocity, (b) phi, (c) psi of every run, (d) torques of one run.

    Parameters
    ----------
    runs : list of (label, trajectory arrays)
        Columns as in trajectories.csv (``t_s``, ``v_mps``, ...).
    torque_run : trajectory arrays, optional
        The run whose torques panel (d) shows (the paper shows iteration 3).
    path : Path
        The PNG to write.
    title : str
        The figure's title.
    claims : bool
        Mark the paper's claims: 0.5 s for the velocity, 1 s for the angles,
        12 N*m and 0.02 s for the torques.

    Returns
    -------
    Path
        ``path``.
    """
    import numpy as np
    # the object API with the Agg canvas: no pyplot (its global figure list and
    # backend selection), files only, never a window
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 7.5))
    FigureCanvasAgg(fig)
    (a, b), (c, d) = fig.subplots(2, 2)
    for label, r in runs:
        # the float reference dashed on top, so that where the firmware matches it both show
        style = {"ls": "--", "lw": 1.0, "color": "k", "alpha": 0.6} if "float" in label else {}
        a.plot(r["t_s"], r["v_mps"], label=label, **style)
        a.plot(r["t_s"], r["v_ref_mps"], "k:", lw=0.8)
        b.plot(r["t_s"], np.degrees(r["phi_rad"]), label=label, **style)
        c.plot(r["t_s"], np.degrees(r["psi_rad"]), label=label, **style)
    a.set(title="(a) linear velocity", xlabel="t [s]", ylabel="V_r [m/s]")
    b.set(title="(b) phi", xlabel="t [s]", ylabel="phi [deg]")
    c.set(title="(c) psi", xlabel="t [s]", ylabel="psi [deg]")
    if torque_run is not None:
        t = torque_run["t_s"]
        end = min(0.1, float(t[-1]) if len(t) else 0.1)
        shown = t <= end + 1e-9  # panel (d) shows the first 0.1 s: draw only those samples
        for i in (1, 2, 3):
            d.plot(t[shown], 1e3 * torque_run[f"tau{i}_Nm"][shown], label=f"tau{i}")
        d.set_xlim(0, end)
    d.set(title="(d) torques", xlabel="t [s]", ylabel="tau [N*mm]")
    if claims:
        a.axvline(0.5, color="r", ls="--", lw=0.8, label="claim: V_d within 0.5 s")
        for axis in (b, c):
            axis.axvline(1.0, color="r", ls="--", lw=0.8, label="claim: stable within 1 s")
        d.axhline(12000, color="r", ls="--", lw=0.8, label="claim: starts near 12000 N*mm")
        d.axvline(0.02, color="m", ls="--", lw=0.8, label="claim: converged by 0.02 s")
        d.axhspan(-30, 30, color="r", alpha=0.15, label="claim: +-30 N*mm band")
    for axis in (a, b, c, d):
        axis.grid(True, alpha=0.3)
        axis.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.subplots_adjust(**_MARGINS)
    fig.savefig(path, dpi=_DPI)
    return path


def _warm_up() -> None:
    """Import matplotlib and load its fonts: what a first figure pays before it draws.

    A tiny figure, not a whole one drawn beforehand: that would keep the worker
    busy past the end of a sil run, to save less than it costs.
    """
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(1, 1))
    FigureCanvasAgg(fig)
    fig.add_subplot().set_title("0.1 s")
    fig.savefig(io.BytesIO(), format="png", dpi=10)


def start_method() -> str:
    """The multiprocessing start method for worker processes: fork where there is one.

    Forking copies what the parent has imported (numpy, the designer) instead of
    importing it again; callers fork before they start threads.
    """
    return "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"


def _serve(conn: Any) -> None:
    """The worker's loop: warm up, then draw each ``(args, kwargs)`` of :func:`fig4` received until ``None``
    or EOF."""
    # Ctrl-C reaches the whole process group: the parent handles it (and ends this process), so that one
    # interrupt prints one message, not a second traceback from here
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _warm_up()
    while True:
        try:
            job = conn.recv()
        except EOFError:  # the parent is gone
            return
        if job is None:
            return
        try:
            conn.send(("ok", fig4(*job[0], **job[1])))
        except Exception as exc:  # noqa: BLE001 - handed to the parent, which raises it
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


class FigureWorker:
    """Draws :func:`fig4` in a child process that starts (and imports matplotlib) on entry.

    ``with FigureWorker() as w: ...run...; w.fig4(...)`` returns once the PNG is
    written: the import and the font cache were paid in parallel with the run,
    only the drawing is left; :meth:`submit` and :meth:`result` split it, so
    that the caller can write its other files meanwhile. Every wait is bounded
    (:data:`FIGURE_TIMEOUT_S`, :data:`STOP_TIMEOUT_S`); the process is
    terminated when it overruns.
    """

    def __init__(self) -> None:
        self._proc: multiprocessing.process.BaseProcess | None = None
        self._conn: Any = None
        self._queued = 0  # figures submitted whose result was not taken yet

    def __enter__(self) -> FigureWorker:
        # both processes need numpy (the run and the figure): imported once, before a fork copies it
        import numpy  # noqa: F401

        ctx = multiprocessing.get_context(start_method())
        self._conn, child = ctx.Pipe()
        for stream in (sys.stdout, sys.stderr):  # a forked child would flush a copy of them again
            stream.flush()
        self._proc = ctx.Process(target=_serve, args=(child,), name="pipebot-figures", daemon=True)
        self._proc.start()
        child.close()
        return self

    def submit(self, *args: Any, **kwargs: Any) -> None:
        """Hand :func:`fig4` with these arguments to the worker and return at once; :meth:`result` waits."""
        if self._conn is None:
            raise RuntimeError("FigureWorker used outside its with-block")
        try:
            self._conn.send((args, kwargs))
        except (BrokenPipeError, ConnectionResetError):
            raise RuntimeError(self._gone()) from None
        self._queued += 1

    def result(self) -> Path:
        """The path of the oldest figure submitted, once written (figures come back in order).

        Raises
        ------
        RuntimeError
            The figure failed (the message carries the worker's error), or took
            longer than :data:`FIGURE_TIMEOUT_S`.
        """
        if self._conn is None or not self._queued:
            raise RuntimeError("FigureWorker.result without a figure submitted")
        self._queued -= 1
        try:
            if not self._conn.poll(FIGURE_TIMEOUT_S):
                raise RuntimeError(f"a figure took longer than {FIGURE_TIMEOUT_S:g} s")
            status, value = self._conn.recv()
        except (EOFError, ConnectionResetError):
            raise RuntimeError(self._gone()) from None
        if status != "ok":
            raise RuntimeError(f"the figure failed: {value}")
        return value

    def fig4(self, *args: Any, **kwargs: Any) -> Path:
        """:func:`fig4` drawn by the worker: :meth:`submit`, then :meth:`result`."""
        self.submit(*args, **kwargs)
        return self.result()

    def _gone(self) -> str:
        return f"the figure worker exited (status {self._proc.exitcode if self._proc else None})"

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        assert self._proc is not None and self._conn is not None
        try:
            self._conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self._conn.close()
        if exc_type is None:  # after an error nobody waits for a figure
            self._proc.join(STOP_TIMEOUT_S)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(STOP_TIMEOUT_S)
        self._proc = self._conn = None
