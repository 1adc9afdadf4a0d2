"""The monotone speed map of w = K [1, f(v_tgt)] (optim/speedmap.py), on stand-in S-curves (no env)."""
from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from optim import maps
from optim import speedmap as sm
from optim.search import Problem, Search, evaluate_point

TARGETS = np.round(np.arange(2.4, 3.9001, 0.1), 6)


def s_curve(c):
    """Stand-in for Fig. 4a's black line: actual speed vs commanded, flat ends, steep middle.
    Off by up to 0.21 m/s without a map; strictly increasing (slope >= 0.3)."""
    c = np.asarray(c, np.float64)
    return 3.1 + 0.3 * (c - 3.2) + 0.55 * np.tanh(2.2 * (c - 3.2))


def s_curve_inverse(v):
    v = np.asarray(v, np.float64)
    lo, hi = np.full_like(v, -10.0), np.full_like(v, 20.0)
    for _ in range(80):  # bisection
        mid = 0.5 * (lo + hi)
        up = s_curve(mid) < v
        lo, hi = np.where(up, mid, lo), np.where(up, hi, mid)
    return 0.5 * (lo + hi)


def test_speedmap_is_monotone_for_any_parameters_and_its_inverse_undoes_it():
    rng = np.random.default_rng(0)
    v = jnp.linspace(-1.0, 8.0, 3001)  # well beyond the knots: extrapolation too
    knots = jnp.asarray(sm.DEFAULT_KNOTS)
    th = rng.normal(-1.0, 2.5, size=(200, len(sm.DEFAULT_KNOTS) - 1))  # slopes from ~1e-4 to ~1e3
    y0 = rng.normal(3.0, 2.0, size=200)
    fs = jax.vmap(lambda a, t: sm.SpeedMap.from_params(knots, a, t))(jnp.asarray(y0), jnp.asarray(th))
    y = np.asarray(jax.vmap(lambda f: f(v))(fs))
    assert np.all(np.isfinite(y)) and np.all(np.diff(y, axis=1) >= 0.0)
    assert np.all(np.diff(np.asarray(fs.values), axis=1) > 0.0)
    # the exact inverse undoes the map (moderate slopes: float32 conditioning)
    th = rng.normal(-1.4, 0.7, size=(50, len(sm.DEFAULT_KNOTS) - 1))
    fs = jax.vmap(lambda a, t: sm.SpeedMap.from_params(knots, a, t))(jnp.asarray(y0[:50]), jnp.asarray(th))
    inner = jnp.linspace(2.0, 4.5, 101)
    back = jax.vmap(lambda f: f.inverse()(f(inner)))(fs)
    np.testing.assert_allclose(np.asarray(back), np.broadcast_to(np.asarray(inner), back.shape), atol=2e-3)
    y0, th = sm.SpeedMap.identity().params()  # params() inverts from_params
    g = sm.SpeedMap.from_params(jnp.asarray(sm.DEFAULT_KNOTS), y0, th)
    np.testing.assert_allclose(np.asarray(g.values), np.asarray(sm.DEFAULT_KNOTS), atol=1e-6)


def test_optax_fit_recovers_the_s_curve_inverse_within_0_05():
    c = np.round(np.arange(2.0, 4.5001, 0.1), 6)
    assert np.max(np.abs(s_curve(TARGETS) - TARGETS)) > 0.15  # without a map the speeds are off
    g = sm.fit_monotone(c, s_curve(c))
    assert np.max(np.abs(np.asarray(g(jnp.asarray(c))) - s_curve(c))) < 0.02
    f = sm.inverse_map(g)
    cmd = np.asarray(f(jnp.asarray(TARGETS)), np.float64)
    assert np.max(np.abs(s_curve(cmd) - TARGETS)) <= 0.05
    assert np.max(np.abs(cmd - s_curve_inverse(TARGETS))) <= 0.05
    assert np.all(np.diff(np.asarray(f.values)) > 0)


