"""The JAX MTU against an independent float64 NumPy rendering of facts §2.3–2.5."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from neuromech import muscles
from neuromech.body import DEFAULT, DEG

RTOL_X64 = 1e-10  # float64: only summation order differs
T = DEFAULT.mtu
S = DEFAULT.mus


# ---------------------------------------------------------------- reference (NumPy, float64)
def ref_geometry(phi):
    """phi (3,) inner angles -> l_mtu (9,), moment arms (9, 3)."""
    l = (T.l_opt + T.l_slack).copy()
    r = np.zeros((9, 3))
    for m in range(9):
        for j in range(3):
            a = T.a[m, j]
            if a == 0:
                continue
            rho, rmax, ref = T.rho[m, j], T.r_max[m, j], T.phi_ref_deg[m, j] * DEG
            if T.r_min[m, j] > 0:
                pmax, pmin = T.phi_max_deg[m, j] * DEG, T.phi_min_deg[m, j] * DEG
                s = math.acos(T.r_min[m, j] / rmax) / (pmin - pmax)
                r[m, j] = rmax * math.cos(s * (phi[j] - pmax))
                l[m] += -a * rho * (rmax / s) * (math.sin(s * (phi[j] - pmax)) - math.sin(s * (ref - pmax)))
            else:
                r[m, j] = rmax
                l[m] += -a * rho * rmax * (phi[j] - ref)
    return l, r


def ref_velocity(l_ce, l_mtu, act):
    """CE velocity (m/s) by the force balance with velocity-scaled PE and the inverse f-v law."""
    w, c, N, K, eps = S.w, S.c, S.N, S.K, S.eps_ref
    ln = l_ce / T.l_opt
    lse = (l_mtu - l_ce) / T.l_slack
    fse = np.where(lse > 1, ((lse - 1) / eps) ** 2, 0.0)
    fpe = np.where(ln > 1, ((ln - 1) / w) ** 2, 0.0)
    fbe = np.where(ln < 1 - w, ((ln - (1 - w)) / (w / 2)) ** 2, 0.0)
    fl = np.exp(math.log(c) * np.abs((ln - 1) / w) ** 3)
    fv = (fse + fbe) / np.maximum(act * fl + fpe, 1e-6)
    v = np.where(fv <= 1, (fv - 1) / (1 + K * fv),
                 np.where(fv <= N, (fv - 1) / ((N - 1) + 7.56 * K * (N - fv)), 1 + 0.01 * (fv - N)))
    return v * T.v_max * T.l_opt, fse * T.f_max


def _mc64():
    return muscles.MtuConsts.from_body(DEFAULT, jnp.float64)


def test_mtu_length_and_moment_arms_match_numpy_reference_on_random_angles():
    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        mc = _mc64()
        for _ in range(20):
            phi = np.stack([rng.uniform([140, 60, 70], [230, 180, 130]) * DEG for _ in range(2)])
            l = np.asarray(muscles.mtu_length(mc, jnp.asarray(phi)))
            f = rng.uniform(0, 3000, size=(2, 9))
            tau = np.asarray(muscles.joint_torques(mc, jnp.asarray(phi), jnp.asarray(f)))
            for leg in range(2):
                l_ref, r_ref = ref_geometry(phi[leg])
                np.testing.assert_allclose(l[leg], l_ref, rtol=RTOL_X64)
                np.testing.assert_allclose(tau[leg], (T.a * r_ref * f[leg][:, None]).sum(0), rtol=RTOL_X64, atol=1e-9)


def test_ce_velocity_matches_numpy_reference_on_random_states():
    rng = np.random.default_rng(2)
    with jax.enable_x64(True):
        mc = _mc64()
        for _ in range(50):
            l_ce = rng.uniform(0.3, 1.6, size=(2, 9)) * T.l_opt
            l_mtu = l_ce + rng.uniform(0.97, 1.06, size=(2, 9)) * T.l_slack
            act = rng.uniform(0.01, 1.0, size=(2, 9))
            v, fse, _, _ = muscles._velocity(mc, jnp.asarray(l_ce), jnp.asarray(l_mtu), jnp.asarray(act))
            v_ref, f_ref = ref_velocity(l_ce, l_mtu, act)
            np.testing.assert_allclose(np.asarray(v), v_ref, rtol=RTOL_X64, atol=1e-12)
            np.testing.assert_allclose(np.asarray(fse) * T.f_max, f_ref, rtol=RTOL_X64, atol=1e-9)


def test_isometric_at_optimal_length_gives_fmax_times_activation():
    with jax.enable_x64(True):
        mc = _mc64()
        act = jnp.full((2, 9), 0.37)
        l_ce = jnp.asarray(np.broadcast_to(T.l_opt, (2, 9)))
        # tendon stretched so that F_SE = 0.37 F_max: l_se = l_slack (1 + eps sqrt(0.37))
        l_mtu = l_ce + jnp.asarray(T.l_slack * (1 + S.eps_ref * math.sqrt(0.37)))
        v, fse, fl, fv = muscles._velocity(mc, l_ce, l_mtu, act)
        np.testing.assert_allclose(np.asarray(v), 0.0, atol=1e-12)  # no motion: f_V = 1
        np.testing.assert_allclose(np.asarray(fse * mc.f_max), 0.37 * np.broadcast_to(T.f_max, (2, 9)), rtol=1e-12)
        np.testing.assert_allclose(np.asarray(fl), 1.0)


def test_inverse_force_velocity_inverts_the_forward_law():
    mc = muscles.MtuConsts.from_body(DEFAULT, jnp.float32)
    v = np.linspace(-0.99, 0.99, 41)
    fwd = np.where(v < 0, (1 + v) / (1 - S.K * v), S.N + (S.N - 1) * (v - 1) / (7.56 * S.K * v + 1))
    np.testing.assert_allclose(np.asarray(muscles.inverse_fv(mc, jnp.asarray(fwd))), v, atol=1e-5)


def test_activation_follows_first_order_lag_with_10ms_time_constant():
    mc = muscles.MtuConsts.from_body(DEFAULT, jnp.float32)
    a = jnp.full((2, 9), 0.01)
    for _ in range(20):  # 20 * 0.5 ms = one time constant
        a = muscles.activate(mc, a, jnp.ones((2, 9)), 5e-4)
    np.testing.assert_allclose(np.asarray(a), 1 - 0.99 * math.exp(-1), rtol=1e-5)


def test_equilibrium_l_ce_balances_tendon_and_fibre():
    with jax.enable_x64(True):
        mc = _mc64()
        phi = jnp.asarray(np.array([[170, 160, 95], [190, 120, 105]]) * DEG)
        l_mtu = muscles.mtu_length(mc, phi)
        act = jnp.full((2, 9), 0.3)
        l_ce = muscles.equilibrium_l_ce(mc, l_mtu, act)
        v, _, _, _ = muscles._velocity(mc, l_ce, l_mtu, act)
        np.testing.assert_allclose(np.asarray(v), 0.0, atol=1e-7)


def test_implicit_ce_step_tracks_the_stiff_dynamics_where_explicit_euler_chatters():
    """Short tendons (HFL, BFSH: l_slack 0.10 m) at minimal activation with a short CE have a CE time
    constant of ~0.1 ms, below dt = 0.5 ms. Against a reference integrated at dt = 1 us, the
    linearly implicit step stays within 1e-4 l_opt; explicit Euler at 0.5 ms falls into a limit
    cycle and misses by more than 2e-3 l_opt."""
    with jax.enable_x64(True):
        mc = _mc64()
        l0 = jnp.asarray(np.broadcast_to(T.l_opt * 0.6, (2, 9)))
        l_mtu = l0 + jnp.asarray(np.broadcast_to(T.l_slack * 1.0005, (2, 9)))
        start = muscles.MuscleState(l_ce=l0, act=jnp.full((2, 9), 0.01))
        stim = jnp.full((2, 9), 0.01)
        _, tau_ce = jax.jvp(lambda l: muscles._velocity(mc, l, l_mtu, start.act)[0], (l0,), (jnp.ones_like(l0),))
        assert -1.0 / float(tau_ce[0, 5]) < 2.5e-4  # stiff: time constant under half a step

        def run(f, n):
            return jax.lax.fori_loop(0, n, lambda i, s: f(s), start)

        ref = jax.jit(lambda: run(lambda s: muscles.advance_explicit(mc, s, stim, l_mtu, 1e-6), 20000))()
        imp = run(lambda s: muscles.advance(mc, s, stim, l_mtu, 5e-4)[0], 40)
        exp_ = run(lambda s: muscles.advance_explicit(mc, s, stim, l_mtu, 5e-4), 40)
        for m in (0, 5):  # HFL, BFSH
            e_imp = abs(float((imp.l_ce - ref.l_ce)[0, m] / T.l_opt[m]))
            e_exp = abs(float((exp_.l_ce - ref.l_ce)[0, m] / T.l_opt[m]))
            assert e_imp < 1e-4, (m, e_imp)
            assert e_exp > 2e-3, (m, e_exp)


@pytest.mark.parametrize("leg_muscle", [(0, 4), (1, 7)])
def test_tendon_force_is_monotone_in_mtu_stretch(leg_muscle):
    mc = muscles.MtuConsts.from_body(DEFAULT, jnp.float32)
    leg, m = leg_muscle
    l_ce = jnp.asarray(np.broadcast_to(T.l_opt, (2, 9)), jnp.float32)
    f = [float(muscles.f_se(mc, jnp.asarray(np.broadcast_to(T.l_slack * s, (2, 9)), jnp.float32))[leg, m])
         for s in np.linspace(0.98, 1.06, 9)]
    assert f[0] == 0.0 and all(b > a for a, b in zip(f[2:], f[3:]))


def test_the_implicit_step_velocity_converges_where_the_end_state_velocity_does_not():
    """At minimal activation a lengthening MTU (0.1 m/s from a flexed posture) drives the CE on its stiff
    branch: the force-velocity law read at the end of each of 8 substeps of 0.5 ms misses the CE velocity of
    256 substeps by more than 0.15 l_opt/s (HFL, GLU), the step's own velocity after one Newton correction
    (ce_velocity = "implicit_step") by under 0.03 l_opt/s for every muscle, and the two report the same
    tendon force within 0.1 % of F_max (docs/model.md, the sensed CE velocity)."""
    mc = muscles.MtuConsts.from_body(DEFAULT)
    l0 = muscles.mtu_length(mc, jnp.full((2, 3), 0.9 * math.pi))
    act = jnp.full((2, 9), 0.01)
    start = muscles.MuscleState(l_ce=muscles.equilibrium_l_ce(mc, l0, act), act=act)
    dt, rate, steps = 5e-4, 0.1, 100

    def run(n, mode):
        h = dt / n

        def one(ms, i):
            def sub(k, c):
                ms, _ = c
                ms, mo = muscles.advance(mc, ms, act, l0 + rate * ((i * n + k + 1) * h), h, mode)
                return ms, mo
            return jax.lax.fori_loop(0, n, sub, (ms, muscles.observe(mc, ms, l0)))

        _, mo = jax.jit(lambda ms: jax.lax.scan(one, ms, jnp.arange(steps)))(start)
        return np.asarray(mo.v_ce_norm[50:, 0]), np.asarray(mo.f_mtu[50:, 0])

    v_ref, f_ref = run(256, "end_state")
    v_end, f_end = run(8, "end_state")
    v_imp, f_imp = run(8, "implicit_step")
    assert np.abs(v_end - v_ref).max(axis=0)[[0, 1]].min() > 0.15
    assert np.abs(v_imp - v_ref).max() < 0.03
    assert (np.abs(f_imp - f_end).max(axis=0) / T.f_max).max() < 1e-3
    with pytest.raises(ValueError, match="ce_velocity"):
        muscles.advance(mc, start, act, l0, dt, "midpoint")
