"""Each branch of paper Eq. (2) and Eq. (3) on constructed measures, and the branch selection."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from optim import costs
from optim.costs import C0, C1, Thresholds

RTOL = 1e-6  # float32 arithmetic on O(1e3) costs


@pytest.fixture(autouse=True)
def _strict_ranks():
    with jax.numpy_rank_promotion("raise"):
        yield


from fakes import FakeMeasures as M, FakeScenario as Sc  # noqa: E402


def meas(**kw) -> M:
    base = dict(fallen=False, x_fall=25.0, t_ds=0.0, v_avg=[3.02], cost_of_transport=3.5, d_steady=0.1,
                t_reach=[0.4], n_steps=20)
    base.update(kw)
    return M(fallen=jnp.asarray(base["fallen"]), x_fall=jnp.asarray(base["x_fall"], jnp.float32),
             t_ds=jnp.asarray(base["t_ds"], jnp.float32), v_avg=jnp.asarray(base["v_avg"], jnp.float32),
             cost_of_transport=jnp.asarray(base["cost_of_transport"], jnp.float32),
             d_steady=jnp.asarray(base["d_steady"], jnp.float32),
             t_reach=jnp.asarray(base["t_reach"], jnp.float32), n_steps=jnp.asarray(base["n_steps"], jnp.int32))


SC1 = Sc(v_tgt=jnp.asarray([3.0]), seg_start=jnp.asarray([0.0]), win_end=jnp.asarray([10.0]))
SC_ACC = Sc(v_tgt=jnp.asarray([2.4, 3.9]), seg_start=jnp.asarray([0.0, 12.0]), win_end=jnp.asarray([12.0, 30.0]))


def f(x) -> float:
    return float(np.asarray(x))


# ---------------------------------------------------------------- Eq. (2)
def test_steady_run_cost_is_c1_speed_error_plus_cost_of_transport():
    m = meas(v_avg=[3.02], cost_of_transport=3.5)
    assert int(costs.branch_w(m)) == costs.STEADY
    np.testing.assert_allclose(f(costs.J_w(m, SC1)), C1 * 0.02 + 3.5, rtol=RTOL)


def test_optional_stop_and_ground_force_terms_add_to_every_running_branch_only_when_weighted():
    # off (the paper's cost): the fields are not even read; on: C_E + weight x mean, in the steady branch
    m = meas(v_avg=[3.02], cost_of_transport=3.5)
    np.testing.assert_allclose(f(costs.J_w(m, SC1)), C1 * 0.02 + 3.5, rtol=RTOL)  # lim_mean, grf_exc_mean None
    m = m.replace(lim_mean=jnp.asarray(4.0, jnp.float32), grf_exc_mean=jnp.asarray(0.05, jnp.float32))
    th = Thresholds(limit_weight=0.1, grf_weight=20.0)
    np.testing.assert_allclose(f(costs.J_w(m, SC1, th)), C1 * 0.02 + 3.5 + 0.1 * 4.0 + 20.0 * 0.05, rtol=RTOL)
    np.testing.assert_allclose(f(costs.J_w(m, SC1, Thresholds(grf_weight=20.0))), C1 * 0.02 + 3.5 + 1.0, rtol=RTOL)
    # a fall stays a fall: the terms live in Eq. (2a)
    fallen = m.replace(fallen=jnp.asarray(True))
    np.testing.assert_allclose(f(costs.J_w(fallen, SC1, th)), 3 * C0 - 25.0, rtol=RTOL)
    # Eq. (3a) and (3b) carry them too: a speed change that reaches its target after 0.4 s, or misses a window
    acc = meas(v_avg=[2.41, 3.88], t_reach=[0.0, 12.4]).replace(
        lim_mean=jnp.asarray(4.0, jnp.float32), grf_exc_mean=jnp.asarray(0.05, jnp.float32))
    np.testing.assert_allclose(f(costs.J_change(acc, SC_ACC, th)), -C0 + 0.4 + 1.4, rtol=RTOL)
    slow = acc.replace(v_avg=jnp.asarray([2.41, 3.8], jnp.float32))
    np.testing.assert_allclose(f(costs.J_change(slow, SC_ACC, th)), 0.01 + 0.1 + 1.4, rtol=1e-5)


def test_double_stance_cost_is_c0_plus_c1_tds_plus_speed_error():
    m = meas(t_ds=0.12, v_avg=[2.7])
    assert int(costs.branch_w(m)) == costs.DOUBLE
    np.testing.assert_allclose(f(costs.J_w(m, SC1)), C0 + C1 * 0.12 + 0.3, rtol=RTOL)


def test_non_steady_cost_is_2c0_plus_d_steady():
    m = meas(d_steady=7.5, t_ds=0.2)  # non-steady wins over double stance
    assert int(costs.branch_w(m)) == costs.NONSTEADY
    np.testing.assert_allclose(f(costs.J_w(m, SC1)), 2 * C0 + 7.5, rtol=RTOL)


def test_too_few_steps_is_non_steady_even_with_small_d_steady():
    m = meas(n_steps=3, d_steady=0.0)
    assert int(costs.branch_w(m, Thresholds(min_steps=6))) == costs.NONSTEADY
    np.testing.assert_allclose(f(costs.J_w(m, SC1, Thresholds(min_steps=6))), 2 * C0, rtol=RTOL)
    assert int(costs.branch_w(m, Thresholds(min_steps=3))) == costs.STEADY


def test_fall_cost_is_3c0_minus_distance_and_overrides_every_other_branch():
    m = meas(fallen=True, x_fall=4.25, d_steady=100.0, t_ds=1.0)
    assert int(costs.branch_w(m)) == costs.FALL
    np.testing.assert_allclose(f(costs.J_w(m, SC1)), 3 * C0 - 4.25, rtol=RTOL)


def test_d_steady_threshold_separates_steady_from_non_steady():
    th = Thresholds(d_steady_max=0.5)
    assert int(costs.branch_w(meas(d_steady=0.5), th)) == costs.STEADY  # "above" is strict
    assert int(costs.branch_w(meas(d_steady=0.5001), th)) == costs.NONSTEADY


def test_double_stance_threshold_t_ds_max():
    assert int(costs.branch_w(meas(t_ds=0.01), Thresholds(t_ds_max=0.0))) == costs.DOUBLE
    assert int(costs.branch_w(meas(t_ds=0.01), Thresholds(t_ds_max=0.02))) == costs.STEADY


@pytest.mark.parametrize("field", ["x_fall", "t_ds", "v_avg", "cost_of_transport", "d_steady"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_measure_is_a_fall_at_zero_distance(field, bad):
    val = [bad] if field == "v_avg" else bad
    m = meas(**{field: val})
    assert int(costs.branch_w(m)) == costs.FALL
    assert f(costs.J_w(m, SC1)) == costs.PENALTY == 3 * C0
    assert int(costs.branch_change(m, SC1)) == costs.FALL
    assert f(costs.J_change(m, SC1)) == 3 * C0


def test_branches_are_strictly_ordered_even_for_extreme_inputs():
    # the largest steady < the smallest double stance < ... (paper: Eq. (2a) < (2b) < (2c) < (2d))
    worst_steady = f(costs.J_w(meas(v_avg=[9.9], cost_of_transport=1e6), SC1))
    best_ds = f(costs.J_w(meas(t_ds=1e-6, v_avg=[3.0]), SC1))
    worst_ds = f(costs.J_w(meas(t_ds=50.0, v_avg=[9.9]), SC1))
    best_ns = f(costs.J_w(meas(d_steady=0.51), SC1))
    worst_ns = f(costs.J_w(meas(d_steady=1e6), SC1))
    best_fall = f(costs.J_w(meas(fallen=True, x_fall=1e6), SC1))
    assert worst_steady < best_ds <= worst_ds < best_ns <= worst_ns < best_fall
    assert worst_steady == pytest.approx(costs.SPAN) and best_fall == pytest.approx(3 * C0 - costs.SPAN)


def test_negative_fall_distance_costs_no_more_than_3c0():
    assert f(costs.J_w(meas(fallen=True, x_fall=-0.7), SC1)) == 3 * C0


# ---------------------------------------------------------------- Eq. (3)
def test_speed_change_success_cost_is_minus_c0_plus_time_to_reach_second_target():
    m = meas(v_avg=[2.42, 3.87], t_reach=[0.0, 12.0 + 6.5])  # t_reach is absolute time
    assert int(costs.branch_change(m, SC_ACC)) == costs.SUCCESS
    np.testing.assert_allclose(f(costs.J_acc(m, SC_ACC)), -C0 + 6.5, rtol=RTOL)


def test_speed_change_needs_both_windows_within_005():
    m = meas(v_avg=[2.42, 3.84], t_reach=[0.0, 20.0])  # window 2 misses 3.9 by 0.06
    assert int(costs.branch_change(m, SC_ACC)) == costs.STEADY
    np.testing.assert_allclose(f(costs.J_acc(m, SC_ACC)), 0.02 + 0.06, rtol=1e-5)  # Eq. (3b)
    m1 = meas(v_avg=[2.46, 3.9], t_reach=[0.0, 20.0])  # window 1 off by 0.06
    assert int(costs.branch_change(m1, SC_ACC)) == costs.STEADY


def test_wrong_way_constraint_turns_a_first_the_wrong_way_success_into_eq3b_plus_c1_excess():
    # paper §III-C: a change that first goes the wrong way by 0.25 m/s, then hits both windows
    hit = dict(v_avg=[2.42, 3.87], t_reach=[0.0, 18.5])
    m = meas(**hit).replace(v_wrong=jnp.asarray([0.0, 0.25], jnp.float32))
    assert int(costs.branch_change(m, SC_ACC)) == costs.SUCCESS  # the paper's Eq. (3): no constraint
    th = Thresholds(v_wrong_max=0.1)
    assert th.constrained and not Thresholds().constrained
    assert int(costs.branch_change(m, SC_ACC, th)) == costs.STEADY
    np.testing.assert_allclose(f(costs.J_change(m, SC_ACC, th)), 0.02 + 0.03 + C1 * 0.15, rtol=1e-5)
    ok = meas(**hit).replace(v_wrong=jnp.asarray([0.0, 0.1], jnp.float32))  # at the limit: allowed
    assert int(costs.branch_change(ok, SC_ACC, th)) == costs.SUCCESS
    np.testing.assert_allclose(f(costs.J_change(ok, SC_ACC, th)), -C0 + 6.5, rtol=RTOL)


def test_non_finite_wrong_way_excursion_is_never_a_success_and_keeps_the_cost_finite():
    m = meas(v_avg=[2.42, 3.87], t_reach=[0.0, 18.5]).replace(v_wrong=jnp.asarray([0.0, np.nan], jnp.float32))
    th = Thresholds(v_wrong_max=0.1)
    assert int(costs.branch_change(m, SC_ACC, th)) == costs.STEADY
    assert np.isfinite(f(costs.J_change(m, SC_ACC, th)))


def test_wrong_way_excess_is_summed_over_segments_and_zero_within_the_limit():
    e = costs.wrong_way_excess(jnp.asarray([0.0, 0.3, 0.05, 0.2]), 0.1)
    np.testing.assert_allclose(f(e), 0.2 + 0.1, rtol=1e-6)
    assert f(costs.wrong_way_excess(jnp.asarray([0.0, 0.1]), 0.1)) == 0.0


def test_never_reached_target_counts_the_whole_segment():
    m = meas(v_avg=[2.42, 3.88], t_reach=[0.0, np.inf])
    np.testing.assert_allclose(f(costs.J_change(m, SC_ACC)), -C0 + (30.0 - 12.0), rtol=RTOL)
    assert int(costs.branch_change(m, SC_ACC)) == costs.SUCCESS  # an inf t_reach is not a "non-finite" fall


def test_eq3c_is_eq2b_to_2d_summed_over_both_windows():
    ds = meas(t_ds=0.05, v_avg=[2.5, 3.5])
    np.testing.assert_allclose(f(costs.J_dec(ds, SC_ACC)), C0 + C1 * 0.05 + 0.1 + 0.4, rtol=RTOL)
    ns = meas(d_steady=3.0, v_avg=[2.5, 3.5])
    np.testing.assert_allclose(f(costs.J_dec(ns, SC_ACC)), 2 * C0 + 3.0, rtol=RTOL)
    fl = meas(fallen=True, x_fall=31.0, v_avg=[2.5, 0.0])
    np.testing.assert_allclose(f(costs.J_dec(fl, SC_ACC)), 3 * C0 - 31.0, rtol=RTOL)


def test_eq3_branches_are_ordered_success_below_steady_below_upper_branches():
    success = f(costs.J_change(meas(v_avg=[2.4, 3.9], t_reach=[0.0, 29.9]), SC_ACC))
    steady = f(costs.J_change(meas(v_avg=[2.4, 3.0], t_reach=[0.0, np.inf]), SC_ACC))
    ds = f(costs.J_change(meas(v_avg=[2.4, 3.9], t_ds=1e-4), SC_ACC))
    assert success < 0.0 < steady < C0 <= ds


def test_per_window_t_ds_and_d_steady_are_summed_and_max_selected():
    m = meas(t_ds=[0.0, 0.03], d_steady=[0.1, 0.2], v_avg=[2.4, 3.9], t_reach=[0.0, 13.0])
    assert int(costs.branch_change(m, SC_ACC)) == costs.DOUBLE
    np.testing.assert_allclose(f(costs.J_change(m, SC_ACC)), C0 + C1 * 0.03, rtol=RTOL)


def test_costs_vmap_and_jit_over_a_batch_of_members():
    ms = jax.tree.map(lambda *x: jnp.stack(x), meas(), meas(fallen=True, x_fall=3.0), meas(d_steady=2.0))
    J = jax.jit(jax.vmap(lambda m: costs.J_w(m, SC1)))(ms)
    np.testing.assert_allclose(np.asarray(J), [C1 * 0.02 + 3.5, 3 * C0 - 3.0, 2 * C0 + 2.0], rtol=RTOL)


def test_cost_and_branch_rejects_unknown_kind():
    with pytest.raises(ValueError, match="'w' or 'change'"):
        costs.cost_and_branch("acc", meas(), SC1)
