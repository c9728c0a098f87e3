"""The compiled plant: C traced from designer/model.py, the same bits as the Python source.

Real gcc, the real generated C loaded with ctypes, and the real ``pipebot hil``
over sil; the Python side is the backend-generic source run on floats. Bits are
compared as bytes (``float.hex`` of each value), never with a tolerance.
"""
from __future__ import annotations

import ctypes
import csv
import dataclasses
import math
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pipebot.designer import model
from pipebot.designer.design_file import canonical_json
from pipebot.designer.firmware_build import Artifacts, build_firmware
from pipebot.designer.model import RobotParams, rotation
from pipebot.hil.robot.model_trace import TRACE_MATH, Trace, TraceError, c_function, c_literal
from pipebot.hil.robot import plant_c
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.robot.plant import HIL_SUBSTEPS, Plant
from pipebot.hil.runners import session

RUN_TIMEOUT_S = 120.0
DOUBLE_P = ctypes.POINTER(ctypes.c_double)


@pytest.fixture(scope="module")
def lib(tmp_path_factory) -> plant_c.CompiledPlant:
    built = plant_c.compiled_plant(tmp_path_factory.mktemp("plant_c"))
    assert built is not None, plant_c.why_no_compiled_plant()
    return built


def hexes(values) -> list[str]:
    return [float(v).hex() for v in values]


def c_substep(lib, p: RobotParams, y, tau, h: float) -> list[float]:
    buf = (ctypes.c_double * 6)(*y)
    lib.substep(plant_c.plant_params(p).ctypes.data_as(DOUBLE_P), buf, (ctypes.c_double * 3)(*tau), h)
    return list(buf)


def c_derivatives(lib, p: RobotParams, y, tau) -> list[float]:
    out = (ctypes.c_double * 6)()
    lib.derivatives(plant_c.plant_params(p).ctypes.data_as(DOUBLE_P), (ctypes.c_double * 6)(*y),
                    (ctypes.c_double * 3)(*tau), out)
    return list(out)


# RobotParams within the config's and [plant]'s ranges (hil/contract/scenario_keys.py PLANT_BOUNDS,
# designer/config.py MAX_FLOW_MPS), the pipe chosen so the arm reaches the wall (from_config's rule).
@st.composite
def robots(draw) -> RobotParams:
    pos = lambda lo, hi: draw(st.floats(lo, hi, allow_nan=False, allow_infinity=False))  # noqa: E731
    arm, radius = pos(0.01, 10.0), pos(0.001, 10.0)
    reach = arm * pos(0.05, 0.999)  # D/2 - R, in (0, L_a) (below L_a: D/2 - R rounds)
    return RobotParams(mass_kg=pos(0.05, 1000.0), Iyy_kgm2=pos(1e-4, 100.0), Izz_kgm2=pos(1e-4, 100.0),
                       arm_length_m=arm, wheel_radius_m=radius, diameter_m=2.0 * (reach + radius),
                       flow_velocity_mps=pos(-10.0, 10.0), water_density_kgpm3=pos(1.0, 20000.0),
                       drag_coefficient=pos(0.0, 100.0), frontal_area_m2=pos(0.0, 100.0))


states = st.tuples(st.floats(-100, 100), st.floats(-10, 10), st.floats(-3.2, 3.2), st.floats(-50, 50),
                   st.floats(-3.2, 3.2), st.floats(-50, 50))
torques = st.tuples(*[st.floats(-20, 20)] * 3)


@settings(max_examples=300, deadline=None)
@given(robots(), states, torques, st.floats(1e-5, 0.01))
def test_one_substep_and_one_derivative_are_the_python_bits(lib, p, y, tau, h):
    """pb_plant_substep / pb_plant_derivatives == designer.model.rk4_substep / derivatives_tuple, bit for bit."""
    assert hexes(c_substep(lib, p, y, tau, h)) == hexes(model.rk4_substep(p.model_constants, y, tau, h))
    assert hexes(c_derivatives(lib, p, y, tau)) == hexes(model.derivatives_tuple(p, y, tau))