def test_calibration_loop_converges_on_a_stand_in_within_its_budget():
    calls = []

    def evaluate_speeds(v_cmd):
        calls.append(np.array(v_cmd))
        return s_curve(v_cmd)

    cal = sm.calibrate(evaluate_speeds, TARGETS, tol=0.05, max_evals=5)
    assert cal.converged and 2 <= len(cal.iterations) <= 5 and len(calls) == len(cal.iterations)
    assert cal.iterations[0].max_abs_error > 0.15  # the identity map is the first evaluation
    np.testing.assert_allclose(calls[0], TARGETS, atol=1e-6)
    best = cal.iterations[cal.best]
    assert best.max_abs_error <= 0.05
    cmd = np.asarray(cal.smap(jnp.asarray(TARGETS)), np.float64)  # the returned map is the measured one
    np.testing.assert_allclose(cmd, best.v_cmd, atol=1e-6)
    assert np.max(np.abs(s_curve(cmd) - TARGETS)) <= 0.05
    # a tighter tolerance keeps improving while the budget lasts
    tight = sm.calibrate(s_curve, TARGETS, tol=0.008, max_evals=6)
    assert tight.iterations[tight.best].max_abs_error < best.max_abs_error or tight.converged


def test_calibration_leaves_failed_runs_out_and_reports_an_unreachable_target():
    n = {"calls": 0}

    def flaky(v_cmd):  # the first evaluation loses its fastest run (a fall: NaN)
        a = s_curve(v_cmd)
        if n["calls"] == 0:
            a[-1] = np.nan
        n["calls"] += 1
        return a

    cal = sm.calibrate(flaky, TARGETS, max_evals=5)
    assert cal.converged and cal.iterations[0].max_abs_error == np.inf
    plateau = lambda c: np.minimum(s_curve(c), 3.5)  # 3.6 ... 3.9 m/s cannot be run at any command
    cal = sm.calibrate(plateau, TARGETS, max_evals=3)
    assert not cal.converged and len(cal.iterations) == 3
    assert cal.iterations[cal.best].max_abs_error == min(it.max_abs_error for it in cal.iterations)
    assert all(max(it.v_cmd) <= sm.CMD_RANGE[1] for it in cal.iterations)  # commands stay clipped


def test_save_load_round_trip_and_bad_files_name_themselves(tmp_path):
    f = sm.inverse_map(sm.fit_monotone(TARGETS, s_curve(TARGETS)))
    p = sm.save(tmp_path / "speedmap.json", f, meta={"note": "stand-in"})
    d = json.loads(p.read_text())
    assert d["kind"] == "speedmap" and d["meta"] == {"note": "stand-in"} and len(d["knots"]) == len(d["values"])
    g = sm.load(p)
    np.testing.assert_allclose(np.asarray(g.knots), np.asarray(f.knots), rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(g.values), np.asarray(f.values), rtol=0, atol=1e-6)
    v = jnp.linspace(1.5, 5.0, 50)
    np.testing.assert_allclose(np.asarray(g(v)), np.asarray(f(v)), atol=1e-5)
    d["values"] = d["values"][::-1]  # decreasing: not a monotone map
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    with pytest.raises(ValueError, match=r"bad\.json: values must increase strictly"):
        sm.load(bad)


# ---------------------------------------------------------------- w = K(f(v)) and the joint CMA-ES
N = 4


def space():
    return maps.WSpace.from_arrays([-1.0, 0.0, 0.1, -2.0], [1.0, 2.0, 10.0, 2.0], [False, False, True, False])


def base_policy():
    # unit position of entry 0 is 0.5 + 0.2 (v - 3): entry 0 encodes the commanded speed
    K = jnp.asarray([[0.5, 0.2], [0.4, 0.0], [0.5, 0.05], [0.5, -0.1]], jnp.float32)
    return maps.KPolicy(space=space(), K=K, v_ref=jnp.asarray(3.0, jnp.float32))


def test_kfmap_at_zero_is_the_base_policy_at_f_and_stays_monotone():
    f = sm.inverse_map(sm.fit_monotone(TARGETS, s_curve(TARGETS)))
    km = sm.KFMap(base=base_policy(), smap=f, dc=jnp.zeros(5))
    assert km.n_z == 2 * N + f.n
    v = jnp.asarray([2.4, 3.0, 3.9])
    w, dc = km.apply(jnp.zeros(km.n_z), v)
    want = jax.vmap(sm.MappedPolicy(policy=base_policy(), smap=f).w)(v)
    np.testing.assert_array_equal(np.asarray(w), np.asarray(want))
    rng = np.random.default_rng(1)
    for _ in range(50):
        g = km.speedmap(jnp.asarray(rng.normal(0, 1.0, km.n_z), jnp.float32))
        assert np.all(np.diff(np.asarray(g.values)) > 0)


from fakes import FakeMeasures, FakeScenario, columns, stand_in  # noqa: E402


