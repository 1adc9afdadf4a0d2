"""The MJX skeleton (our semi-implicit Euler step over MJX's mass matrix and bias forces) against
C MuJoCo's `mj_step`, and the analytic kinematics against MuJoCo's sites."""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from neuromech import skeleton
from neuromech.body import DEFAULT

TOL_X64 = 1e-8  # 1000 steps of chaotic free flight in float64; observed ~1e-12


def _forces(k):
    """Deterministic, time-varying generalised forces (9,) at step k (N, N m)."""
    base = np.array([20.0, 400.0, 15.0, 8.0, -6.0, 3.0, -7.0, 5.0, -2.0])
    return base * np.sin(0.01 * k + np.arange(9))


def test_mjx_skeleton_matches_c_mujoco_mj_step_over_1000_steps():
    m = skeleton.mj_model(DEFAULT, 5e-4)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(3)
    q0 = rng.normal(size=9) * 0.3
    q0[1] = 1.2
    v0 = rng.normal(size=9)
    d.qpos[:], d.qvel[:] = q0, v0
    with jax.enable_x64(True):
        mx = skeleton.mjx_model(DEFAULT, 5e-4)
        from mujoco import mjx
        d0 = mjx.make_data(mx)
        zero = jnp.zeros((9, 9))

        def body(c, f):
            q, v = skeleton.advance(mx, d0, c[0], c[1], f, zero, 5e-4)
            return (q, v), None

        forces = jnp.asarray(np.stack([_forces(k) for k in range(1000)]))
        (q, v), _ = jax.jit(lambda q, v: jax.lax.scan(body, (q, v), forces))(jnp.asarray(q0), jnp.asarray(v0))
    for k in range(1000):
        d.qfrc_applied[:] = _forces(k)
        mujoco.mj_step(m, d)
    np.testing.assert_allclose(np.asarray(q), d.qpos, atol=TOL_X64)
    np.testing.assert_allclose(np.asarray(v), d.qvel, atol=TOL_X64 * 100)
    assert np.abs(d.qpos - q0).max() > 0.1  # it really moved


def test_analytic_points_match_mujoco_sites_and_trunk_com():
    m = skeleton.mj_model()
    d = mujoco.MjData(m)
    rng = np.random.default_rng(4)
    for _ in range(10):
        d.qpos[:] = rng.normal(size=9)
        mujoco.mj_forward(m, d)
        with jax.enable_x64(True):
            p = np.asarray(skeleton.points(DEFAULT.seg, jnp.asarray(d.qpos)))
        ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n) for n in ("heel_r", "ball_r", "heel_l", "ball_l")]
        np.testing.assert_allclose(p[:4], d.site_xpos[ids][:, [0, 2]], atol=1e-12)
        trunk = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "trunk")
        np.testing.assert_allclose(p[4], d.xipos[trunk][[0, 2]], atol=1e-12)
        for i, name in ((5, "foot_r"), (6, "foot_l"), (7, "shank_r"), (8, "shank_l")):
            b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
            np.testing.assert_allclose(p[i], d.xpos[b][[0, 2]], atol=1e-12)


def test_model_has_the_papers_segments_and_mass():
    m = skeleton.mj_model()
    assert m.nq == 9 and m.nbody == 8  # world + 7 segments
    np.testing.assert_allclose(m.body_subtreemass[1], 80.0)
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT


def test_inner_angle_convention():
    q = jnp.zeros(9)
    np.testing.assert_allclose(np.asarray(skeleton.inner_angles(q)), np.tile([np.pi, np.pi, np.pi / 2], (2, 1)))
    q = q.at[3].set(0.2).at[4].set(0.3).at[5].set(0.1)  # extend hip, flex knee, plantarflex
    phi = np.asarray(skeleton.inner_angles(q))[0]
    assert phi[0] > np.pi and phi[1] < np.pi and phi[2] > np.pi / 2
    # generalised forces do the same power as inner-angle torques
    tau = jnp.asarray(np.random.default_rng(0).normal(size=(2, 3)), jnp.float32)
    qd = jnp.asarray(np.random.default_rng(1).normal(size=9), jnp.float32)
    p_inner = float(jnp.sum(tau * skeleton.inner_rates(qd)))
    p_q = float(jnp.dot(skeleton.inner_to_qfrc(tau), qd))
    assert p_inner == pytest.approx(p_q, rel=1e-5)