def closed_loop(p: RobotParams, y0, compiled: bool, periods: int = 2000) -> tuple[np.ndarray, list[tuple]]:
    """2,000 periods of a saturated PD law on the tilts plus a velocity loop: torques that depend on the state."""
    plant = Plant(p, y0, HIL_SUBSTEPS, compiled=compiled)
    assert plant.backend == ("c" if compiled else "python")
    sent = []
    for k in range(periods):
        x, v, phi, phidot, psi, psidot = plant.state.tolist()
        pitch, yaw = -40.0 * phi - 2.0 * phidot, -40.0 * psi - 2.0 * psidot
        drive = 2.0 * (0.2 - v)
        mix = ((0.0, 1.0), (-0.8, -0.5), (0.8, -0.5))  # pitch and yaw to each wheel, roughly B's pattern
        tau = tuple(max(-5.0, min(5.0, drive + a * pitch + b * yaw)) for a, b in mix)  # a NaN gives 5.0
        sent.append(tau)
        plant.step(np.array(tau), 0.001)
    return plant.state, sent


# Robots a sweep would simulate: the ranges above with the drag no stiffer than RK4 at h = 0.5 ms integrates
# (h * dF_d/dv / m < 1 at |V_f - V_r| <= 8 m/s: eq. (1) with m >= 1 kg, A <= 0.05 m^2, C_d <= 1.5, water).
@st.composite
def sweep_robots(draw) -> RobotParams:
    p = draw(robots())
    return dataclasses.replace(p, mass_kg=max(1.0, min(p.mass_kg, 50.0)), flow_velocity_mps=p.flow_velocity_mps / 2,
                               water_density_kgpm3=draw(st.floats(500.0, 1100.0)),
                               drag_coefficient=min(p.drag_coefficient, 1.5),
                               frontal_area_m2=min(p.frontal_area_m2, 0.05))


closed_loop_states = st.tuples(st.floats(-10, 10), st.floats(-3, 3), st.floats(-0.7, 0.7), st.floats(-5, 5),
                               st.floats(-0.7, 0.7), st.floats(-5, 5))


@settings(max_examples=6, deadline=None)
@given(sweep_robots(), closed_loop_states)
def test_two_thousand_closed_loop_periods_are_the_python_bits(p, y0):
    """The Plant's C path and its Python path agree on every torque and on the final state."""
    y_c, tau_c = closed_loop(p, y0, compiled=True)
    y_py, tau_py = closed_loop(p, y0, compiled=False)
    assert tau_c == tau_py
    assert y_c.tobytes() == y_py.tobytes()


def test_a_diverging_robot_diverges_the_same_in_both_paths():
    """Drag far stiffer than the step (a [plant] table near its bounds): inf, then NaN, the same bits.

    Python's math.sin raises on inf where C's returns NaN; the Python path then goes on as the C does,
    so the sensors' PlantDiverged (hil/robot/sensors.py) names the same value either way.
    """
    p = RobotParams(mass_kg=1.0, Iyy_kgm2=1.0, Izz_kgm2=1.0, arm_length_m=1.0, wheel_radius_m=1.0, diameter_m=4.0,
                    flow_velocity_mps=0.0, water_density_kgpm3=1.0, drag_coefficient=36.0, frontal_area_m2=100.0)
    # v runs away (the drag); phi reaches inf in a few periods, where Python's math.sin raises
    for y0 in ((0.0, 10.0, 0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1.79e308, 1e308, 0.0, 0.0)):
        with np.errstate(all="ignore"):
            y_c, tau_c = closed_loop(p, y0, compiled=True, periods=50)
            y_py, tau_py = closed_loop(p, y0, compiled=False, periods=50)
        assert not np.all(np.isfinite(y_c))
        assert tau_c == tau_py and y_c.tobytes() == y_py.tobytes()


def test_the_paper_robot_in_closed_loop_is_the_python_bits(paper_config):
    """The same on Table 1's robot from a tilt it recovers from (the run the HIL does)."""
    p = RobotParams.from_config(paper_config)
    y0 = (0.0, 0.0, math.radians(8.0), 0.0, math.radians(-6.0), 0.0)
    y_c, tau_c = closed_loop(p, y0, compiled=True)
    y_py, tau_py = closed_loop(p, y0, compiled=False)
    assert np.all(np.isfinite(y_c))
    assert len(set(tau_c)) > 100, "the loop must move the robot, not sit at a fixed point"
    assert tau_c == tau_py and y_c.tobytes() == y_py.tobytes()


