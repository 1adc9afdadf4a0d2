"""The GPU branch of the small solves (unpivoted Gauss-Jordan) agrees with LAPACK on the step's matrices, and
every dot product of the environment step is full float32 on every platform (a GPU's default is TF32)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from neuromech import dense


def _step_matrix(rng, couple: float) -> tuple[np.ndarray, np.ndarray]:
    """M + dt J^T (I + h) B J of a 9-dof body with 4 contact points, one of them sliding."""
    a = rng.normal(size=(9, 9))
    mass = a @ a.T / 9 + np.diag(rng.uniform(0.05, 20.0, 9))  # inertias 0.05 ... 20 kg (m^2)
    j_n, j_t = rng.normal(size=(4, 9)), rng.normal(size=(4, 9))
    b = rng.uniform(0.0, 3e4, 4)  # N s/m, a normal damping of a few mm of penetration
    dt = 5e-4
    lhs = mass + dt * (j_n.T * b) @ j_n
    lhs += dt * couple * b[0] * np.outer(j_t[0], j_n[0])  # point 0 slides: f_t = couple f_n
    return lhs, rng.normal(size=(9, 3))


@pytest.mark.parametrize("couple", [0.0, 0.8, -0.8])
def test_gauss_jordan_solves_the_step_matrices_like_lapack(couple):
    rng = np.random.default_rng(7)
    for _ in range(20):
        lhs, rhs = _step_matrix(rng, couple)
        ref = np.linalg.solve(lhs, rhs)
        got = np.asarray(jax.jit(dense.gauss_jordan)(jnp.asarray(lhs, jnp.float32), jnp.asarray(rhs, jnp.float32)))
        scale = np.abs(ref).max()
        assert np.abs(got - ref).max() < 1e-4 * scale * np.linalg.cond(lhs) ** 0.5


def test_both_branches_take_vectors_and_matrices():
    rng = np.random.default_rng(3)
    lhs, rhs = _step_matrix(rng, 0.0)
    a = jnp.asarray(lhs, jnp.float32)
    for b in (jnp.asarray(rhs[:, 0], jnp.float32), jnp.asarray(rhs, jnp.float32)):
        for f in (dense.solve, dense.solve_spd, dense.gauss_jordan):
            x = jax.jit(f)(a, b)
            assert x.shape == b.shape
            np.testing.assert_allclose(np.asarray(a @ x), np.asarray(b), rtol=0, atol=1e-3 * float(jnp.abs(b).max()))


@pytest.mark.parametrize("backend", ["planar", "mjx"])
def test_every_dot_of_the_environment_step_asks_for_full_float32(backend):
    """At JAX's default precision an H100 computes float32 dots in TF32 (10-bit mantissa): a plant that
    differs from the CPU's enough that the K policy searched on it runs 0.1 m/s faster at 2.4 m/s
    there than in float32 (docs/model.md). The lowered step (read, not compiled) must name HIGHEST on
    every dot, our own (planar skeleton, implicit contact) and MJX's."""
    from envs import scenario, step as st
    from neuromech import wparams
    ec = st.EnvConsts.build(backend=backend)
    sc = scenario.make([3.0], t_end=1.0)
    s0 = jax.eval_shape(lambda: st.reset(ec, sc))
    w = jnp.asarray(wparams.defaults(), jnp.float32)
    text = jax.jit(lambda s: st.step(ec, w, jnp.zeros(5), sc, s)).lower(s0).as_text()
    dots = [line for line in text.splitlines() if "stablehlo.dot_general" in line]
    assert len(dots) >= 10  # the mass matrix, the bias and the implicit step's products
    assert all("precision = [HIGHEST, HIGHEST]" in line for line in dots), [d for d in dots if "HIGHEST" not in d][:2]
