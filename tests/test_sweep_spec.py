"""SPEC.toml parsing (hil/contract/sweep_schema.py, hil/sweep/spec_files.py) and its plan (hil/sweep/plan.py)."""
from __future__ import annotations

import math

import pytest

from pipebot.hil.sweep import plan, spec_files as spec
from pipebot.hil.contract.sweep_schema import SpecError

BASE = 'name = "t"\nscenario = "paper-3"\n'


def parse(text: str) -> spec.Spec:
    return spec.parse(BASE + text, "probe")


@pytest.mark.parametrize("text, names", [
    ('[[grid]]\nkey = "scenario.initial.phi_dge"\nvalues = [1.0]\n', "grid[0].key: unknown key path"),
    ('[[grid]]\nkey = "config.pipe.diameter"\nvalues = [0.3]\n', "grid[0].key: unknown key path"),
    ('[[grid]]\nkey = "initial.phi_deg"\nvalues = [1.0]\n', "grid[0].key: a key path starts with scenario."),
    ('[[grid]]\nkey = "scenario.initial.phi_deg"\nlinspace = [0.0, 1.0, 0]\n', "grid[0].linspace: count"),
    ('[[grid]]\nkey = "scenario.initial.phi_deg"\nlinspace = [0.0, 1e300, 3]\n', "grid[0].linspace: must be from -1e+09 to 1e+09"),
    ('[[grid]]\nkey = "scenario.initial.phi_deg"\n', "grid[0]: give linspace"),
    ('[[grid]]\nkey = "scenario.initial.phi_deg[1]"\nvalues = [1.0]\n', "grid[0].key: unknown key path"),
    ('[monte_carlo]\ndraws = 2000000\n', "monte_carlo.draws: must be an integer from 1 to 1000000"),
    ('[monte_carlo]\ndraws = 3\n[[monte_carlo.param]]\nkey = "scenario.plant.mass_kg"\ndist = "gamma"\n',
     "monte_carlo.param[0].dist: must be one of"),
    ('[monte_carlo]\ndraws = 3\n[[monte_carlo.param]]\nkey = "scenario.plant.mass_kg"\ndist = "normal"\n'
     'mean = 2.0\nstd = 0.0\n', "monte_carlo.param[0].std: must be > 0"),
    ('[monte_carlo]\ndraws = 3\n[[monte_carlo.param]]\nkey = "scenario.plant.mass_kg"\ndist = "uniform"\n'
     'low = 2.0\n', "monte_carlo.param[0].high: missing"),
    ('[monte_carlo]\ndraws = 3\n[[monte_carlo.param]]\nkey = "scenario.plant.mass_kg"\ndist = "uniform"\n'
     'low = 2.0\nhigh = 3.0\nmean = 1.0\n', "monte_carlo.param[0].mean: unknown key"),
    ('engine = "gpu"\n', "engine: must be one of"),
    ('colour = 1\n', "colour: unknown key"),
    ('[design]\npreset = "paper"\nconfig = "x.toml"\n', "design: give preset or config"),
    ('[[grid]]\nkey = "scenario.initial.phi_deg"\nvalues = [1.0]\n[fixed]\n"scenario.initial.phi_deg" = 2.0\n',
     "scenario.initial.phi_deg: both fixed and swept"),
    ('[[grid]]\nkey = "scenario.initial.phi_deg"\nlinspace = [0.0, 1.0, 1001]\n[[grid]]\n'
     'key = "scenario.initial.psi_deg"\nlinspace = [0.0, 1.0, 1001]\n', "1002001 runs, at most 1000000"),
])
def test_a_bad_spec_is_one_line_naming_the_key(text, names):
    with pytest.raises(SpecError) as info:
        parse(text)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("probe: ") and names in msg, msg


def test_missing_name_and_unknown_builtin():
    with pytest.raises(SpecError, match="name: missing"):
        spec.parse('scenario = "paper-3"\n', "probe")
    with pytest.raises(SpecError, match=r"does not exist.*roa"):
        spec.load("roaa")


def test_grid_values_are_numpy_linspace_and_lists_stay_as_given():
    import numpy as np

    s = parse('[[grid]]\nkey = "scenario.initial.phi_deg"\nlinspace = [-40.0, 40.0, 41]\n'
              '[[grid]]\nkey = "scenario.sensors.imu.noise_std"\nvalues = [[0.001, 0, 0, 0], [0, 0, 0, 0]]\n')
    assert list(s.grids[0].values) == list(np.linspace(-40.0, 40.0, 41))
    assert s.grids[1].values == ([0.001, 0, 0, 0], [0, 0, 0, 0])
    assert s.n_runs == 82