@settings(max_examples=100, deadline=None)
@given(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), torques, st.floats(-2, 2))
def test_the_c_derivative_is_the_documented_matrix_form(lib, paper_config, phi, psi, tau, v):
    """docs/model.md: M = sum R(phi, psi) p_i x (tau_i / R, 0, 0), m vdot = sum tau / R + F_d, for the C."""
    p = RobotParams.from_config(paper_config)
    d = c_derivatives(lib, p, (0.3, v, phi, 0.7, psi, -0.4), tau)
    points = rotation(phi, psi) @ p.contact_points_body().T
    forces = np.array(tau) / p.wheel_radius_m
    m_y, m_z = points[2] @ forces, -(points[1] @ forces)
    rel = p.flow_velocity_mps - v
    drag = 0.5 * p.water_density_kgpm3 * p.drag_coefficient * p.frontal_area_m2 * rel * abs(rel)
    expected = [v, (sum(tau) / p.wheel_radius_m + drag) / p.mass_kg, 0.7, m_y / p.Iyy_kgm2, -0.4, m_z / p.Izz_kgm2]
    # the moments are sums of terms up to ~4e3 rad/s^2 that cancel: their rounding is ~1e-12 absolute, so the
    # absolute tolerance follows the terms' size (a wrong matrix form is off by far more)
    scale = np.abs(points) @ np.abs(forces)
    atol = 1e-12 * np.array([1.0, 1.0, 1.0, 1.0 + 1e-3 * scale[2] / p.Iyy_kgm2, 1.0, 1.0 + 1e-3 * scale[1] / p.Izz_kgm2])
    err = np.abs(np.asarray(d) - expected)
    assert np.all(err <= atol + 1e-12 * np.abs(expected)), (d, expected, err)


def test_the_period_is_its_substeps(lib, paper_config):
    """pb_plant_period = substeps calls of pb_plant_substep with h = dt / substeps (rk4_period)."""
    p = RobotParams.from_config(paper_config)
    y0, tau = [0.1, 0.2, 0.3, -1.0, -0.2, 2.0], [0.5, -0.25, 1.0]
    for n in (1, 2, 7):
        buf = (ctypes.c_double * 6)(*y0)
        lib.period(plant_c.plant_params(p).ctypes.data_as(DOUBLE_P), buf, (ctypes.c_double * 3)(*tau), 0.001, n)
        assert hexes(buf) == hexes(model.rk4_period(p.model_constants, y0, tau, 0.001, n))
    assert hexes(model.rk4_period(p.model_constants, y0, tau, 0.001, 1)) != hexes(y0)


# --- the tracer ----------------------------------------------------------------

def trace_one(fn, n_inputs: int) -> Trace:
    t = Trace()
    out = fn(*[t.input(f"a{i}", f"in[{i}]") for i in range(n_inputs)])
    t.store("out[0]", out)
    return t


@pytest.mark.parametrize("fn, what", [
    (lambda x: x if x else -x, "branch"),
    (lambda x: x * 2.0 if x > 0.0 else 0.0, "comparison"),
    (lambda x: max(x, 0.0), "comparison"),
    (lambda x: math.sin(x), "float()"),
    (lambda x: x ** 2, "**"),
    (lambda x: x % 1.0, "%"),
    (lambda x: float(x) * 2.0, "float()"),
    (lambda x: round(x), "round()"),
    (lambda x: np.array([1.0, 2.0]) * x, "ndarray"),
    (lambda x: x * math.inf, "not finite"),
    (lambda x: x * True, "bool"),
])
def test_the_tracer_refuses_what_c_would_not_follow(fn, what):
    """A model edit with no straight-line C form fails the trace loudly, naming the operation."""
    with pytest.raises(TraceError, match="pipebot.hil.robot.model_trace") as err:
        trace_one(fn, 1)
    assert what in str(err.value)


def test_a_branch_in_the_model_fails_the_plant_source(monkeypatch, tmp_path):
    """Were designer.model to branch on the state, write_plant_source would refuse, not write stale C."""
    real = model._drag_force

    def branching(P, v):
        return real(P, v) if v > P.flow_velocity_mps else 0.0

    monkeypatch.setattr(model, "_drag_force", branching)
    with pytest.raises(TraceError, match="comparison"):
        plant_c.write_plant_source(tmp_path)
    assert not (tmp_path / "pb_plant_model.c").exists()


LITERALS = [0.5, 1.0 / 3.0, -2.0 / 3.0, 0.1, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, -0.0, 0.0,
            math.pi, 123456789.0, 2**53]


