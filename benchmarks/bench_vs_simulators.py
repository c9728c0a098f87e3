"""The same closed loop in pipebot, python-control and scipy's solve_ivp: wall time and agreement.

The loop (paper-3 by default): the plant of designer/model.py (eqs. (1)-(4)),
the floating-point controller of designer/controller.py sampled at the
design's rate (1 kHz) with a zero-order hold on its torques, from the
scenario's initial state for its duration (2 s). Simulated by:

- **pipebot**: hil/runners/float_model.py, the float loop ``pipebot
  reproduce`` runs: :class:`pipebot.hil.robot.plant.Plant`, classical RK4 with
  ``HIL_SUBSTEPS`` (2) fixed sub-steps per period; when hil/robot/plant_c.py
  exists, twice: with the Python plant (``PIPEBOT_PLANT=python``) and with
  the compiled one (``PIPEBOT_PLANT=c``: ``pb_plant_period``, C generated
  from designer/model.py, one ctypes call per period). The first row is the
  reference of the ratios and differences.
- **python-control** (``control.nlsys``): the plant a continuous-time
  ``nlsys`` whose update function is ``designer.model.derivatives``, the
  controller a discrete-time ``nlsys`` with ``dt`` = the period (its state:
  the three wheels' PID memories), stepped by its own ``output`` /
  ``dynamics``; per period ``control.input_output_response`` integrates the
  plant over ``[t, t + dt]`` with the held torques (its default, RK45 at
  solve_ivp's default tolerances; and tight). python-control cannot
  interconnect a continuous and a discrete system ("Systems have
  incompatible timebases"), so the period loop is the user's, as here.
- **solve_ivp** in a zero-order-hold loop: one ``scipy.integrate.solve_ivp``
  call per period on ``designer.model.derivatives_tuple`` with the held
  torques, RK45 at the default tolerances (rtol 1e-3, atol 1e-6) and at
  tight ones (rtol 1e-10, atol 1e-12).

Every simulator records the same row per period as float_model.py (the
state before the period, the torques applied over it, the set-point), and
the benchmark reports the largest difference of each against pipebot's
trajectory, so the times are for the same result. Time: wall time of the
whole simulation (``time.perf_counter``), median of ``--repeat`` runs (at
least 3), per simulated second, and each simulator's time over pipebot's.

Run: ``python benchmarks/bench_vs_simulators.py [--scenario paper-3] [--repeat 3] [--horizon 2.0]``
(needs python-control and scipy, both dependencies of pipebot).
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from pipebot.designer import config, controller, model
from pipebot.designer.design import Design, make_design
from pipebot.common.errors import UserError
from pipebot.hil.results.recorder import NUMERIC_COLUMNS
from pipebot.hil.robot import scenario as scenario_mod
from pipebot.hil.robot.plant import HIL_SUBSTEPS
from pipebot.hil.runners import float_model

if TYPE_CHECKING:
    import control

TIGHT = {"rtol": 1e-10, "atol": 1e-12}
"""The tight tolerances of the solve_ivp and python-control rows."""

# Columns compared, grouped by unit for the report.
GROUPS = {
    "v_mps": ("v_mps",),
    "angle_rad": ("phi_rad", "psi_rad"),
    "rate_radps": ("phidot_radps", "psidot_radps"),
    "tau_Nm": ("tau1_Nm", "tau2_Nm", "tau3_Nm"),
}


@dataclass(frozen=True)
class Loop:
    """What every simulator is given: the design, the scenario and the plant's parameters."""

    design: Design
    sc: scenario_mod.Scenario
    params: model.RobotParams

    @property
    def ts(self) -> float:
        """Control period, s."""
        return self.design.pid.ts

    @property
    def periods(self) -> int:
        """Control periods simulated."""
        return self.sc.periods(self.ts)

    @property
    def limit(self) -> float:
        """Per-wheel torque limit, N*m."""
        return float(self.design.doc["pid"]["torque_limit_Nm"])

    def control_step(self, s: controller.FloatControllerState, x: np.ndarray, v_ref: float) -> np.ndarray:
        """One period of the float controller on the plant state ``x`` (6,): the torques, N*m."""
        omega = model.wheel_speeds(self.params, float(x[1]))  # eq. (16), as Plant.wheel_speeds_radps
        return controller.step(self.design.lqr.K, self.design.pid, self.params.wheel_radius_m, self.limit,
                               s, x[2:], omega, v_ref)


def make_loop(scenario: str = "paper-3", horizon_s: float | None = None, preset: str = "paper") -> Loop:
    """The closed loop to simulate: a preset's design and a built-in scenario, optionally cut to ``horizon_s``.

    Parameters
    ----------
    scenario : str
        A built-in scenario name (``hil/robot/scenarios``).
    horizon_s : float, optional
        Simulated time instead of the scenario's ``duration_s``.
    preset : str
        Design preset.

    Returns
    -------
    Loop
    """
    design = make_design(config.load(preset=preset))
    sc = scenario_mod.load(scenario)
    if horizon_s is not None:
        sc = replace(sc, duration_s=float(horizon_s))
    return Loop(design, sc, sc.params(design.params))