def test_cma_es_refines_k_and_f_together_through_optim_search():
    """Stand-in rollout: the speed actually run is the S-curve of the command encoded in w[0]; Eq. (2a)
    scores c1 |v_avg - v_tgt|. The joint map lowers it well below the plain K policy's cost."""
    sp = space()

    def evaluate(w, dc):  # w (P, C, 1, N)
        u0 = (w[:, :, 0, 0] + 1.0) / 2.0
        c = 3.0 + (u0 - 0.5) / 0.2
        v = 3.1 + 0.3 * (c - 3.2) + 0.55 * jnp.tanh(2.2 * (c - 3.2))
        P, C = v.shape
        z = jnp.zeros((P, C))
        return FakeMeasures(fallen=z.astype(bool), x_fall=z + 30.0, t_ds=z, v_avg=v[..., None], cost_of_transport=z,
                            d_steady=z, t_reach=z[..., None], n_steps=jnp.full((P, C), 20, jnp.int32))

    v = jnp.asarray([[2.5], [3.0], [3.5], [3.9]], jnp.float32)
    sc = FakeScenario(v_tgt=v, seg_start=jnp.zeros_like(v), win_end=jnp.full_like(v, 10.0))
    km = sm.KFMap(base=base_policy(), smap=sm.SpeedMap.identity(), dc=jnp.zeros(5, jnp.float32))
    prob = Problem(pmap=maps.stack([km]), weight=jnp.ones(4, jnp.float32), kind="w").check(columns(sc))
    J0 = float(evaluate_point(prob, columns(sc), np.zeros((1, km.n_z), np.float32), evaluate=stand_in(evaluate))[0][0])
    search = Search(prob, columns(sc), population=16, sigma0=0.2, seed=0, algorithm="Sep_CMA_ES",
                    evaluate=stand_in(evaluate))
    st = search.run(search.init(), 0, 60)
    assert J0 > 30.0 and float(st.best_J[0]) < 0.5 * J0
    best = maps.unstack(prob.pmap, 0)
    f = best.speedmap(st.best_z[0])  # the refined map is still monotone, and K moved too
    assert np.all(np.diff(np.asarray(f.values)) > 0)
    assert not np.allclose(np.asarray(best.policy(st.best_z[0]).K), np.asarray(base_policy().K))
    assert sp.n == N


def test_steady_speed_accepts_only_steady_runs_or_with_running_also_unsteady_upright_ones():
    from fakes import FakeMeasures
    # rows (one seed each): steady at 2.5; upright, no double stance, non-steady (d_steady 5) at 3.0;
    # fallen at 3.5; non-steady AND walking (double stance) at 2.0; non-steady with too few steps at 2.2
    f32 = lambda x: jnp.asarray(x, jnp.float32)[:, None]
    m = FakeMeasures(fallen=jnp.asarray([False, False, True, False, False])[:, None],
                     x_fall=f32([25.0, 30.0, 8.0, 20.0, 3.0]), t_ds=f32([0.0, 0.0, 0.0, 0.3, 0.0]),
                     v_avg=jnp.asarray([[2.5], [3.0], [3.5], [2.0], [2.2]], jnp.float32)[:, None],
                     cost_of_transport=f32([4.0] * 5), d_steady=f32([0.2, 5.0, 0.2, 5.0, 5.0]),
                     t_reach=jnp.zeros((5, 1, 1), jnp.float32), n_steps=jnp.asarray([[30], [30], [30], [30], [3]], jnp.int32))
    np.testing.assert_allclose(sm.steady_speed(m), [2.5, np.nan, np.nan, np.nan, np.nan])
    np.testing.assert_allclose(sm.steady_speed(m, accept="running"), [2.5, 3.0, np.nan, np.nan, np.nan])
    with pytest.raises(ValueError, match="accept must be one of"):
        sm.steady_speed(m, accept="all")


def test_refining_a_refined_result_replaces_its_hold_schedules_instead_of_stacking_them():
    from experiments.configs import config
    from experiments.runs import policies
    cfg = config.load("K_search")
    once = policies.refine_config(cfg, (2.4, 3.0, 3.6), population=16, generations=4)
    twice = policies.refine_config(once, (2.2, 3.8), population=16, generations=4)
    labels = [s.label for s in twice.schedule]
    assert labels == ["acc", "dec", "hold2.20", "hold3.80"]
    assert [s.v_tgt for s in twice.schedule[2:]] == [(2.2, 2.2), (3.8, 3.8)]
    assert once.name == twice.name == "K_search_Kf"
