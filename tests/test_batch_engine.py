"""The batched engine (hil/batch): every robot bit-identical to its single sil run, the C quantization, refusals.

The reference is the Python lockstep runner (hil.runners.lockstep.run_lockstep) over the real SIL library
(SilLink): its recorder's arrays, the TORQUE frames it received, the firmware state of every row and every
frame in order. Floats are compared as bits (a -0.0 for a 0.0 is a difference).
"""
from __future__ import annotations

import ctypes
import functools
import math
from dataclasses import dataclass, replace

import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st

from pipebot.common.errors import UserError
from pipebot.designer.firmware_build import build_firmware
from pipebot.designer.wire import STATES
from pipebot.hil.batch import clib
from pipebot.hil.batch.batch_run import RAW_NAMES, raw_limits
from pipebot.hil.batch.captured_frames import frame_messages
from pipebot.hil.batch.engine import BatchEngine, run_batch
from pipebot.hil.batch.inputs import first_step_at, setpoint_segments, v_ref_column
from pipebot.hil.links.sil_library import SilApp, load_library
from pipebot.hil.links.sil_link import SilLink
from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.results.recorder import NUMERIC_COLUMNS, Recorder
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.robot.scenario import InitialState, Scenario
from pipebot.hil.robot.sensors import EncoderSettings, ImuSettings, SensorSettings
from pipebot.hil.runners.lockstep import run_lockstep

NOISY = """
name = "noisy"
duration_s = 1.0
flow_velocity_mps = 0.3
[setpoint]
profile = [[0.0, 0.3], [0.25, 0.6], [0.5, -0.2], [0.5004, 0.1]]
[initial]
phi_deg = 12.0
psi_deg = -8.0
phidot_radps = 0.5
v_mps = 0.1
[sensors]
seed = 12345
[sensors.imu]
noise_std = [0.002, 0.01, 0.0, 0.02]
bias = [0.001, -0.003, 0.002, 0.0]
latency_periods = 3
[sensors.encoders]
counts_per_rev = 2048
noise_std_radps = 0.05
bias_radps = 0.01
latency_periods = 2
[actuators]
hold_periods = 3
"""


@dataclass(frozen=True)
class Heavier(Scenario):
    """A scenario whose simulated robot differs from the design's (what ``[plant]`` does): mass times ``scale``."""

    scale: float = 1.0

    def params(self, base):
        p = super().params(base)
        return replace(p, mass_kg=p.mass_kg * self.scale)


def heavier(sc: Scenario, scale: float) -> Heavier:
    return Heavier(**{f: getattr(sc, f) for f in sc.__dataclass_fields__}, scale=scale)


class Keeping(Recorder):
    """The real recorder, also keeping each row's firmware state and every message."""

    def __init__(self, folder):
        super().__init__(folder)
        self.states: list[str] = []
        self.messages: list[tuple[float, int, bytes, bool]] = []

    def row(self, t, state, tau, v_ref, fw_state, fw_reason=""):
        self.states.append(fw_state)
        super().row(t, state, tau, v_ref, fw_state, fw_reason)

    def message(self, can_id, data, tx, t):
        self.messages.append((t, can_id, bytes(data), tx))
        super().message(can_id, data, tx, t)


@dataclass
class Single:
    arrays: dict
    tau_raw: np.ndarray
    states: list[str]
    messages: list
    outcome: object


@functools.lru_cache(maxsize=4)
def wire_of(art) -> Wire:
    return Wire(art.generated / "pipebot.dbc")


def single_sil(doc, sc, art, folder) -> Single:
    """One run through the Python lockstep loop and the SIL library, as `pipebot hil --transport sil`."""
    rec = Keeping(folder)
    wire = wire_of(art)
    try:
        out = run_lockstep(doc, sc, SilLink(SilApp(load_library(art.sil_library))), wire, rec)
    finally:
        rec.close()
    torque_id = wire.by_name["TORQUE"].can_id
    answers = [wire.decode(i, d)[1] for _, i, d, tx in rec.messages if i == torque_id and not tx]
    tau_raw = np.array([[a["TAU1"], a["TAU2"], a["TAU3"]] for a in answers], dtype=np.int16).reshape(-1, 3)
    return Single(rec.arrays(), tau_raw, rec.states, rec.messages, out)


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def assert_same(run, ref: Single) -> None:
    """Every recorded float bit for bit, the raw torques, the firmware state of each row, the states seen."""
    assert run.error is None and ref.outcome.error is None
    assert run.steps == len(ref.arrays["t_s"]) == run.steps_planned
    for c in NUMERIC_COLUMNS:
        assert np.array_equal(bits(run.arrays[c]), bits(ref.arrays[c])), c
    assert np.array_equal(run.tau_raw, ref.tau_raw)
    assert [STATES[s] for s in run.firmware_state] == ref.states
    assert run.states_seen == ref.outcome.states_seen
    assert run.missed_steps == ref.outcome.missed_steps and run.late_answers == ref.outcome.late_answers


