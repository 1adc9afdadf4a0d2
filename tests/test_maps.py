"""Parameter maps: normalised w, the K policy of Eq. (1) with its least-squares warm start, dc units."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from optim import maps

RTOL_F32 = 2e-6  # float32 round trips through log/exp
LO = np.array([-1.0, 0.0, 0.1, -10.0, 0.01])
HI = np.array([1.0, 2.0, 10.0, -1.0, 1.0])
LOG = np.array([False, False, True, True, True])  # entry 3: a log-scaled negative range
W0 = np.array([0.5, 1.0, 1.0, -2.0, 0.1], np.float32)


@pytest.fixture(autouse=True)
def _strict_ranks():
    with jax.numpy_rank_promotion("raise"):
        yield


@pytest.fixture
def ws():
    return maps.WSpace.from_arrays(LO, HI, LOG, names=["a", "b", "g", "neg", "h"])


def test_unit_position_is_linear_or_logarithmic_in_w(ws):
    u = np.asarray(ws.to_unit(jnp.asarray(W0)))
    want = [(0.5 + 1) / 2, 0.5, np.log(1.0 / 0.1) / np.log(100.0), np.log(2.0 / 10.0) / np.log(0.1),
            np.log(0.1 / 0.01) / np.log(100.0)]
    np.testing.assert_allclose(u, want, rtol=RTOL_F32)
    np.testing.assert_allclose(np.asarray(ws.from_unit(jnp.asarray(u))), W0, rtol=RTOL_F32)
    np.testing.assert_allclose(np.asarray(ws.from_unit(jnp.zeros(5))), LO, rtol=RTOL_F32)
    np.testing.assert_allclose(np.asarray(ws.from_unit(jnp.ones(5))), HI, rtol=RTOL_F32)


def test_w_map_is_the_initial_w_exactly_at_z_zero(ws):
    wm = maps.WMap.centred(ws, W0)
    assert np.array_equal(np.asarray(wm.w(jnp.zeros(5))), W0)


def test_w_map_moves_by_range_fraction_and_log_factor(ws):
    wm = maps.WMap.centred(ws, W0)
    w = np.asarray(wm.w(jnp.full(5, 0.1)))
    # linear: +0.1 of the range; log: times (hi/lo)^0.1, sign kept
    np.testing.assert_allclose(w, [0.5 + 0.2, 1.0 + 0.2, 1.0 * 100 ** 0.1, -2.0 * 0.1 ** 0.1, 0.1 * 100 ** 0.1],
                               rtol=1e-5)


def test_w_map_reflects_at_the_bounds_and_never_leaves_them(ws):
    wm = maps.WMap.centred(ws, W0)
    z = jnp.asarray(np.random.default_rng(0).normal(0.0, 3.0, (1000, 5)), jnp.float32)
    w = np.asarray(jax.vmap(wm.w)(z))
    assert np.all(w >= LO.astype(np.float32) * (1 + 1e-6) - 1e-6) and np.all(w <= HI.astype(np.float32) + 1e-6)
    # entry a: u0 = 0.75; z = 0.35 goes 0.1 past hi and comes back to u = 0.9 (w = 0.8)
    np.testing.assert_allclose(float(wm.w(jnp.asarray([0.35, 0, 0, 0, 0.0]))[0]), 0.8, rtol=1e-5)
    # mirror symmetry around the bound: z = 0.25 + d and 0.25 - d give the same w
    a = wm.w(jnp.asarray([0.25 + 0.07, 0, 0, 0, 0.0]))[0]
    b = wm.w(jnp.asarray([0.25 - 0.07, 0, 0, 0, 0.0]))[0]
    np.testing.assert_allclose(float(a), float(b), rtol=1e-5)


def test_z_of_inverts_the_w_map_inside_bounds(ws):
    wm = maps.WMap.centred(ws, W0)
    z = jnp.asarray([0.1, -0.2, 0.3, 0.05, -0.15], jnp.float32)
    np.testing.assert_allclose(np.asarray(wm.z_of(wm.w(z))), np.asarray(z), atol=1e-5)


def test_invalid_bounds_and_out_of_range_w_are_rejected(ws):
    with pytest.raises(ValueError, match="x: bounds must be finite with lo < hi"):
        maps.WSpace.from_arrays([1.0], [1.0], [False], names=["x"])
    with pytest.raises(ValueError, match="y: a log-scaled entry needs lo, hi nonzero and of one sign"):
        maps.WSpace.from_arrays([-1.0], [1.0], [True], names=["y"])
    with pytest.raises(ValueError, match=r"w\[1\] = 2.5 lies outside its bounds \[0.0, 2.0\]"):
        maps.WMap.centred(ws, [0.5, 2.5, 1.0, -2.0, 0.1])


def test_k_policy_is_eq1_linear_for_linear_entries(ws):
    K = jnp.asarray([[0.75, 0.1], [0.5, -0.2], [0.5, 0.0], [0.5, 0.0], [0.5, 0.0]], jnp.float32)
    pol = maps.KPolicy(space=ws, K=K, v_ref=jnp.asarray(3.0))
    for v in (2.4, 3.0, 3.5):
        w = np.asarray(pol.w(jnp.asarray(v)))
        np.testing.assert_allclose(w[0], -1 + 2 * (0.75 + 0.1 * (v - 3.0)), rtol=1e-5)
        np.testing.assert_allclose(w[1], 2 * (0.5 - 0.2 * (v - 3.0)), rtol=1e-5)
    Kw = np.asarray(pol.paper_K())  # w = K0 + K1 v exactly for the linear entries
    np.testing.assert_allclose(Kw[0], [-1 + 2 * (0.75 - 0.3), 0.2], rtol=1e-5)
    np.testing.assert_allclose(Kw[1], [2 * (0.5 + 0.6), -0.4], rtol=1e-5)


def test_k_policy_is_log_linear_for_log_entries_and_saturates_at_bounds(ws):
    K = jnp.asarray([[0.5, 2.0], [0.5, 0.0], [0.5, 0.1], [0.5, 0.0], [0.5, 0.0]], jnp.float32)
    pol = maps.KPolicy(space=ws, K=K, v_ref=jnp.asarray(3.0))
    g = lambda v: float(pol.w(jnp.asarray(v))[2])
    np.testing.assert_allclose(g(4.0) / g(3.0), 100 ** 0.1, rtol=1e-5)  # w = exp(a + b v)
    assert float(pol.w(jnp.asarray(4.0))[0]) == pytest.approx(1.0)  # u = 2.5 clipped to hi
    assert float(pol.w(jnp.asarray(2.0))[0]) == pytest.approx(-1.0)  # u = -1.5 clipped to lo


def test_k_through_runs_the_policy_at_the_wanted_commands_and_stays_linear(ws):
    K = jnp.asarray([[0.4, 0.1], [0.5, -0.05], [0.5, 0.08], [0.6, 0.0], [0.3, 0.02]], jnp.float32)
    pol = maps.KPolicy(space=ws, K=K, v_ref=jnp.asarray(3.15))
    new = maps.k_through(pol, (2.4, 3.9), (2.44, 4.164))  # the commands a speed map f asks for
    for v, cmd in ((2.4, 2.44), (3.9, 4.164), (3.0, 2.44 + (3.0 - 2.4) * (4.164 - 2.44) / 1.5)):
        np.testing.assert_allclose(np.asarray(new.w(jnp.asarray(v))), np.asarray(pol.w(jnp.asarray(cmd))), rtol=1e-5)
    assert new.K.shape == K.shape and float(new.v_ref) == pytest.approx(3.15)
    same = maps.k_through(pol, (2.4, 3.9), (2.4, 3.9))  # the identity leaves K as it is
    np.testing.assert_allclose(np.asarray(same.K), np.asarray(K), atol=1e-7)
    with pytest.raises(ValueError, match="leave"):
        maps.k_through(pol, (2.4, 3.9), (12.4, 13.9))  # entry 0 pushed past its upper bound at v_ref
    with pytest.raises(ValueError, match="two different speeds"):
        maps.k_through(pol, (3.0, 3.0), (3.0, 3.1))


def test_k_least_squares_recovers_a_linear_speed_trend(ws):
    vs = [2.4, 2.8, 3.2, 3.6, 3.9]
    a, b = np.array([0.3, 0.6, 0.4, 0.5, 0.2]), np.array([0.05, -0.1, 0.08, 0.0, 0.12])
    true = maps.KPolicy(space=ws, K=jnp.asarray(np.stack([a, b], -1), jnp.float32), v_ref=jnp.asarray(3.15))
    ws_per_v = [np.asarray(true.w(jnp.asarray(v))) for v in vs]
    fit = maps.k_from_w(ws, vs, ws_per_v, v_ref=3.15)
    np.testing.assert_allclose(np.asarray(fit.K), np.stack([a, b], -1), atol=2e-5)


def test_k_least_squares_of_noisy_results_is_the_ordinary_fit(ws):
    rng = np.random.default_rng(1)
    vs = np.array([2.4, 2.6, 3.0, 3.3, 3.9])
    U = np.clip(0.5 + 0.1 * (vs[:, None] - 3.0) + rng.normal(0, 0.02, (5, 5)), 0.01, 0.99)
    wlist = [np.asarray(ws.from_unit(jnp.asarray(u, jnp.float32))) for u in U]
    fit = np.asarray(maps.k_from_w(ws, vs, wlist, v_ref=3.0).K)
    u = np.stack([np.asarray(ws.to_unit(jnp.asarray(w)), np.float64) for w in wlist])  # (5 speeds, 5)
    for i in range(5):
        slope, icpt = np.polyfit(vs - 3.0, u[:, i], 1)  # independent reference: numpy's line fit
        np.testing.assert_allclose(fit[i], [icpt, slope], atol=1e-5)


def test_k_from_one_speed_is_constant_and_reproduces_w(ws):
    pol = maps.k_from_w(ws, [3.0], [W0], v_ref=3.0)
    assert np.all(np.asarray(pol.K)[:, 1] == 0.0)
    for v in (2.4, 3.9):
        np.testing.assert_allclose(np.asarray(pol.w(jnp.asarray(v))), W0, rtol=RTOL_F32)


def test_k_map_offsets_the_policy_and_gives_one_w_per_segment(ws):
    base = maps.k_from_w(ws, [3.0], [W0], v_ref=3.0)
    km = maps.KMap.around(base)
    assert km.n_z == 10
    z = jnp.zeros(10).at[1].set(0.1)  # slope of entry 0 (z[2i + 1] -> K[i, 1])
    w, dc = km.apply(z, jnp.asarray([2.4, 3.9]))
    assert w.shape == (2, 5) and np.all(np.asarray(dc) == 0.0)
    np.testing.assert_allclose(np.asarray(w[:, 0]), [0.5 + 2 * 0.1 * (-0.6), 0.5 + 2 * 0.1 * 0.9], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(w[:, 1:]), np.stack([W0[1:]] * 2), rtol=RTOL_F32)


def test_k_dict_round_trip_is_exact(ws):
    pol = maps.KPolicy(space=ws, K=jnp.asarray(np.random.default_rng(2).uniform(0, 1, (5, 2)), jnp.float32),
                       v_ref=jnp.asarray(3.15, jnp.float32))
    names = ["a", "b", "g", "neg", "h"]
    back = maps.k_from_dict(maps.k_to_dict(pol, names), ws, names)
    assert np.array_equal(np.asarray(back.K), np.asarray(pol.K)) and float(back.v_ref) == float(pol.v_ref)
    with pytest.raises(ValueError, match=r"missing \['h'\]"):
        maps.k_from_dict(maps.k_to_dict(pol, names[:4] + ["x"]), ws, names)


def test_dc_units_degrees_at_the_edge_radians_inside():
    si = maps.dc_from_io([-18.0, 8.0, 10.0, 3.0, 28.0])  # Table I, acceleration
    np.testing.assert_allclose(si, [-18.0, 8.0, 10.0, np.deg2rad(3.0), np.deg2rad(28.0)], rtol=1e-6)
    np.testing.assert_allclose(maps.dc_to_io(si), [-18.0, 8.0, 10.0, 3.0, 28.0], rtol=1e-6)


def test_dc_map_searches_only_selected_entries_in_scaled_units(ws):
    pol = maps.k_from_w(ws, [3.0], [W0], v_ref=3.0)
    dm = maps.DcMap.build(pol, ["C1", "C5"], dc0_si=maps.dc_from_io([0, 1.0, 0, 0, 0]))
    assert dm.n_z == 2
    w, dc = dm.apply(jnp.asarray([0.5, -2.0]), jnp.asarray([2.4, 3.9]))
    np.testing.assert_allclose(np.asarray(dc), [5.0, 1.0, 0.0, 0.0, np.deg2rad(-20.0)], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(w), np.stack([W0, W0]), rtol=RTOL_F32)
    d = maps.dc_to_dict(dc, ["C1", "C5"])
    assert d["dc"]["C5"] == pytest.approx(-20.0) and d["units"]["C5"] == "deg/(m/s)"
    np.testing.assert_allclose(maps.dc_from_dict(d), np.asarray(dc), rtol=1e-6)


def test_dc_index_rejects_unknown_or_repeated_strategies():
    with pytest.raises(ValueError, match="distinct names"):
        maps.dc_index(["C6"])
    with pytest.raises(ValueError, match="distinct names"):
        maps.dc_index(["C1", "C1"])
    assert maps.dc_index(["C5", "C2"]).tolist() == [4, 1]


def test_stacked_maps_vmap_over_searches(ws):
    stacked = maps.stack([maps.WMap.centred(ws, W0), maps.WMap.centred(ws, np.asarray(LO, np.float32))])
    w = jax.vmap(lambda m, z: m.w(z))(stacked, jnp.zeros((2, 5)))
    np.testing.assert_allclose(np.asarray(w), np.stack([W0, LO.astype(np.float32)]), rtol=RTOL_F32)
    assert np.array_equal(np.asarray(maps.unstack(stacked, 1).w0), LO.astype(np.float32))
