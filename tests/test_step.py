"""The closed-loop step: jit(vmap(step)) equals the eager step of each member, a scan of N steps
equals N single steps, and a non-finite state is flagged and frozen, never propagated as NaN."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import rollout, scenario, step as st
from neuromech import wparams

# one worker runs this module: its module-scoped fixture is built once, not once per xdist worker
pytestmark = pytest.mark.xdist_group("step")

RTOL_F32 = 2e-4  # float32: XLA fuses and reorders differently under jit/vmap than eagerly
ATOL_F32 = 1e-4


def _leaves_close(a, b, rtol, atol, label):
    la, lb = jax.tree_util.tree_leaves_with_path(a), jax.tree_util.tree_leaves(b)
    for (path, x), y in zip(la, lb):
        x, y = np.asarray(x), np.asarray(y)
        if x.dtype == bool or np.issubdtype(x.dtype, np.integer):
            np.testing.assert_array_equal(x, y, err_msg=f"{label}{jax.tree_util.keystr(path)}")
        else:
            np.testing.assert_allclose(x, y, rtol=rtol, atol=atol, err_msg=f"{label}{jax.tree_util.keystr(path)}")


@pytest.fixture(scope="module")
def env():
    # the planar skeleton, the one the searches run (= MJX to 1e-13, tests/test_planar.py): it traces and
    # compiles in two thirds of MJX's time
    ec = st.EnvConsts.build(backend="planar")
    sc = scenario.make([3.0], t_end=2.0)
    return ec, sc


RTOL_X64 = 1e-10  # float64: jit/vmap and eager differ only by operation order


def _distinct_states(ec, sc, n, seed):
    """n distinct states away from rest: s0 with perturbed pose, speeds, fibre lengths and a full
    sensor history (cheaper than warm-up rollouts, and every leaf that matters differs). Built in numpy
    from one jitted reset: run op by op, the same construction compiles every primitive and costs
    seconds."""
    s0 = jax.tree_util.tree_map(np.asarray, jax.jit(lambda: st.reset(ec, sc))())
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        ps = s0.phys
        dt_ = ps.qpos.dtype
        qpos = ps.qpos + (rng.normal(size=9) * 0.03).astype(dt_)
        qvel = ps.qvel + (rng.normal(size=9) * 0.3).astype(dt_)
        l_ce = ps.mus.l_ce * (1 + 0.02 * rng.normal(size=(2, 9))).astype(dt_)
        act = rng.uniform(0.01, 0.6, size=(2, 9)).astype(dt_)
        ring = s0.ring_aff * (1 + 0.01 * rng.normal(size=s0.ring_aff.shape)).astype(dt_)
        out.append(s0.replace(phys=ps.replace(qpos=qpos, qvel=qvel, mus=ps.mus.replace(l_ce=l_ce, act=act)),
                              ring_aff=ring, t=np.asarray(60, np.int32)))
    return jax.tree_util.tree_map(lambda *x: np.stack(x), *out)


def test_jit_vmap_step_equals_unbatched_step_for_each_member_in_float64():
    """jit(vmap(step)) against the unbatched step of each member, in float64 to 1e-10.

    The reference is the unbatched step under jit: executed eagerly (op by op) the full step first
    compiles every primitive separately, minutes on a 2-core CPU; the eager equality of the parts is
    checked where it is cheap (tests/test_reflex.py, tests/test_measures.py). Run in a fresh float64
    process: toggling x64 inside a process that already compiled float32 versions of the same
    functions can hit JAX's executable cache with the wrong dtypes."""
    import os
    import subprocess
    import sys
    env = dict(os.environ, JAX_ENABLE_X64="1", JAX_PLATFORMS="cpu")
    code = "import sys; sys.path.insert(0, 'tests'); import test_step; test_step._x64_equivalence(); print('OK')"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    r = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and "OK" in r.stdout, r.stdout[-3000:] + r.stderr[-3000:]