@pytest.fixture(scope="module")
def doc(paper_design):
    return paper_design.doc


@pytest.fixture(scope="module")
def art(doc, tmp_path_factory):
    return build_firmware(doc, tmp_path_factory.mktemp("batch-build"), "gcc")


@pytest.fixture(scope="module")
def engine(doc, art):
    return BatchEngine(doc, art)  # builds libpipebot_batch.so beside the SIL library


BEYOND = {  # the IMU reads beyond the design range (0.8 rad): the firmware goes to FAULT
    "tilted": InitialState(phi_deg=50.0),  # from the first reading on
    "escaping": InitialState(phi_deg=45.0, phidot_radps=20.0),  # RUN, then FAULT as the tilt escapes
}


def scenario_named(name: str) -> Scenario:
    if name == "noisy":
        return scenarios.parse(NOISY, "noisy")
    if name in BEYOND:
        return replace(scenarios.load("paper-3"), name=name, duration_s=0.5, initial=BEYOND[name])
    return scenarios.load(name)


@pytest.mark.parametrize("name", ["paper-1", "paper-2", "paper-3", "noisy", "tilted", "escaping"])
def test_one_robot_is_its_single_sil_run_bit_for_bit(name, doc, art, engine, tmp_path):
    sc = scenario_named(name)
    ref = single_sil(doc, sc, art, tmp_path)
    [run] = engine.run([sc], capture=0)
    assert_same(run, ref)
    assert run.metrics == compute_metrics(ref, sc)
    # every frame, in order, as the single run's recorder booked it (what a run folder's can.log is made of)
    assert frame_messages(run.frames, engine.const.period_s) == ref.messages
    assert run.max_abs_raw["TAU1"] == int(np.abs(ref.tau_raw[:, 0].astype(int)).max())
    assert run.sat_steps == int(np.any(np.abs(ref.tau_raw.astype(int)) >= raw_limits(doc)["TAU1"], axis=1).sum())
    assert run.stayed_in_run == (name not in BEYOND) and ("FAULT" in run.states_seen) == (name in BEYOND)


def compute_metrics(ref: Single, sc: Scenario) -> dict:
    from pipebot.hil.results.metrics import Trajectory, compute

    a = ref.arrays
    return compute(Trajectory.from_arrays(*(a[c] for c in NUMERIC_COLUMNS)), sc.metric_options)


