"""Plots in the layout of the paper's Fig. 4: velocity, phi, psi, torques.

matplotlib costs about 0.4 s to import and a figure about 0.3 s to draw, more
than a whole sil run; so it is imported only when a figure is drawn, and
:class:`FigureWorker` draws in a child process started before the run, so that
the import (and the font cache) overlap the run instead of following it.
"""
from __future__ import annotations

import io
import math
import multiprocessing
import os
import signal
import sys
import textwrap
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

from pipebot.common.child_process import worker_dies_with_parent
from pipebot.common.fileio import write_atomic

if TYPE_CHECKING:
    import numpy as np
    from matplotlib.figure import Figure

    from pipebot.hil.contract.checks import Check

PLOT_CHOICES = ("all", "summary", "none")
"""``--plots``: every run's figure and the summary, the summary only, or no figure."""
FIGURE_TIMEOUT_S = 60.0
"""The longest wait for one figure from a :class:`FigureWorker` (import and draw take about 1 s)."""
STOP_TIMEOUT_S = 5.0
"""How long a :class:`FigureWorker`'s process may take to exit before it is terminated."""

_DPI = 110
# Fixed margins instead of tight_layout(): tight_layout lays out every text once
# more before the figure is drawn, a third of the drawing time, for the same picture.
# Each panel's legend is under it, outside the axes (bottom and hspace leave it room): inside, any place of
# it covered a trace or a check's band of some run (the 0.3 m/s of iteration 2, the 10.8-13.2 N*m band).
_MARGINS = {"left": 0.065, "right": 0.975, "bottom": 0.135, "top": 0.93, "wspace": 0.2, "hspace": 0.52}
_FIGSIZE = (11, 10)
_LEGEND = {"loc": "upper center", "bbox_to_anchor": (0.5, -0.13), "ncol": 2, "fontsize": 7, "frameon": False,
           "borderaxespad": 0.0, "handlelength": 1.8, "columnspacing": 1.2}
_LABEL_CHARS = 60
"""A legend entry longer than this wraps (a check's name is the user's text, up to 2,000 characters)."""
_INSET_TICKS = 8
"""The inset's tick labels, pt: readable at the report's width (6 pt was not)."""


def fig4(runs: Sequence[tuple[str, dict[str, np.ndarray]]], torque_run: dict[str, np.ndarray] | None,
         path: Path, title: str = "", checks: Sequence[Check] = ()) -> Path:
    """Draw :func:`figure4` into the PNG ``path`` and return ``path``.

    Written whole through a new file and a rename (common/fileio.py): a link placed at ``path`` is replaced.
    """
    png = io.BytesIO()
    figure4(runs, torque_run, title, checks).savefig(png, format="png", dpi=_DPI)
    write_atomic(Path(path), png.getvalue())
    return path


