"""The ensemble of perturbed courses (`[robust]`, experiments.configs.ensemble) and its aggregation in the cost."""
from __future__ import annotations

import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from experiments.configs import config
from optim import costs
from optim.search import aggregate_members

sys.path.insert(0, str(Path(__file__).resolve().parent))


def robust_cfg(tmp_path, robust: str, extra: str = ""):
    p = tmp_path / "r.toml"
    p.write_text(f'name = "r"\nsearch = "w"\nv_tgt = [3.0, 3.3]\nt_sim = 4.0\n{extra}[robust]\n{robust}\n')
    return config.load(p)


def test_each_scenario_becomes_its_members_on_the_same_courses(tmp_path):
    cfg = robust_cfg(tmp_path, "members = 3\nstart_speed_jitter_pct = 10.0\nroughness = 0.03\nseed = 4",
                     'start_speed = "v_tgt"\n')
    specs = cfg.scenario_specs()
    assert cfg.n_members == 3 and [len(p) for p in specs] == [3, 3]
    assert [s.label for s in specs[0]] == ["v3.00_m0", "v3.00_m1", "v3.00_m2"]
    assert [s.rough_seed for s in specs[0]] == [s.rough_seed for s in specs[1]]  # common courses
    assert len({s.rough_seed for s in specs[0]}) == 3 and all(s.rough_amp == 0.03 for s in specs[0])
    v0 = np.array([s.v_start for s in specs[1]])
    assert np.all(np.abs(v0 / 3.3 - 1.0) <= 0.1) and len(set(v0)) == 3
    assert cfg.cost_weights() == (1.0,)  # the weights count scenarios, not members
    assert cfg.scenario_specs() == robust_cfg(tmp_path, "members = 3\nstart_speed_jitter_pct = 10.0\n"
                                              "roughness = 0.03\nseed = 4", 'start_speed = "v_tgt"\n').scenario_specs()
    flat = robust_cfg(tmp_path, "seeds = [5, 6]\nroughness = 0.0")
    assert [s.rough_seed for s in flat.scenario_specs()[0]] == [None, None] and flat.n_members == 2


def test_a_config_without_robust_is_unchanged_and_a_bad_one_names_the_key(tmp_path):
    assert config.load("smoke").robust is None and config.load("smoke").n_members == 1
    with pytest.raises(config.ConfigError, match="exactly one of members"):
        robust_cfg(tmp_path, "members = 2\nseeds = [1, 2]")
    with pytest.raises(config.ConfigError, match="robust.start_speed_jitter_pct"):
        robust_cfg(tmp_path, "members = 2\nstart_speed_jitter_pct = 80.0")


def test_the_worst_member_branch_decides_then_the_mean_on_it():
    S, P, n_per, E = 1, 3, 2, 3
    Jc = jnp.asarray([[[1.0, 2.0, 3.0, 10.0, 20.0, 30.0],        # all steady: means 2 and 20
                       [1.0, 2.0, 2990.0, 5.0, 5.0, 5.0],        # one member falls: scores the fall
                       [100.0, 3.0, 200.0, 5.0, 6.0, 7.0]]])
    bc = jnp.asarray([[[1, 1, 1, 0, 0, 0],
                       [1, 1, costs.FALL, 0, 0, 0],
                       [2, 1, 2, 0, 0, 0]]], jnp.int32)
    J, b = aggregate_members(Jc.reshape(S, P, n_per * E), bc, E)
    np.testing.assert_allclose(np.asarray(J), [[[2.0, 20.0], [2990.0, 5.0], [150.0, 6.0]]])
    assert np.asarray(b).tolist() == [[[1, 0], [costs.FALL, 0], [2, 0]]]
    J1, b1 = aggregate_members(Jc, bc, 1)  # no ensemble: the columns as they are
    assert J1 is Jc and b1 is bc