def mixed(n: int, seed: int) -> list[Scenario]:
    """``n`` short scenarios differing in everything but the design, drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    base = scenarios.load("paper-3")
    out = []
    for i in range(n):
        dur = float(rng.uniform(0.2, 0.3))
        times = np.sort(rng.uniform(0.0, dur, int(rng.integers(0, 3))))
        profile = ((0.0, float(rng.uniform(-0.5, 1.0))),) + tuple((float(t), float(rng.uniform(-0.8, 1.2)))
                                                                 for t in times if t > 0)
        noisy = rng.random() < 0.5
        std = tuple(float(rng.choice([0.0, rng.uniform(0, 0.01)])) for _ in range(4)) if noisy else (0.0,) * 4
        imu = ImuSettings(std, tuple(float(rng.uniform(-0.01, 0.01)) if rng.random() < 0.3 else 0.0
                                     for _ in range(4)), int(rng.integers(0, 4)))
        enc = EncoderSettings(int(rng.choice([0, rng.integers(256, 4097)])),
                              float(rng.uniform(0, 0.1)) if rng.random() < 0.4 else 0.0,
                              float(rng.uniform(-0.05, 0.05)) if rng.random() < 0.3 else 0.0, int(rng.integers(0, 3)))
        sc = replace(base, name=f"mixed-{i}", duration_s=dur, profile=profile,
                     flow_velocity_mps=float(rng.uniform(-0.5, 0.5)) if rng.random() < 0.3 else None,
                     initial=InitialState(phi_deg=float(rng.uniform(-35, 35)), psi_deg=float(rng.uniform(-35, 35)),
                                          phidot_radps=float(rng.uniform(-1, 1)), v_mps=float(rng.uniform(-0.2, 0.5))),
                     sensors=SensorSettings(imu, enc, int(rng.integers(0, 2**63))),
                     faults=replace(base.faults, hold_periods=int(rng.integers(0, 4))))
        out.append(heavier(sc, float(rng.uniform(0.7, 1.5))) if rng.random() < 0.3 else sc)
    return out


def test_a_thousand_mixed_robots_in_one_batch_are_each_their_own_run(doc, art, engine, tmp_path):
    scs = mixed(1000, seed=11)
    together = engine.run(scs, metrics=False)
    alone = engine.run(scs, metrics=False, group_size=1)  # each robot its own C batch
    assert len({r.steps for r in together}) > 50  # the durations did differ
    for a, b in zip(together, alone):
        assert a.steps == b.steps == a.steps_planned and a.error is None
        for c in NUMERIC_COLUMNS:
            assert np.array_equal(bits(a.arrays[c]), bits(b.arrays[c])), (a.scenario.name, c)
        assert np.array_equal(a.tau_raw, b.tau_raw) and np.array_equal(a.firmware_state, b.firmware_state)
        assert a.max_abs_raw == b.max_abs_raw and a.sat_steps == b.sat_steps and a.states_seen == b.states_seen
    sample = np.random.default_rng(5).choice(len(scs), 24, replace=False)
    for i in sample:
        assert_same(together[i], single_sil(doc, scs[i], art, tmp_path / str(i)))


def test_blocks_of_steps_do_not_change_a_bit(engine):
    """Noise drawn in blocks of 7 steps and outputs filled in 7 C calls: the same run as one call."""
    scs = [scenarios.parse(NOISY, "noisy"), *mixed(20, seed=3)]
    one = engine.run(scs, metrics=False)
    blocks = engine.run(scs, metrics=False, block_steps=7)
    for a, b in zip(one, blocks):
        for c in NUMERIC_COLUMNS:
            assert np.array_equal(bits(a.arrays[c]), bits(b.arrays[c]))


def test_a_robot_that_diverges_stops_where_its_single_run_stops(doc, art, engine, tmp_path):
    """A robot a thousand times too light: the stiff drag of eq. (1) makes RK4 overflow within a few steps."""
    sc = heavier(replace(scenarios.load("paper-3"), duration_s=0.3, flow_velocity_mps=1.0), 1e-3)
    rec = Keeping(tmp_path)
    wire = wire_of(art)
    with pytest.raises(ValueError) as exc:  # the sensors refuse the non-finite state: PlantDiverged
        run_lockstep(doc, sc, SilLink(SilApp(load_library(art.sil_library))), wire, rec)
    rec.close()
    ref_arrays = rec.arrays()
    [run, ok] = engine.run([sc, scenarios.load("paper-1")], metrics=False)
    assert 0 < run.steps == len(ref_arrays["t_s"]) < run.steps_planned
    assert run.error == str(exc.value) and "\n" not in run.error
    assert not math.isfinite(float(np.sum(run.final_state)))
    for c in NUMERIC_COLUMNS:
        assert np.array_equal(bits(run.arrays[c]), bits(ref_arrays[c]))
    assert ok.error is None and ok.steps == ok.steps_planned  # its neighbour in the batch went on


def test_a_fault_scenario_is_refused_in_one_line_naming_it(doc, tmp_path):
    good, bad = scenarios.load("paper-3"), scenarios.load("imu-loss")
    with pytest.raises(UserError) as exc:
        run_batch(doc, [good, bad], tmp_path / "nothing-built-here")  # refused before anything is built
    assert "imu-loss" in str(exc.value) and "[[faults]]" in str(exc.value) and "\n" not in str(exc.value)
    assert not (tmp_path / "nothing-built-here").exists()


def test_a_library_of_another_design_is_refused(doc, engine):
    other = dict(doc, design_hash="0" * 64)
    with pytest.raises(UserError, match="another folder") as exc:
        BatchEngine(other, engine.lib)
    assert "\n" not in str(exc.value)


def test_without_arrays_the_metrics_and_summaries_are_the_same(engine):
    scs = mixed(30, seed=4)
    kept = engine.run(scs)
    lean = engine.run(scs, keep_arrays=False, group_size=7)
    assert all(r.arrays is None and r.tau_raw is None for r in lean)
    for a, b in zip(kept, lean):
        assert a.metrics == b.metrics and [c.passed for c in a.checks] == [c.passed for c in b.checks]
        assert (a.steps, a.sat_steps, a.max_abs_raw, a.states_seen) == (b.steps, b.sat_steps, b.max_abs_raw,
                                                                        b.states_seen)
        assert np.array_equal(bits(a.final_state), bits(b.final_state))


def test_the_struct_mirrors_match_the_library_and_a_wrong_one_is_refused(engine, monkeypatch):
    for which, (name, mirror) in clib.MIRRORS.items():  # what load() checked: sizes and offsets agree
        offsets = (ctypes.c_size_t * 64)()
        size, want = engine.lib.lib.pb_batch_layout(which, offsets, 64), mirror()
        assert (size, list(offsets[:len(want[1])])) == (want[0], want[1]), name
    monkeypatch.setitem(clib.MIRRORS, 2, ("pb_batch_result_t", lambda: (clib.RESULT_DTYPE.itemsize + 8, [])))
    with pytest.raises(RuntimeError, match="pb_batch_result_t differs"):
        clib.load(engine.lib.path)


def test_headroom_names_and_limits(doc, engine):
    [run] = engine.run([replace(scenarios.load("paper-3"), duration_s=0.2)], metrics=False)
    limits = raw_limits(doc)
    assert set(run.max_abs_raw) == set(limits) == set(RAW_NAMES)
    assert all(0 <= run.max_abs_raw[n] <= limits[n] for n in RAW_NAMES)
    assert run.max_abs_raw["V_REF"] == engine.const.setpoint.to_raw(0.5)  # paper-3's V_d, raw
    assert run.max_abs_raw["INTEG1"] > 0 and run.stayed_in_run


def edge_scenarios(engine, n: int, seed: int) -> list[Scenario]:
    """2-step runs whose first readings ``(true + bias) + std * noise`` land within a few ulps of a rounding edge.

    Every IMU channel and the wheel speed of each robot sits on an edge ``(k + 1/2) LSB``, so an operation in
    another order than hil/robot/sensors.py's would flip some raw word that the frames carry.
    """
    rng = np.random.default_rng(seed)
    base = replace(scenarios.load("paper-3"), duration_s=0.002)
    radius = engine.base.wheel_radius_m
    out = []
    for i in range(n):
        sensor_seed = int(rng.integers(0, 2**32))
        imu_seed, enc_seed = np.random.SeedSequence(sensor_seed).spawn(2)  # as Sensors does
        n_imu = np.random.default_rng(imu_seed).standard_normal(4)
        n_enc = np.random.default_rng(enc_seed).standard_normal(3)
        std = rng.uniform(0, 3e-3, 4) * (rng.random(4) < 0.8)
        bias = rng.uniform(-3e-3, 3e-3, 4)
        true = []
        for j, ch in enumerate(engine.const.channels[:4]):
            edge = (int(rng.integers(-400, 400)) + 0.5) * ch.fmt.lsb
            x = edge - bias[j] - std[j] * n_imu[j]
            for _ in range(int(rng.integers(-3, 4))):
                x = math.nextafter(x, math.inf)
            true.append(x)
        e_std, e_bias = float(rng.uniform(0, 0.02)), float(rng.uniform(-0.02, 0.02))
        w_edge = (int(rng.integers(-300, 300)) + 0.5) * engine.const.channels[4].fmt.lsb
        v0 = (w_edge - e_bias - e_std * n_enc[0]) * radius
        for _ in range(int(rng.integers(-3, 4))):
            v0 = math.nextafter(v0, math.inf)
        sensors = SensorSettings(ImuSettings(tuple(std), tuple(bias)), EncoderSettings(0, e_std, e_bias), sensor_seed)
        out.append(replace(base, name=f"edge-{i}", sensors=sensors,
                           initial=InitialState(phi_deg=math.degrees(true[0]), phidot_radps=true[1],
                                                psi_deg=math.degrees(true[2]), psidot_radps=true[3], v_mps=v0)))
    return out


def test_readings_on_rounding_edges_are_the_single_runs_word_for_word(doc, art, engine, tmp_path):
    scs = edge_scenarios(engine, 150, seed=8)
    runs = engine.run(scs, metrics=False, capture=None)
    for i, sc in enumerate(scs):
        ref = single_sil(doc, sc, art, tmp_path / str(i))
        [mine] = engine.run([sc], metrics=False, capture=0)
        assert frame_messages(mine.frames, engine.const.period_s) == ref.messages, sc.name
        assert np.array_equal(runs[i].tau_raw, ref.tau_raw)


# --- the quantization in C equals Channel.to_raw ------------------------------------------------------

def _edges(engine) -> list[tuple[int, float]]:
    """Per channel: half an LSB either side of the range's ends and of 0, the ends, and just beyond."""
    out = []
    for j, ch in enumerate(engine.const.channels):
        lsb = ch.fmt.lsb
        for raw in (ch.signal.raw_min, ch.signal.raw_max, ch.fmt.raw_min, ch.fmt.raw_max, 0, 1, -1):
            for d in (-0.5, 0.5, 0.0, -1.0, 1.0):
                x = (raw + d) * lsb
                out += [(j, x), (j, math.nextafter(x, math.inf)), (j, math.nextafter(x, -math.inf))]
    return out