def figure4(runs: Sequence[tuple[str, dict[str, np.ndarray]]], torque_run: dict[str, np.ndarray] | None,
            title: str = "", checks: Sequence[Check] = ()) -> Figure:
    """Four panels as Fig. 4: (a) velocity, (b) phi, (c) psi of every run, (d) torques of one run.

    Panel (d) keeps the paper's 0-12,000 N*mm scale and carries an inset at
    the scale of the torque checks' band, where the +-30 N*mm claim can be
    read: +-(twice the widest band, at least 60 N*mm), widened to hold every
    torque after the first quarter of the panel's time (none is clipped).

    Parameters
    ----------
    runs : list of (label, trajectory arrays)
        Columns as in trajectories.csv (``t_s``, ``v_mps``, ...). A label
        containing ``float`` is the floating-point reference: drawn dashed
        black, one legend entry for all of them.
    torque_run : trajectory arrays, optional
        The run whose torques panel (d) shows (the paper shows iteration 3).
    title : str
        The figure's title.
    checks : sequence of Check
        The scenario's own checks: each one on a metric that a panel shows
        (velocity, angle settling times, torque start, convergence time and
        bands) is drawn there at its threshold, one legend entry per check
        (checks with the same line share it). Checks on other metrics (a
        fault scenario's) are not drawn.

    Returns
    -------
    matplotlib.figure.Figure
        On an Agg canvas (no pyplot, never a window); ``fig.axes`` holds the
        four panels, and panel (d)'s ``child_axes`` the inset, labelled
        :data:`INSET_LABEL`.
    """
    import numpy as np
    # the object API with the Agg canvas: no pyplot (its global figure list and
    # backend selection), files only, never a window
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=_FIGSIZE)
    FigureCanvasAgg(fig)
    a, b, c, d = fig.subplots(2, 2).flat
    first_float = first_ref = True
    for label, r in runs:
        # the float reference dashed on top, so that where the firmware matches it both show; one legend
        # entry per kind of line, not one per run
        if "float" in label:
            style = {"ls": "--", "lw": 1.0, "color": "k", "alpha": 0.6,
                     "label": "float model" if first_float else "_nolegend_"}
            first_float = False
        else:
            style = {"label": label}
        a.plot(r["t_s"], r["v_mps"], **style)
        b.plot(r["t_s"], np.degrees(r["phi_rad"]), **style)
        c.plot(r["t_s"], np.degrees(r["psi_rad"]), **style)
    for _, r in runs:  # after the runs, so that the legend lists them first
        a.plot(r["t_s"], r["v_ref_mps"], "k:", lw=0.8, label="V_d" if first_ref else "_nolegend_")
        first_ref = False
    a.set(title="(a) linear velocity", xlabel="t [s]", ylabel="V_r [m/s]")
    b.set(title="(b) phi", xlabel="t [s]", ylabel="phi [deg]")
    c.set(title="(c) psi", xlabel="t [s]", ylabel="psi [deg]")
    d.set(title="(d) torques", xlabel="t [s]", ylabel="tau [N*mm]")
    bands = [k.threshold for k in checks if k.metric in _TORQUE_BANDS and not isinstance(k.threshold, tuple)]
    # lower right, over the stretch where the main curves lie flat on zero: it hides nothing that it does not show
    inset = d.inset_axes((0.36, 0.2, 0.62, 0.45), label=INSET_LABEL)  # its tick labels above the zero line
    inset.tick_params(labelsize=_INSET_TICKS)
    from matplotlib.ticker import MaxNLocator

    for ax in (inset.xaxis, inset.yaxis):  # few ticks: at 8 pt, the default number would run into each other
        ax.set_major_locator(MaxNLocator(4, symmetric=ax is inset.yaxis))
    zoom = max([60.0, *(2e3 * th for th in bands)])
    if torque_run is not None:
        t = torque_run["t_s"]
        end = min(0.1, float(t[-1]) if len(t) else 0.1)
        shown = t <= end + 1e-9  # panel (d) shows the first 0.1 s: draw only those samples
        tail = shown & (t >= 0.25 * end)  # after the start transient: the inset shows all of it
        for i in (1, 2, 3):
            tau = 1e3 * torque_run[f"tau{i}_Nm"]
            line, = d.plot(t[shown], tau[shown], label=f"tau{i}")
            inset.plot(t[shown], tau[shown], color=line.get_color(), lw=1.0)
            if tail.any():
                zoom = max(zoom, 10.0 * math.ceil(1.15 * float(np.abs(tau[tail]).max()) / 10.0))
        d.set_xlim(0, end)
        inset.set_xlim(0, end)
    inset.set_ylim(-zoom, zoom)
    inset.text(0.98, 0.95, f"zoom: +-{zoom:g} N*mm", transform=inset.transAxes, fontsize=8, va="top", ha="right")
    _draw_checks(checks, {"v": a, "phi": b, "psi": c, "tau": d}, inset, _step_time(runs))
    for axis in (a, b, c, d, inset):
        axis.grid(True, alpha=0.3)
    for axis in (a, b, c, d):  # under each panel: nothing it shows is covered (tests/test_report_looks.py)
        handles, labels = axis.get_legend_handles_labels()
        axis.legend(handles, [textwrap.fill(x, _LABEL_CHARS) for x in labels], **_LEGEND)
    if title:
        fig.suptitle(title)
    fig.subplots_adjust(**_MARGINS)
    return fig


INSET_LABEL = "torques at the scale of the band"
"""The label of panel (d)'s inset (``Axes.get_label()``)."""
# torque checks drawn as a band +-threshold around zero (the final means are within a few N*mm of it)
_TORQUE_BANDS = ("tau_ripple_dev_Nm", "tau_final_max_abs_Nm")
# time checks: metric -> (panel, measured from the set-point step?)
_TIMES = {"v_settle_s": ("v", True), "v_reach_s": ("v", True), "v_time_to_90pct_s": ("v", True),
          "phi_settle_s": ("phi", False), "psi_settle_s": ("psi", False), "tau_converge_s": ("tau", False)}
_UNIT = {"s": " s", "Nm": " N*m", "deg": " deg", "pct": " %"}


def _step_time(runs: Sequence[tuple[str, dict[str, np.ndarray]]]) -> float:
    """When the last set-point step happened (velocity times are measured from it; metrics.py)."""
    import numpy as np

    if not runs:
        return 0.0
    r = runs[0][1]
    changes = np.flatnonzero(np.diff(r["v_ref_mps"]) != 0)
    return float(r["t_s"][changes[-1] + 1]) if len(changes) else float(r["t_s"][0]) if len(r["t_s"]) else 0.0