def _arrays(rows: list[list[float]]) -> dict[str, np.ndarray]:
    return dict(zip(NUMERIC_COLUMNS, np.array(rows).T))


PLANT_ENV = "PIPEBOT_PLANT"
"""hil/robot/plant.py's choice of plant backend (``python`` or ``c``), read when a Plant is made."""


def compiled_plant_missing() -> str | None:
    """None when hil/robot/plant.py can run the compiled plant (hil/robot/plant_c.py), else why not."""
    if importlib.util.find_spec("pipebot.hil.robot.plant_c") is None:
        return "hil/robot/plant_c.py: not available yet"
    from pipebot.hil.robot import plant, plant_c

    if not hasattr(plant.Plant, "backend"):
        return "hil/robot/plant.py does not use it yet"
    if plant_c.compiled_plant() is None:
        return f"not built: {plant_c.why_no_compiled_plant()}"
    return None


def run_pipebot(loop: Loop, backend: str | None = None) -> dict[str, np.ndarray]:
    """pipebot's own float loop (hil/runners/float_model.py) with the harness's sub-steps.

    Parameters
    ----------
    backend : {"python", "c"}, optional
        The plant's (``PIPEBOT_PLANT`` while the loop runs); None: Plant's default.
    """
    old = os.environ.get(PLANT_ENV)
    if backend is not None:
        os.environ[PLANT_ENV] = backend
    try:
        return float_model.run(loop.sc, loop.design, HIL_SUBSTEPS)
    finally:
        if backend is not None:
            if old is None:
                del os.environ[PLANT_ENV]
            else:
                os.environ[PLANT_ENV] = old


def run_solve_ivp(loop: Loop, **tolerances: float) -> dict[str, np.ndarray]:
    """The loop with one ``scipy.integrate.solve_ivp`` (RK45) call per period, the torques held."""
    from scipy.integrate import solve_ivp

    p = loop.params

    def rhs(_t: float, y: np.ndarray, tau: tuple[float, float, float]) -> tuple[float, ...]:
        return model.derivatives_tuple(p, tuple(y), tau)

    x = loop.sc.initial_state()
    s = controller.FloatControllerState()
    rows = []
    for k in range(loop.periods):
        t, vd = k * loop.ts, loop.sc.setpoint(k * loop.ts)
        tau = loop.control_step(s, x, vd)
        rows.append([t, *x[1:], *tau, vd])
        sol = solve_ivp(rhs, (t, (k + 1) * loop.ts), x, args=(tuple(float(v) for v in tau),), **tolerances)
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed at t = {t:g} s: {sol.message}")
        x = sol.y[:, -1]
    return _arrays(rows)


# The discrete controller's state vector: per wheel integ, deriv, omega_prev, v_ref_prev, sat_prev; then primed.
_WHEEL_FIELDS = ("integ", "deriv", "omega_prev", "v_ref_prev", "sat_prev")


def _ctrl_state(xc: np.ndarray) -> controller.FloatControllerState:
    s = controller.FloatControllerState(primed=bool(xc[-1]))
    for i, w in enumerate(s.wheels):
        row = xc[i * 5:(i + 1) * 5]
        w.integ, w.deriv, w.omega_prev, w.v_ref_prev = (float(v) for v in row[:4])
        w.sat_prev = int(row[4])
    return s


def _ctrl_vector(s: controller.FloatControllerState) -> np.ndarray:
    return np.array([*(float(getattr(w, f)) for w in s.wheels for f in _WHEEL_FIELDS), float(s.primed)])


def control_systems(loop: Loop) -> tuple[control.NonlinearIOSystem, control.NonlinearIOSystem]:
    """The plant (continuous) and the sampled controller (discrete, ``dt`` = the period) as ``control.nlsys``.

    Plant: states ``[x, v, phi, phidot, psi, psidot]``, inputs the three
    torques, outputs the states. Controller: inputs ``[phi, phidot, psi,
    psidot, omega_1..3, v_ref]``, outputs the torques, 16 states (the wheels'
    PID memories and the "primed" flag of designer/controller.py). nlsys
    takes the output and the state update as two functions, so the
    controller's step runs twice a period (~0.04 ms each here).
    """
    import control

    p, K, pid, radius, limit = loop.params, loop.design.lqr.K, loop.design.pid, loop.params.wheel_radius_m, loop.limit

    def plant_rhs(_t: float, x: np.ndarray, u: np.ndarray, _params: dict) -> np.ndarray:
        return model.derivatives(p, x, u)

    def ctrl_step(xc: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, controller.FloatControllerState]:
        s = _ctrl_state(xc)
        tau = controller.step(K, pid, radius, limit, s, u[:4], u[4:7], float(u[7]))
        return tau, s

    plant = control.nlsys(plant_rhs, None, states=6, inputs=3, outputs=6, name="robot")
    ctrl = control.nlsys(lambda t, xc, u, _p: _ctrl_vector(ctrl_step(xc, u)[1]),
                         lambda t, xc, u, _p: ctrl_step(xc, u)[0],
                         states=16, inputs=8, outputs=3, dt=loop.ts, name="controller")
    return plant, ctrl