def test_a_search_over_an_ensemble_ranks_a_candidate_falling_on_one_member_last():
    from fakes import FakeMeasures, FakeScenario, columns, stand_in
    from optim import maps
    from optim.search import Problem, evaluate_population
    from test_search import N, W0, space

    E = 2
    v = jnp.full((E, 1), 3.0)
    cols = columns(FakeScenario(v_tgt=v, seg_start=jnp.zeros_like(v), win_end=jnp.full_like(v, 10.0)))

    def evaluate(w, dc):  # candidate 0 falls on member 1 only; everyone else runs with C_E 1
        P, C = w.shape[:2]
        fallen = jnp.zeros((P, C), bool).at[0, 1].set(True)
        return FakeMeasures(fallen=fallen, x_fall=jnp.full((P, C), 20.0), t_ds=jnp.zeros((P, C)),
                            v_avg=jnp.full((P, C, 1), 3.0), cost_of_transport=jnp.ones((P, C)),
                            d_steady=jnp.zeros((P, C)), t_reach=jnp.zeros((P, C, 1)),
                            n_steps=jnp.full((P, C), 20, jnp.int32))

    pm = maps.stack([maps.WMap.centred(space(), W0)])
    problem = Problem(pmap=pm, weight=jnp.ones((1,)), kind="w", n_members=E).check(cols)
    J, b, m = evaluate_population(problem, cols, jnp.zeros((1, 4, N)), stand_in(evaluate))
    assert int(b[0, 0]) == costs.FALL and np.all(np.asarray(b[0, 1:]) == costs.STEADY)
    assert float(J[0, 0]) > float(np.max(np.asarray(J[0, 1:])))
    assert m.fallen.shape == (1, 4, E)  # every member's measures are kept


def test_start_angle_jitter_moves_each_members_pose_and_keeps_its_clearance(tmp_path):
    from envs import rollout, scenario, step as st
    from neuromech import skeleton

    cfg = robust_cfg(tmp_path, "members = 3\njoint_angle_jitter_deg = 1.0\nseed = 2")
    specs = cfg.scenario_specs()[0]
    offs = np.array([s.pose_jitter_deg for s in specs])
    assert offs.shape == (3, 6) and np.all(np.abs(offs) <= 1.0) and len({tuple(o) for o in offs}) == 3
    # the angle draws come after the others: the courses are those of the same config without them
    plain = robust_cfg(tmp_path, "members = 3\nseed = 2").scenario_specs()[0]
    assert [s.rough_seed for s in specs] == [s.rough_seed for s in plain]

    ec = st.EnvConsts.build(backend="planar")
    base = [p for p in plain][:1] + list(specs)
    s0 = rollout.reset(ec, scenario.stack(base))
    phi = np.asarray(jnp.stack([skeleton.inner_angles(q) for q in s0.phys.qpos]))  # (4, 2, 3) rad
    np.testing.assert_allclose(np.rad2deg(phi[1:] - phi[0]), offs.reshape(3, 2, 3), atol=1e-4)
    pts = np.asarray(jnp.stack([skeleton.points(ec.body.seg, q)[:4] for q in s0.phys.qpos]))
    np.testing.assert_allclose(pts[:, :, 1].min(axis=1), pts[0, :, 1].min(), atol=1e-6)  # same clearance
    # zero jitter is exactly the unjittered start, so stored results replay bit for bit
    q_plain = rollout.reset(ec, scenario.stack(plain[:1])).phys.qpos
    assert np.array_equal(np.asarray(q_plain[0]), np.asarray(s0.phys.qpos[0]))


def test_a_pose_jitter_of_the_wrong_length_is_named():
    from envs import scenario
    with pytest.raises(ValueError, match="pose_jitter_deg needs 6"):
        scenario.make([3.0], t_end=4.0, pose_jitter_deg=[1.0, 2.0])


def test_switch_jitter_moves_each_members_target_switches_and_push_together_and_nothing_else(tmp_path):
    from experiments.configs import ensemble
    base = config.load("push_acc").scenario_specs()[0][0]
    plain = ensemble.Robust(members=4, start_speed_jitter_pct=5.0, seed=3)
    moved = plain.model_copy(update={"switch_jitter_s": 0.3})
    a, b = ensemble.expand(base, plain), ensemble.expand(base, moved)
    for x, y, (*_, d) in zip(a, b, moved.courses()):
        assert (x.rough_seed, x.v_start) == (y.rough_seed, y.v_start)  # the older draws are unchanged
        assert 0 < abs(d) <= 0.3 and x.seg_start == (0.0, 12.0)
        assert y.seg_start == (0.0, round(12.0 + d, 9))
        assert y.push_start[0] == pytest.approx(12.0 + d) and y.push_end[0] == pytest.approx(13.5 + d)
        assert y.push_start[1] == x.push_start[1] == 0.0  # the padding (no push) stays
    late = base.__class__(**{**base.__dict__, "seg_start": (0.0, 29.9)})
    with pytest.raises(ValueError, match="switch_jitter_s moves a target switch"):
        ensemble.expand(late, ensemble.Robust(members=8, switch_jitter_s=2.0))