def test_builtins_parse_and_state_their_sizes():
    assert set(spec.builtin_names()) >= {"roa", "diameter", "monte-carlo"}
    roa = spec.load("roa")
    assert [len(g.values) for g in roa.grids] == [41, 41]
    assert min(roa.grids[0].values) == -40.0 and max(roa.grids[0].values) == 40.0
    mc = spec.load("monte-carlo").monte_carlo
    assert mc.draws == 1000 and all(d.why for d in mc.params)
    d = spec.load("diameter")
    assert {g.key for g in d.grids} == {"config.pipe.diameter_m", "scenario.plant.diameter_m"}
    assert 0.4 in d.grids[0].values  # the paper's design, whose K is the fixed one


def test_the_plan_counts_runs_makes_each_design_once_and_is_deterministic(tmp_path):
    text = ('[fixed]\n"scenario.duration_s" = 0.1\n'
            '[[grid]]\nkey = "config.pipe.diameter_m"\nvalues = [0.3, 0.4, 0.3]\n'
            '[[grid]]\nkey = "scenario.initial.phi_deg"\nlinspace = [-10.0, 10.0, 2]\n'
            '[monte_carlo]\ndraws = 3\nseed = 5\n[[monte_carlo.param]]\nkey = "scenario.plant.mass_kg"\n'
            'dist = "truncnormal"\nmean = 2.23\nstd = 0.1\nlow = 2.2\nhigh = 2.3\n')
    p = plan.make_plan(parse(text), tmp_path)
    assert len(p.runs) == 3 * 2 * 3
    assert len(p.designs) == 2  # 0.3 twice: one design
    assert sorted(x.name for x in (tmp_path / "designs").iterdir()) == sorted(p.designs)
    assert all((tmp_path / "designs" / h / "design.json").is_file() for h in p.designs)
    assert p.runs[0].design == p.runs[-1].design != p.runs[6].design
    # every run's overrides: the fixed key, the swept scenario keys, the draw's sensor seed
    r = p.runs[4]
    o = dict(r.overrides)
    assert set(o) == {"duration_s", "initial.phi_deg", "plant.mass_kg", "sensors.seed"}
    assert o["sensors.seed"] == r.seed and 2.2 <= o["plant.mass_kg"] <= 2.3
    # draws are per draw index: the same across grid points; seeds differ between draws
    masses = [dict(x.overrides)["plant.mass_kg"] for x in p.runs]
    assert masses[:3] == masses[3:6] and len(set(masses[:3])) == 3
    assert len({x.seed for x in p.runs[:3]}) == 3
    again = plan.make_plan(parse(text))
    assert [(x.run_id, x.overrides, x.design, x.seed) for x in again.runs] == \
        [(x.run_id, x.overrides, x.design, x.seed) for x in p.runs]


def test_draws_follow_their_distributions():
    mc = parse('[monte_carlo]\ndraws = 4000\nseed = 1\n'
               '[[monte_carlo.param]]\nkey = "scenario.plant.mass_kg"\ndist = "uniform"\nlow = 2.0\nhigh = 3.0\n'
               '[[monte_carlo.param]]\nkey = "scenario.plant.Iyy_kgm2"\ndist = "normal"\nmean = 1.0\nstd = 0.1\n'
               '[[monte_carlo.param]]\nkey = "scenario.plant.Izz_kgm2"\ndist = "truncnormal"\nmean = 1.0\n'
               'std = 0.5\nlow = 0.9\nhigh = 1.2\n').monte_carlo
    (u, n, t), seeds = plan.draw_values(mc)
    assert 2.0 <= min(u) and max(u) < 3.0 and abs(sum(u) / len(u) - 2.5) < 0.02
    mean = sum(n) / len(n)
    assert abs(mean - 1.0) < 0.01 and abs(math.sqrt(sum((x - mean) ** 2 for x in n) / len(n)) - 0.1) < 0.01
    assert 0.9 <= min(t) and max(t) <= 1.2 and max(t) > 1.19 and min(t) < 0.91
    assert len(set(seeds)) == 4000 and all(0 <= s < 2**64 for s in seeds)


def test_a_value_the_scenario_refuses_names_the_run_and_the_key():
    with pytest.raises(SpecError) as info:
        plan.make_plan(parse('[[grid]]\nkey = "scenario.initial.phi_deg"\nvalues = [10.0, 500.0]\n'))
    assert "run r0001 (scenario.initial.phi_deg=500.0)" in str(info.value) and "initial.phi_deg: must be from -180 to 180" in str(info.value)
    with pytest.raises(SpecError, match="plant.diameter_m: an arm of 0.17 m"):
        plan.make_plan(parse('[[grid]]\nkey = "scenario.plant.diameter_m"\nvalues = [0.5]\n'))


def test_the_rerun_command_carries_every_override_and_the_seed(tmp_path):
    p = plan.make_plan(parse('[[grid]]\nkey = "scenario.sensors.imu.bias[2]"\nvalues = [0.1]\n'), tmp_path)
    cmd = plan.rerun_command(p, p.runs[0])
    assert "--set 'sensors.imu.bias[2]=0.1' --set sensors.seed=0" in cmd
    assert f"--design {tmp_path}/designs/{p.runs[0].design}/design.json" in cmd