def run_control(loop: Loop, **tolerances: float) -> dict[str, np.ndarray]:
    """The loop in python-control: ``input_output_response`` on the plant per period, the discrete controller between."""
    import control

    plant, ctrl = control_systems(loop)
    x = loop.sc.initial_state()
    xc = _ctrl_vector(controller.FloatControllerState())
    kwargs = {"solve_ivp_kwargs": dict(tolerances)} if tolerances else {}
    rows = []
    for k in range(loop.periods):
        t, vd = k * loop.ts, loop.sc.setpoint(k * loop.ts)
        u = np.array([*x[2:], *model.wheel_speeds(loop.params, float(x[1])), vd])
        tau = np.asarray(ctrl.output(t, xc, u), dtype=float)
        xc = np.asarray(ctrl.dynamics(t, xc, u), dtype=float)
        rows.append([t, *x[1:], *tau, vd])
        resp = control.input_output_response(plant, [t, (k + 1) * loop.ts], np.column_stack([tau, tau]), x, **kwargs)
        x = np.asarray(resp.states)[:, -1]
    return _arrays(rows)


def max_differences(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, float]:
    """Largest ``|a - b|`` over the run, per group of :data:`GROUPS` (same periods required)."""
    if a["t_s"].shape != b["t_s"].shape or not np.array_equal(a["t_s"], b["t_s"]):
        raise ValueError("the two trajectories are not on the same periods")
    return {g: max(float(np.max(np.abs(a[c] - b[c]))) for c in cols) for g, cols in GROUPS.items()}


def simulators(loop: Loop) -> dict[str, Callable[[], dict[str, np.ndarray]]]:
    """Every simulator of the comparison, by the name the report gives it (pipebot's first)."""
    if compiled_plant_missing() is None:
        sims: dict[str, Callable[[], dict[str, np.ndarray]]] = {
            f"pipebot float loop, Python plant (RK4 x{HIL_SUBSTEPS})": lambda: run_pipebot(loop, "python"),
            f"pipebot float loop, compiled plant (pb_plant_period, RK4 x{HIL_SUBSTEPS})": lambda: run_pipebot(loop, "c")}
    else:
        sims = {f"pipebot float loop (Plant, RK4 x{HIL_SUBSTEPS})": lambda: run_pipebot(loop)}
    sims["python-control nlsys, input_output_response per period (RK45 default tol)"] = lambda: run_control(loop)
    sims["python-control nlsys, input_output_response per period (RK45 rtol 1e-10)"] = (
        lambda: run_control(loop, **TIGHT))
    sims["scipy solve_ivp per period (RK45 default tol: rtol 1e-3, atol 1e-6)"] = lambda: run_solve_ivp(loop)
    sims["scipy solve_ivp per period (RK45 rtol 1e-10, atol 1e-12)"] = lambda: run_solve_ivp(loop, **TIGHT)
    return sims


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-3")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--horizon", type=float, default=None, help="simulated seconds (default: the scenario's)")
    args = ap.parse_args()
    if args.repeat < 3:
        raise SystemExit("bench_vs_simulators: --repeat must be at least 3 (medians of 3 or more)")
    try:
        loop = make_loop(args.scenario, args.horizon)
        sim_s = loop.periods * loop.ts
    except UserError as exc:
        raise SystemExit(f"bench_vs_simulators: {exc}") from None
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, load {os.getloadavg()[0]:.2f}; "
          f"{loop.sc.name}, {loop.periods} periods ({sim_s:g} s simulated)")
    why = compiled_plant_missing()
    if why:
        print(f"compiled plant: {why}")
    sims = simulators(loop)
    tight_name = next(n for n in sims if n.startswith("scipy solve_ivp") and "1e-10" in n)
    results = {}
    rows = []
    for name, sim in sims.items():
        walls = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            results[name] = sim()
            walls.append(time.perf_counter() - t0)
        rows.append((name, statistics.median(walls) / sim_s, walls))
        print(f"  done: {name} (load {os.getloadavg()[0]:.2f})", file=sys.stderr, flush=True)
    reference = results[rows[0][0]]
    base = rows[0][1]
    print("| simulator | wall s per simulated s (median) | x pipebot | runs (wall s) "
          "| max diff to pipebot: v m/s | angles rad | rates rad/s | torques N*m | angles rad to tight solve_ivp |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, per_s, walls in rows:
        d = max_differences(results[name], reference)
        a = max_differences(results[name], results[tight_name])["angle_rad"]
        print(f"| {name} | {per_s:.4f} | {per_s / base:.1f} | " + ", ".join(f"{w:.3f}" for w in walls)
              + f" | {d['v_mps']:.1e} | {d['angle_rad']:.1e} | {d['rate_radps']:.1e} | {d['tau_Nm']:.1e} | {a:.1e} |")
    print(f"load at the end {os.getloadavg()[0]:.2f}")

if __name__ == "__main__":
    main()