def test_c_quantization_equals_channel_to_raw_at_the_edges(engine):
    chans = engine.const.c_channels()
    huge = [0.0, -0.0, 1e308, -1e308, math.inf, -math.inf, 5e-324, -5e-324, 0.49999999999999994]
    cases = _edges(engine) + [(j, x) for j in range(len(chans)) for x in huge]
    assert len(cases) > 700
    for j, x in cases:
        assert clib.to_raw(engine.lib, chans[j], x) == engine.const.channels[j].to_raw(x), (j, x)


@settings(max_examples=400, deadline=None)
@given(j=st.integers(0, clib.CHANNELS - 1),
       x=st.floats(allow_nan=False, allow_infinity=True) | st.floats(-50.0, 50.0))
@example(j=0, x=1.0 + 2.0**-16)
def test_c_quantization_equals_channel_to_raw(engine, j, x):
    chans = engine.const.c_channels()
    assert clib.to_raw(engine.lib, chans[j], x) == engine.const.channels[j].to_raw(x)


def test_c_quantization_refuses_nan_like_python(engine):
    chans = engine.const.c_channels()
    for j, ch in enumerate(engine.const.channels):
        with pytest.raises(ValueError, match="NaN"):
            ch.to_raw(math.nan)
        with pytest.raises(ValueError, match="NaN"):
            clib.to_raw(engine.lib, chans[j], math.nan)