def test_literals_reach_the_c_exactly(tmp_path):
    """Every float literal the tracer prints compiles back to the same bits (and Python's evaluation order holds)."""
    t = Trace()
    x = t.input("x", "in[0]")
    for i, lit in enumerate(LITERALS):
        t.store(f"out[{2 * i}]", x * lit)
        t.store(f"out[{2 * i + 1}]", (lit - x) / 3.0 + TRACE_MATH.cos(x) * -lit)
    src = tmp_path / "lit.c"
    src.write_text("#include <math.h>\n" + c_function("void f(const double *in, double *out)", t))
    so = tmp_path / "lit.so"
    subprocess.run(["gcc", *plant_c.CFLAGS_PLANT, "-fPIC", "-shared", "-o", str(so), str(src), "-lm"],
                   check=True, timeout=60)
    f = ctypes.CDLL(str(so)).f
    for x in (0.7, -1e-300, 3.0e10):
        out = (ctypes.c_double * (2 * len(LITERALS)))()
        f((ctypes.c_double * 1)(x), out)
        want = [v for lit in LITERALS for v in (x * lit, (lit - x) / 3.0 + math.cos(x) * -lit)]
        assert hexes(out) == hexes(want)
    assert c_literal(-0.0) == "-0.0" and c_literal(0.5) == "0x1p-1"


def test_dead_temporaries_are_left_out_and_inputs_read_before_stores():
    """x of RK4's inner stages is never read: no unused temporary (gcc -Wall -Werror clean), stores last."""
    t = Trace()
    y = [t.input(f"y{i}", f"y[{i}]") for i in range(2)]
    y[0] * 3.0  # recorded as t1, read by no store
    t.store("y[0]", y[1])
    t.store("y[1]", y[0] + y[1])
    lines = t.lines()
    assert lines == ["const double y0 = y[0];", "const double y1 = y[1];", "const double t2 = y0 + y1;",
                     "y[0] = y1;", "y[1] = t2;"]


# --- the generated files and the library ------------------------------------

def test_the_generated_files_say_what_made_them_and_compile_clean(tmp_path):
    c_path, h_path = plant_c.write_plant_source(tmp_path)
    c_text, h_text = c_path.read_text(), h_path.read_text()
    for text in (c_text, h_text):
        assert "generated from designer/model.py by hil/robot/model_trace.py, do not edit" in text
        assert "Scaling" in text and "Overflow" in text
    for decl in ("void pb_plant_substep(const double *params, double y[6], const double tau[3], double h);",
                 "void pb_plant_period(const double *params, double y[6], const double tau[3], double dt, "
                 "unsigned substeps);"):
        assert decl in h_text
    assert f"#define PB_PLANT_N_PARAMS {len(plant_c.PLANT_PARAMS)}" in h_text
    again = plant_c.write_plant_source(tmp_path / "again")
    assert again[0].read_text() == c_text and again[1].read_text() == h_text  # no date: byte-identical
    subprocess.run(["gcc", *plant_c.CFLAGS_PLANT, "-Wall", "-Wextra", "-Wpedantic", "-Wshadow", "-Wconversion",
                    "-Werror", "-c", "-o", str(tmp_path / "p.o"), str(c_path)], check=True, timeout=60)


def test_plant_params_are_the_model_constants(paper_config):
    p = RobotParams.from_config(paper_config)
    arr = plant_c.plant_params(p)
    assert arr.dtype == np.float64 and arr.shape == (len(plant_c.PLANT_PARAMS),)
    assert plant_c.PLANT_PARAMS[0] == "mass_kg" and arr[0] == p.mass_kg
    assert arr[plant_c.PLANT_PARAMS.index("drag_gain_kgpm")] == \
        0.5 * p.water_density_kgpm3 * p.drag_coefficient * p.frontal_area_m2


def test_the_library_is_cached_by_source_hash(tmp_path):
    first = plant_c.build_plant(tmp_path)
    assert first.path.parent == tmp_path / "plant" / plant_c.source_hash()
    stamp = first.path.stat().st_mtime_ns
    assert plant_c.build_plant(tmp_path).path.stat().st_mtime_ns == stamp


def test_no_compiler_gives_none_and_the_reason(tmp_path):
    assert plant_c.compiled_plant(tmp_path, cc="no-such-cc") is None
    assert "no C compiler 'no-such-cc'" in plant_c.why_no_compiled_plant(tmp_path, cc="no-such-cc")
    assert plant_c.why_no_compiled_plant(tmp_path / "never-asked") is None


def test_plant_backend_follows_the_environment(paper_config, monkeypatch):
    p = RobotParams.from_config(paper_config)
    monkeypatch.setenv("PIPEBOT_PLANT", "python")
    assert Plant(p).backend == "python"
    assert Plant(p, compiled=True).backend == "c"
    monkeypatch.setenv("PIPEBOT_PLANT", "c")
    assert Plant(p).backend == "c"
    monkeypatch.setenv("PIPEBOT_PLANT", "fortran")
    with pytest.raises(ValueError, match="PIPEBOT_PLANT"):
        Plant(p)