def _x64_equivalence():
    assert jax.config.jax_enable_x64
    if True:
        ec = st.EnvConsts.build(dtype=jnp.float64, backend="planar")
        sc = jax.tree_util.tree_map(lambda x: x.astype(jnp.float64), scenario.make([3.0], t_end=2.0))
        w0 = jnp.asarray(wparams.defaults())
        ws = w0 * (1 + 0.05 * jax.random.normal(jax.random.key(1), (2, 64), jnp.float64))
        ws = jnp.clip(ws, jnp.asarray(wparams.lower()), jnp.asarray(wparams.upper()))
        dc = jnp.asarray([5.0, 2.0, 3.0, 0.05, 0.1])
        states = _distinct_states(ec, sc, 2, seed=5)
        got = jax.jit(jax.vmap(lambda w, s: st.step(ec, w, dc, sc, s)))(ws, states)
        one = jax.jit(lambda w, s: st.step(ec, w, dc, sc, s))
        for i in range(2):
            s_i = jax.tree_util.tree_map(lambda x: x[i], states)
            want = one(ws[i], s_i)  # unbatched
            _leaves_close(jax.tree_util.tree_map(lambda x: x[i], got), want, RTOL_X64, 1e-12, f"member {i}")
        assert not np.allclose(np.asarray(got.phys.qvel[0]), np.asarray(got.phys.qvel[1]))


def test_scan_of_n_steps_equals_n_single_steps(env):
    ec, sc = env
    w = jnp.asarray(wparams.defaults(), jnp.float32)
    dc = jnp.zeros(5, jnp.float32)
    s0 = st.reset(ec, sc)
    n = 25
    _, s_scan = jax.jit(lambda s: rollout.rollout(ec, w, dc, sc, s, n))(s0)
    one = jax.jit(lambda s: st.step(ec, w, dc, sc, s))
    s = s0
    for _ in range(n):
        s = one(s)
    _leaves_close(s_scan, s, RTOL_F32, ATOL_F32, "scan vs loop")
    assert int(s.t) == n


def test_non_finite_state_is_flagged_and_frozen_not_propagated(env):
    ec, sc = env
    w = jnp.asarray(wparams.defaults(), jnp.float32)
    dc = jnp.zeros(5, jnp.float32)
    s0 = st.reset(ec, sc)
    bad = s0.replace(phys=s0.phys.replace(qvel=s0.phys.qvel.at[4].set(jnp.nan)))
    m, s = jax.jit(lambda s: rollout.rollout(ec, w, dc, sc, s, 20))(bad)
    assert bool(s.done) and bool(m.fallen)
    for name in ("x_fall", "v_step", "e_met", "t_ds", "d_steady", "cost_of_transport"):
        assert np.all(np.isfinite(np.asarray(getattr(m, name)))), name


def test_out_of_range_step_size_is_refused_with_a_clear_error():
    from envs import physics
    with pytest.raises(ValueError, match=r"dt = 0.002 s is outside"):
        physics.PhysConsts.build(dt=2e-3)
    with pytest.raises(ValueError, match=r"does not divide the neural delays"):
        st.EnvConsts.build(dt=3e-4)
    with pytest.raises(ValueError, match="energy model"):
        st.EnvConsts.build(energy="bogus")


def test_traced_start_speed_equals_a_pose_built_at_that_speed(env):
    """One compiled reset serves every start speed of a sweep (Config.start_speed = "v_tgt")."""
    ec, sc = env
    traced = jax.jit(lambda v: st.reset(ec, sc, vx=v))(jnp.float32(2.4))
    built = jax.jit(lambda: st.reset(ec, sc, st.Pose(vx=2.4)))()  # both jitted: eager differs by rounding
    _leaves_close(traced, built, 0.0, 0.0, "reset(vx=2.4) vs Pose(vx=2.4)")
    assert float(traced.phys.qvel[0]) == pytest.approx(2.4)
    assert float(st.reset(ec, sc).phys.qvel[0]) == pytest.approx(3.0)