# --- the set-point as segments equals Scenario.setpoint step by step ----------------------------------

@settings(max_examples=200, deadline=None)
@given(steps=st.lists(st.tuples(st.floats(0.0, 0.2), st.floats(-1.4, 1.4)), max_size=6),
       rate=st.sampled_from([1000.0, 333.0, 250.0]))
def test_setpoint_segments_give_the_single_runs_raw_set_point_at_every_step(engine, steps, rate):
    times = sorted({round(t, 6) for t, _ in steps if t > 0})
    profile = ((0.0, 0.25),) + tuple((t, v) for t, (_, v) in zip(times, steps))
    sc = replace(scenarios.load("paper-3"), duration_s=0.25, profile=profile)
    ts = 1.0 / rate
    n = sc.periods(ts)
    segs = setpoint_segments(sc, ts, n, engine.const.setpoint)
    ks = [k for k, _ in segs]
    assert ks[0] == 0 and ks == sorted(set(ks))
    t = np.arange(n, dtype=float) * ts
    want = [engine.const.setpoint.to_raw(sc.setpoint(k * ts)) for k in range(n)]
    got = [segs[max(i for i, (k0, _) in enumerate(segs) if k0 <= k)][1] for k in range(n)]
    assert got == want
    assert np.array_equal(v_ref_column(sc, t), np.array([sc.setpoint(k * ts) for k in range(n)]))
    for tj, _ in profile:
        k = first_step_at(tj, ts)
        assert k * ts + 1e-9 >= tj and (k == 0 or (k - 1) * ts + 1e-9 < tj)
