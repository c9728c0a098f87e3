"""Plots in the layout of the paper's Fig. 4: velocity, phi, psi, torques."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")  # files only, never a window
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def fig4(runs: Sequence[tuple[str, dict[str, np.ndarray]]], torque_run: dict[str, np.ndarray] | None,
         path: Path, title: str = "", claims: bool = True) -> Path:
    """Four panels as Fig. 4: (a) velocity, (b) phi, (c) psi of every run, (d) torques of one run.

    Parameters
    ----------
    runs : list of (label, trajectory arrays)
        Columns as in trajectories.csv (``t_s``, ``v_mps``, ...).
    torque_run : trajectory arrays, optional
        The run whose torques panel (d) shows (the paper shows iteration 3).
    claims : bool
        Mark the paper's claims: 0.5 s for the velocity, 1 s for the angles,
        12 N*m and 0.02 s for the torques.
    """
    fig, ax = plt.subplots(2, 2, figsize=(11, 7.5))
    (a, b), (c, d) = ax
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
        for i in (1, 2, 3):
            d.plot(torque_run["t_s"], 1e3 * torque_run[f"tau{i}_Nm"], label=f"tau{i}")
        d.set_xlim(0, min(0.1, float(torque_run["t_s"][-1]) if len(torque_run["t_s"]) else 0.1))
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
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