def _check_label(c: Check) -> str:
    unit = _UNIT.get(c.metric.rsplit("_", 1)[-1], "")
    th = f"{c.threshold[0]:g}..{c.threshold[1]:g}" if isinstance(c.threshold, tuple) else f"{c.threshold:g}"
    return f"check: {c.name} ({c.compare} {th}{unit})" + (", known deviation" if getattr(c, "known", "") else "")


def _draw_checks(checks: Sequence[Check], panels: dict[str, Any], inset: Any, t_step: float) -> None:
    """Each check whose metric a panel shows, at its threshold; checks on the same line share one entry."""
    bands: dict[float, list[str]] = {}
    seen: set[tuple] = set()
    for c in checks:
        if (c.metric, c.compare, c.threshold) in seen:  # the same line again (several scenarios' checks)
            continue
        seen.add((c.metric, c.compare, c.threshold))
        if c.metric in _TIMES and not isinstance(c.threshold, tuple):
            panel, from_step = _TIMES[c.metric]
            x = c.threshold + (t_step if from_step else 0.0)
            kw = {"color": "m" if panel == "tau" else "r", "ls": "--", "lw": 0.8}
            panels[panel].axvline(x, label=_check_label(c), **kw)
            if panel == "tau":
                inset.axvline(x, **kw)
        elif c.metric == "tau_initial_max_abs_Nm":
            lo, hi = c.threshold if isinstance(c.threshold, tuple) else (c.threshold, c.threshold)
            if c.compare == "between":
                panels["tau"].axhspan(1e3 * lo, 1e3 * hi, color="r", alpha=0.12, label=_check_label(c))
            else:
                panels["tau"].axhline(1e3 * hi, color="r", ls="--", lw=0.8, label=_check_label(c))
        elif c.metric in _TORQUE_BANDS and not isinstance(c.threshold, tuple):
            bands.setdefault(float(c.threshold), []).append(c.name)
    for th, names in bands.items():  # one band, one entry, for every check that it stands for
        label = f"check: +-{1e3 * th:g} N*mm ({'; '.join(names)})"
        panels["tau"].axhspan(-1e3 * th, 1e3 * th, color="r", alpha=0.15, label=label)
        inset.axhspan(-1e3 * th, 1e3 * th, color="r", alpha=0.15)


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
    import pipebot.hil.results.html_report  # noqa: F401 - and Jinja2 for the report that follows the figure


def start_method() -> str:
    """The multiprocessing start method for worker processes: fork where there is one.

    Forking copies what the parent has imported (numpy, the designer) instead of
    importing it again; callers fork before they start threads.
    """
    return "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"


def _write_report(folder: Path, design: dict[str, Any] | None = None) -> Path:
    from pipebot.hil.results.html_report import write_report

    return write_report(folder, design)


_JOBS = {"fig4": fig4, "report": _write_report}
"""What the worker does: a figure, or the run folder's report.html (which inlines the figure, so it follows it)."""


def _serve(conn: Any, parent: int | None = None) -> None:
    """The worker's loop: warm up, then do each ``(job, args, kwargs)`` of :data:`_JOBS` received until
    ``None`` or EOF; it dies with ``parent``, even one killed by SIGKILL (a forked child holds the parent's end
    of the pipe too, so no EOF would come: common/child_process.py)."""
    if parent is not None:
        worker_dies_with_parent(parent)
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
            conn.send(("ok", _JOBS[job[0]](*job[1], **job[2])))
        except Exception as exc:  # noqa: BLE001 - handed to the parent, which raises it
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


class FigureWorker:
    """Draws :func:`fig4` (and then writes report.html) in a child process that starts, and imports
    matplotlib and Jinja2, on entry.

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
        self._proc = ctx.Process(target=_serve, args=(child, os.getpid()), name="pipebot-figures", daemon=True)
        self._proc.start()
        child.close()
        return self

    def submit(self, *args: Any, **kwargs: Any) -> None:
        """Hand :func:`fig4` with these arguments to the worker and return at once; :meth:`result` waits."""
        self._send("fig4", args, kwargs)

    def submit_report(self, folder: Path, design: dict[str, Any] | None = None) -> None:
        """Hand :func:`pipebot.hil.results.html_report.write_report` to the worker (after the figure it inlines);
        :meth:`result` returns its path."""
        self._send("report", (folder, design), {})

    def _send(self, job: str, args: tuple, kwargs: dict[str, Any]) -> None:
        if self._conn is None:
            raise RuntimeError("FigureWorker used outside its with-block")
        try:
            self._conn.send((job, args, kwargs))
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
