"""Umberger 2003 and Wang 2012 muscle energy against an independent float64 NumPy rendering of facts §6."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from neuromech import metabolics as met
from neuromech.body import DEFAULT

# float32 evaluation against float64 references: ~1e-7 relative rounding per op, a dozen ops.
RTOL = 1e-5
ATOL = 1e-4  # W; the totals are O(1-1000) W

TAB = DEFAULT.mtu
W_FL, C_FL = 0.56, 0.05  # facts §2.2 force-length width and residual
K_FV = 5.0  # facts §2.2


@pytest.fixture(autouse=True)
def strict_rank():
    with jax.numpy_rank_promotion("raise"):
        yield


# ---- independent float64 NumPy rendering of facts §6 (written from the sheet, not from the module) ----
def mass_np() -> np.ndarray:
    return 1059.7 * np.asarray(TAB.l_opt, np.float64) * np.asarray(TAB.f_max, np.float64) / 0.25e6


def umberger_np(u, a, l, v, fce, *, S=1.5, neg_work=True):
    ft = 100.0 * np.asarray(TAB.ft_frac, np.float64)
    vmax = np.asarray(TAB.v_max, np.float64)
    lopt = np.asarray(TAB.l_opt, np.float64)
    m = mass_np()
    A = np.where(u > a, u, (u + a) / 2.0)
    fiso = np.exp(np.log(C_FL) * np.abs((l - 1.0) / W_FL) ** 3)
    h_am = 1.28 * ft + 25.0
    am = np.where(l <= 1.0, h_am * A**0.6 * S, (0.4 * h_am + 0.6 * h_am * fiso) * A**0.6 * S)
    v_st = vmax / 2.5
    v_sat = np.clip(v, -v_st, v_st)
    short = (-(153.0 / vmax) * v * (ft / 100.0) - (100.0 / v_st) * v_sat * (1.0 - ft / 100.0)) * A**2 * S
    lengthen = 4.0 * (100.0 / v_st) * v * A * S
    sl = np.where(v <= 0.0, short, lengthen)
    sl = np.where(l > 1.0, sl * fiso, sl)
    w = -fce * (v * lopt) / m
    if not neg_work:
        w = np.maximum(w, 0.0)
    return (am + sl + w) * m


def wang_np(u, a, l, v_ms, fce, fmtu):
    lam = 1.0 - np.asarray(TAB.ft_frac, np.float64)
    m = mass_np()
    g = np.where(l <= 0.5, 0.5, np.where(l <= 1.0, l, np.where(l <= 1.5, -2.0 * l + 3.0, 0.0)))
    e = m * (40 * lam * np.sin(np.pi * u / 2) + 133 * (1 - lam) * (1 - np.cos(np.pi * u / 2)))
    e += m * g * (74 * lam * np.sin(np.pi * a / 2) + 111 * (1 - lam) * (1 - np.cos(np.pi * a / 2)))
    e += 0.25 * fmtu * np.maximum(-v_ms, 0.0) + fce * np.maximum(-v_ms, 0.0)
    return e


def full(x):
    return np.full((2, 9), x, np.float64)


def j(x):
    return jnp.asarray(x, jnp.float32)


def umb(u, a, l, v, fce, **kw):
    return np.asarray(met.umberger2003(TAB, j(u), j(a), j(l), j(v), j(fce), **kw), np.float64)


# ---------------------------------------------------------------------------------------------
def test_minimal_activation_at_rest_gives_hand_computed_maintenance_heat():
    # u = a = 0.01 (the stimulation floor), l = l_opt, v = 0: only activation-maintenance heat.
    fce = 0.01 * full(1.0) * np.asarray(TAB.f_max)  # A f_L f_V F_max with f_L = f_V = 1
    p = umb(full(0.01), full(0.01), full(1.0), full(0.0), fce)
    # HFL by hand: FT 45 % -> h_AM = 1.28*45 + 25 = 82.6 W/kg; A^0.6 = 0.01^0.6 = 10^-1.2;
    # S = 1.5; mass = 1059.7 * 0.11 * 2000 / 0.25e6 = 0.932536 kg.
    hfl = 82.6 * 10 ** -1.2 * 1.5 * 0.932536
    assert hfl == pytest.approx(7.29016, rel=1e-5)
    np.testing.assert_allclose(p[:, 0], hfl, rtol=RTOL)
    # SOL by hand: FT 25 % -> 57 W/kg; mass = 1059.7 * 0.04 * 4000 / 0.25e6 = 0.678208 kg.
    np.testing.assert_allclose(p[:, 7], 57.0 * 10 ** -1.2 * 1.5 * 0.678208, rtol=RTOL)
    np.testing.assert_allclose(p, umberger_np(full(0.01), full(0.01), full(1.0), full(0.0), fce), rtol=RTOL)
    # whole body, both legs: sum of h_AM * m over the 9 muscles, x 2 legs x 10^-1.2 x 1.5
    h = 1.28 * 100 * np.asarray(TAB.ft_frac) + 25.0
    np.testing.assert_allclose(p.sum(), 2 * np.sum(h * mass_np()) * 10 ** -1.2 * 1.5, rtol=RTOL)


def test_isometric_contraction_gives_only_activation_maintenance_heat():
    u = a = full(0.6)
    fmax = np.broadcast_to(np.asarray(TAB.f_max, np.float64), (2, 9))
    p = umb(u, a, full(1.0), full(0.0), 0.6 * fmax)
    ft = 100 * np.asarray(TAB.ft_frac)
    am_only = (1.28 * ft + 25.0) * 0.6**0.6 * 1.5 * mass_np()  # A = (u + a)/2 = 0.6
    np.testing.assert_allclose(p, np.broadcast_to(am_only, (2, 9)), rtol=RTOL)
    # no work at v = 0: the force does not matter
    np.testing.assert_allclose(umb(u, a, full(1.0), full(0.0), 0.0 * fmax), p, rtol=RTOL)


def test_excitation_above_activation_uses_excitation_and_below_uses_the_mean():
    p_up = umb(full(0.8), full(0.2), full(1.0), full(0.0), full(0.0))
    p_dn = umb(full(0.2), full(0.8), full(1.0), full(0.0), full(0.0))
    h = (1.28 * 100 * np.asarray(TAB.ft_frac) + 25.0) * 1.5 * mass_np()
    np.testing.assert_allclose(p_up[0], h * 0.8**0.6, rtol=RTOL)  # A = u
    np.testing.assert_allclose(p_dn[0], h * 0.5**0.6, rtol=RTOL)  # A = (u + a)/2


def test_shortening_contraction_does_positive_work_and_matches_reference():
    u = a = full(0.8)
    v = full(-2.0)  # l_opt/s, shortening
    vmax = np.asarray(TAB.v_max, np.float64)
    vr = 2.0 / vmax  # normalised shortening speed
    f_v = (1.0 - vr) / (1.0 + K_FV * vr)  # Geyer 2010 concentric force-velocity
    fce = 0.8 * f_v * np.asarray(TAB.f_max) * np.ones((2, 1))
    p = umb(u, a, full(1.0), v, fce)
    p0 = umb(u, a, full(1.0), v, np.zeros((2, 9)))
    work = p - p0
    expected_work = fce * 2.0 * np.asarray(TAB.l_opt)  # F_CE |v_CE|, W
    assert np.all(work > 0)
    np.testing.assert_allclose(work, expected_work, rtol=1e-4, atol=ATOL)
    np.testing.assert_allclose(p, umberger_np(u, a, full(1.0), v, fce), rtol=RTOL)
    # the shortening heat is positive too: total above the isometric value
    assert np.all(p0 > umb(u, a, full(1.0), full(0.0), np.zeros((2, 9))))


def test_lengthening_counts_negative_work_in_2003_form_only():
    u = a = full(0.5)
    v = full(1.0)  # lengthening
    fce = 800.0 * np.ones((2, 9))
    with_neg = umb(u, a, full(1.0), v, fce)
    without = umb(u, a, full(1.0), v, fce, negative_work=False)
    np.testing.assert_allclose(with_neg - without, -fce * 1.0 * np.asarray(TAB.l_opt), rtol=1e-4, atol=ATOL)
    np.testing.assert_allclose(with_neg, umberger_np(u, a, full(1.0), v, fce), rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(without, umberger_np(u, a, full(1.0), v, fce, neg_work=False), rtol=RTOL, atol=ATOL)


def test_umberger_matches_reference_on_random_states_covering_all_branches():
    rng = np.random.default_rng(0)
    n = 64
    u = rng.uniform(0.01, 1.0, (n, 2, 9))
    a = rng.uniform(0.01, 1.0, (n, 2, 9))
    l = rng.uniform(0.5, 1.6, (n, 2, 9))  # both sides of l_opt
    v = rng.uniform(-10.0, 6.0, (n, 2, 9))  # beyond the ST saturation (4.8 l_opt/s) and lengthening
    fce = rng.uniform(0.0, 3000.0, (n, 2, 9))
    got = jax.jit(jax.vmap(lambda *x: met.umberger2003(TAB, *x)))(j(u), j(a), j(l), j(v), j(fce))
    want = umberger_np(u, a, l, v, fce)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-4, atol=1e-2)
    assert np.any(l > 1) and np.any(v < -4.8) and np.any(v > 0) and np.any(u > a) and np.any(u < a)


def test_heat_above_optimal_length_is_scaled_by_isometric_force():
    l = full(1.3)
    f_iso = math.exp(math.log(C_FL) * (0.3 / W_FL) ** 3)
    p = umb(full(0.5), full(0.5), l, full(0.0), full(0.0))
    h = (1.28 * 100 * np.asarray(TAB.ft_frac) + 25.0) * 0.5**0.6 * 1.5 * mass_np()
    np.testing.assert_allclose(p[1], h * (0.4 + 0.6 * f_iso), rtol=RTOL)


def test_heat_floor_keeps_rest_heat_at_one_watt_per_kilogram():
    p = umb(full(0.0), full(0.0), full(1.0), full(0.0), full(0.0), heat_floor=True)
    np.testing.assert_allclose(p, np.broadcast_to(1.0 * mass_np(), (2, 9)), rtol=RTOL)


def test_wang2012_is_zero_at_zero_excitation_and_matches_reference():
    z = full(0.0)
    np.testing.assert_allclose(np.asarray(met.wang2012(TAB, j(z), j(z), j(full(1.0)), j(z), j(z), j(z))), 0.0,
                               atol=1e-6)
    rng = np.random.default_rng(1)
    u, a = rng.uniform(0, 1, (2, 2, 9))
    l = rng.uniform(0.3, 1.7, (2, 9))
    v = rng.uniform(-1.0, 0.5, (2, 9))  # m/s
    fce, fmtu = rng.uniform(0, 3000, (2, 2, 9))
    got = np.asarray(met.wang2012(TAB, j(u), j(a), j(l), j(v), j(fce), j(fmtu)))
    np.testing.assert_allclose(got, wang_np(u, a, l, v, fce, fmtu), rtol=1e-5, atol=1e-3)


def test_wang2012_isometric_has_no_shortening_heat_or_work():
    u = a = full(0.5)
    p1 = np.asarray(met.wang2012(TAB, j(u), j(a), j(full(1.0)), j(full(0.0)), j(full(1000.0)), j(full(1000.0))))
    lam = 1.0 - np.asarray(TAB.ft_frac)
    s, c = math.sin(math.pi / 4), 1 - math.cos(math.pi / 4)
    expect = mass_np() * (40 * lam * s + 133 * (1 - lam) * c + 1.0 * (74 * lam * s + 111 * (1 - lam) * c))
    np.testing.assert_allclose(p1, np.broadcast_to(expect, (2, 9)), rtol=RTOL)


def test_basal_is_1p2_watt_per_kilogram_and_added_only_when_asked():
    assert float(met.basal(80.0)) == pytest.approx(96.0)
    assert DEFAULT.seg.mass == pytest.approx(80.0)
    p = jnp.ones((2, 9), jnp.float32)
    assert float(met.total_power(p, add_basal=False)) == pytest.approx(18.0)
    assert float(met.total_power(p, add_basal=True)) == pytest.approx(18.0 + 96.0, rel=1e-6)
    assert float(met.total_power(p, add_basal=True, rate=met.BASAL_WANG)) == pytest.approx(18.0 + 1.51 * 80.0,
                                                                                           rel=1e-6)


def test_one_leg_inputs_work_under_strict_rank_promotion():
    p2 = umb(full(0.3), full(0.2), full(0.9), full(-1.0), full(100.0))
    p1 = np.asarray(met.umberger2003(TAB, j(np.full(9, 0.3)), j(np.full(9, 0.2)), j(np.full(9, 0.9)),
                                     j(np.full(9, -1.0)), j(np.full(9, 100.0))))
    np.testing.assert_allclose(p1, p2[0], rtol=RTOL)


def test_power_dispatches_on_a_muscle_out_like_struct_and_rejects_unknown_models():
    from types import SimpleNamespace
    rng = np.random.default_rng(2)
    l, fce, fmtu = rng.uniform(0.8, 1.2, (2, 9)), rng.uniform(0, 1000, (2, 9)), rng.uniform(0, 1000, (2, 9))
    vn = rng.uniform(-3, 3, (2, 9))
    mo = SimpleNamespace(l_ce_norm=j(l), v_ce_norm=j(vn), v_ce=j(vn * np.asarray(TAB.l_opt)), f_ce=j(fce), f_mtu=j(fmtu))
    u, a = j(full(0.4)), j(full(0.3))
    np.testing.assert_allclose(np.asarray(met.power(TAB, u, a, mo)), umberger_np(full(0.4), full(0.3), l, vn, fce),
                               rtol=RTOL, atol=1e-3)
    np.testing.assert_allclose(np.asarray(met.power(TAB, u, a, mo, "wang2012")),
                               wang_np(full(0.4), full(0.3), l, vn * np.asarray(TAB.l_opt), fce, fmtu),
                               rtol=RTOL, atol=1e-3)
    with pytest.raises(ValueError, match="model must be one of"):
        met.power(TAB, u, a, mo, "bhargava2004")
