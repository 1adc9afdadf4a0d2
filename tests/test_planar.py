"""The planar Lagrangian backend equals MJX's mass matrix and bias forces, and C MuJoCo's mj_step."""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from neuromech import planar, skeleton
from neuromech.body import DEFAULT

TOL_X64 = 1e-10


def test_planar_mass_matrix_and_bias_equal_mjx_on_random_states():
    rng = np.random.default_rng(7)
    with jax.enable_x64(True):
        m = skeleton.mjx_model()
        d0 = mjx.make_data(m)
        f_mjx = jax.jit(lambda q, v: skeleton.mass_and_bias(m, d0, q, v))
        f_pl = jax.jit(lambda q, v: planar.mass_and_bias(DEFAULT.seg, q, v))
        for _ in range(10):
            q, v = jnp.asarray(rng.normal(size=9)), jnp.asarray(rng.normal(size=9) * 3)
            (m1, b1), (m2, b2) = f_mjx(q, v), f_pl(q, v)
            np.testing.assert_allclose(np.asarray(m2), np.asarray(m1), atol=TOL_X64)
            np.testing.assert_allclose(np.asarray(b2), np.asarray(b1), atol=TOL_X64 * 100)


def test_planar_backend_matches_c_mujoco_mj_step_over_1000_steps():
    mm = skeleton.mj_model()
    d = mujoco.MjData(mm)
    rng = np.random.default_rng(8)
    q0, v0 = rng.normal(size=9) * 0.3, rng.normal(size=9)
    d.qpos[:], d.qvel[:] = q0, v0
    forces = np.array([np.array([20.0, 400.0, 15.0, 8.0, -6.0, 3.0, -7.0, 5.0, -2.0]) * np.sin(0.01 * k + np.arange(9))
                       for k in range(1000)])
    with jax.enable_x64(True):
        def body(c, f):
            mass, bias = planar.mass_and_bias(DEFAULT.seg, c[0], c[1])
            return skeleton.integrate(c[0], c[1], mass, bias, f, jnp.zeros((9, 9)), 5e-4), None

        (q, v), _ = jax.jit(lambda q, v: jax.lax.scan(body, (q, v), jnp.asarray(forces)))(jnp.asarray(q0), jnp.asarray(v0))
    for k in range(1000):
        d.qfrc_applied[:] = forces[k]
        mujoco.mj_step(mm, d)
    np.testing.assert_allclose(np.asarray(q), d.qpos, atol=1e-8)
