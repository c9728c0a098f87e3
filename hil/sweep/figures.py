"""A sweep's figures (matplotlib, Agg, PNG in the sweep's folder).

- ``roa.png`` when the sweep varies ``scenario.initial.phi_deg`` and ``scenario.initial.psi_deg``: the
  region of attraction, each run a cell coloured stabilized / saturated / failed (hil/sweep/rows.py);
  with two other grid parameters, ``map.png``, the same map over them (the diameter spec: the pipe the
  gains were designed for against the pipe the robot is in);
- ``vs_<parameter>.png`` for each numeric swept parameter: the pass rate (when the spec chose checks) and
  the stabilized fraction against it, and the slowest angle settling time (Monte Carlo values in 20 bins).
"""
from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from pipebot.hil.sweep.plan import Plan

COLOURS = {"stabilized": "#2e7d32", "saturated": "#f9a825", "failed": "#c62828"}
PHI, PSI = "scenario.initial.phi_deg", "scenario.initial.psi_deg"
BINS = 20


def draw(plan: Plan, rows: list[dict[str, Any]], out_dir: Path) -> dict[str, Path]:
    """Every figure that applies to this sweep; returns name -> path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out: dict[str, Path] = {}
    keys = [k for k in plan.spec.keys if all(_numeric(r.get(k)) for r in rows)]
    grid_keys = [g.key for g in plan.spec.grids if g.key in keys]
    if PHI in keys and PSI in keys:
        out["roa"] = _map(plt, rows, PHI, PSI, out_dir / "roa.png",
                          f"{plan.spec.name}: region of attraction ({plan.spec.scenario})")
    elif len(grid_keys) == 2:
        out["map"] = _map(plt, rows, grid_keys[0], grid_keys[1], out_dir / "map.png",
                          f"{plan.spec.name}: outcome ({plan.spec.scenario})")
    for k in keys:
        name = "vs_" + re.sub(r"[^A-Za-z0-9_.-]+", "_", k)
        out[name] = _versus(plt, plan, rows, k, out_dir / f"{name}.png")
    return out


def _numeric(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _map(plt, rows: list[dict[str, Any]], kx: str, ky: str, path: Path, title: str) -> Path:
    """Outcome over two parameters: filled cells on a full grid, squares for scattered points."""
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    xs = sorted({r[kx] for r in rows})
    ys = sorted({r[ky] for r in rows})
    code = {o: i for i, o in enumerate(COLOURS)}
    counts = {o: sum(1 for r in rows if r["outcome"] == o) for o in COLOURS}
    if len(rows) == len(xs) * len(ys) and len(xs) > 1 and len(ys) > 1:
        grid = np.full((len(ys), len(xs)), np.nan)
        ix, iy = {v: i for i, v in enumerate(xs)}, {v: i for i, v in enumerate(ys)}
        for r in rows:
            grid[iy[r[ky]], ix[r[kx]]] = code[r["outcome"]]
        ax.pcolormesh(_edges(xs), _edges(ys), grid, cmap=ListedColormap(list(COLOURS.values())), vmin=-0.5,
                      vmax=len(COLOURS) - 0.5, shading="flat")
    else:
        for outcome, colour in COLOURS.items():
            pick = [r for r in rows if r["outcome"] == outcome]
            if pick:
                ax.scatter([r[kx] for r in pick], [r[ky] for r in pick], c=colour, marker="s", s=16,
                           edgecolors="none")
    ax.legend(handles=[Patch(color=c, label=f"{o} ({counts[o]})") for o, c in COLOURS.items()],
              loc="upper right", fontsize=8, framealpha=0.9)
    ax.set_xlabel(kx)
    ax.set_ylabel(ky)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _edges(values: list[float]) -> np.ndarray:
    """Cell edges halfway between grid values (the first and last cells as wide as their neighbours)."""
    v = np.asarray(values, dtype=float)
    mid = (v[:-1] + v[1:]) / 2
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])


def _versus(plt, plan: Plan, rows: list[dict[str, Any]], key: str, path: Path) -> Path:
    x = np.array([r[key] for r in rows], dtype=float)
    values = np.unique(x)
    if len(values) > BINS:  # Monte Carlo: bins of equal width
        edges = np.linspace(values[0], values[-1], BINS + 1)
        group = np.clip(np.digitize(x, edges) - 1, 0, BINS - 1)
        centres = (edges[:-1] + edges[1:]) / 2
    else:
        group = np.searchsorted(values, x)
        centres = values
    judged = any(r["passed"] is not None for r in rows)  # no check chosen: no pass line
    passed = np.array([bool(r["passed"]) for r in rows])
    stab = np.array([r["outcome"] != "failed" for r in rows])
    settle = np.array([max(_or_nan(r.get("metric.phi_settle_s")), _or_nan(r.get("metric.psi_settle_s")))
                       for r in rows])
    have = [g for g in range(len(centres)) if np.any(group == g)]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.4, 5.6), sharex=True)
    c = centres[have]
    if judged:
        a1.plot(c, [passed[group == g].mean() for g in have], "o-", label="passed every check")
    a1.plot(c, [stab[group == g].mean() for g in have], "s--", label="stabilized (saturated or not)")
    a1.set_ylim(-0.05, 1.05)
    a1.set_ylabel("fraction of runs")
    a1.legend(fontsize=8)
    a1.set_title(f"{plan.spec.name}: against {key}", fontsize=10)
    worst = [np.nanmax(settle[group == g]) if np.any(np.isfinite(settle[group == g])) else np.nan for g in have]
    a2.plot(c, worst, "o-", color="#6a1b9a")
    a2.set_ylabel("slowest angle settling, s\n(missing: never settled)")
    a2.set_xlabel(key)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _or_nan(v: Any) -> float:
    return float(v) if _numeric(v) else math.nan