def test_changing_params_changes_the_c_constants(paper_config):
    """Plant.params is the one place the C's constants come from: setting it re-derives them."""
    p = RobotParams.from_config(paper_config)
    heavy = dataclasses.replace(p, mass_kg=4 * p.mass_kg)
    a, b = Plant(p, compiled=True), Plant(p, compiled=True)
    b.params = heavy
    for plant in (a, b):
        plant.step([1.0, 1.0, 1.0], 0.01)
    assert b.v_mps == pytest.approx(a.v_mps / 4, rel=1e-3)
    ref = Plant(heavy, compiled=False)
    ref.step([1.0, 1.0, 1.0], 0.01)
    assert b.state.tobytes() == ref.state.tobytes()


def test_a_plant_pickles_and_goes_on_with_the_same_bits(paper_config):
    """A Plant sent to another process (pickle) rebuilds its C buffers and continues bit for bit."""
    p = RobotParams.from_config(paper_config)
    a = Plant(p, [0.0, 0.1, 0.2, 0.0, -0.1, 0.0], HIL_SUBSTEPS)
    a.step([0.1, 0.2, 0.3], 0.001)
    b = pickle.loads(pickle.dumps(a))
    assert b.backend == a.backend and b.t_s == a.t_s and b.torque_Nm.tolist() == a.torque_Nm.tolist()
    for plant in (a, b):
        plant.step([0.3, -0.2, 0.1], 0.001)
    assert a.state.tobytes() == b.state.tobytes()


# --- the whole HIL run ------------------------------------------------------------

@pytest.fixture(scope="module")
def built(paper_design, tmp_path_factory) -> tuple[Path, Artifacts]:
    root = tmp_path_factory.mktemp("plant_c_hil")
    (root / "design.json").write_text(canonical_json(paper_design.doc))
    return root, build_firmware(paper_design.doc, root, "gcc")


def cli_rows(root: Path) -> bytes:
    """``pipebot hil --transport sil --scenario paper-3`` as a user runs it: trajectories.csv."""
    out = root / "run-cli"
    run = subprocess.run([sys.executable, "-m", "pipebot.cli", "hil", "--transport", "sil", "--scenario", "paper-3",
                          "--design", str(root / "design.json"), "--build-dir", str(root), "-o", str(out),
                          "--plots", "none"], capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    # 0 or 1 (a check failed); paper-3's own failing claim is a known deviation (wheel 3's torque, docs/errata.md E9)
    assert run.returncode in (0, 1) and not run.stderr, (run.returncode, run.stderr)
    return (out / "trajectories.csv").read_bytes()


def python_loop_rows(doc, art: Artifacts, folder: Path, backend: str, monkeypatch) -> bytes:
    """The Python lockstep loop (hil/runners/lockstep.py), which steps a Plant, with the plant on ``backend``."""
    monkeypatch.setenv("PIPEBOT_PLANT", backend)
    res = session.run(doc, scenarios.load("paper-3"), art, session.TransportOptions("sil", sil_python_loop=True),
                      folder, plot=False, progress=False)
    assert res.outcome.error is None and res.outcome.steps_done == 2000
    return (folder / "trajectories.csv").read_bytes()


def test_pipebot_hil_paper_3_gives_the_torques_of_the_python_plant(built, paper_design, tmp_path, monkeypatch):
    """`pipebot hil --transport sil --scenario paper-3` == the Python loop on the pure-Python plant, every byte.

    Three runs: the CLI (today the batched C loop, with this C plant inside), the Python loop stepping the
    compiled Plant, and the Python loop stepping the pure-Python Plant (the plant as it was before the C).
    trajectories.csv holds the firmware's torques and the states, each row, as text of full precision.
    """
    root, art = built
    pure = python_loop_rows(paper_design.doc, art, tmp_path / "python", "python", monkeypatch)
    compiled = python_loop_rows(paper_design.doc, art, tmp_path / "c", "c", monkeypatch)
    monkeypatch.delenv("PIPEBOT_PLANT")
    assert compiled == pure
    assert cli_rows(root) == pure
    with open(tmp_path / "python" / "trajectories.csv", newline="") as f:
        tau3 = [r["tau3_Nm"] for r in csv.DictReader(f)]
    assert len(tau3) == 2000 and len(set(tau3)) > 100, "the firmware's torques must move"
