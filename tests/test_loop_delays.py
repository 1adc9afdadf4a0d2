"""End-to-end neural delays and the closed loop (issue: controller).

A step change in a sensor reaches the stimulation at the muscle after exactly its afferent plus
efferent delay, through the same ring-buffer composition `envs.step.step` uses; and a closed-loop
rollout of 8 different w in one vmapped call has the default w taking at least one step, with no
NaN anywhere."""
import jax
import jax.numpy as jnp
import numpy as np

from envs import rollout, scenario, step as st
from neuromech import delay, reflex, sensors, wparams
from neuromech.body import DEFAULT, MUSCLES

DT = 5e-4


def _delayed_loop(sample_at, n, w):
    """Drive sensors -> afferent ring -> control -> efferent ring for n steps; stim at the muscles."""
    cc = reflex.CtrlConsts.from_body(DEFAULT, DT)
    aff = jnp.asarray(sensors.delay_steps(DEFAULT, DT))
    eff = jnp.asarray(sensors.efferent_steps(DEFAULT, DT))
    ring_a = delay.init(sensors.pack(sample_at(0)), delay.length_for(np.asarray(aff)))
    ring_e = delay.init(jnp.full((18,), 0.01), delay.length_for(np.asarray(eff)))
    cs = reflex.init_state()
    out = []
    for t in range(n):
        ring_a = delay.write(ring_a, jnp.int32(t), sensors.pack(sample_at(t)))
        sens = sensors.unpack(delay.read(ring_a, jnp.int32(t), aff))
        stim, cs, _ = reflex.control(cc, w, sens, cs, reflex.Modulation.zero())
        ring_e = delay.write(ring_e, jnp.int32(t), jnp.reshape(stim, (-1,)))
        out.append(np.asarray(delay.read(ring_e, jnp.int32(t), eff)).reshape(2, 9))
    return np.array(out)


def test_force_step_reaches_each_muscle_after_exactly_afferent_plus_efferent_delay():
    """Right leg in stance (M1 positive force feedback): F of GLU (hip), VAS (knee) and SOL (ankle)
    steps up at t0; each muscle's stimulation changes exactly 2x its one-way delay later:
    5 + 5 steps (hip), 10 + 10 (knee), 20 + 20 (ankle)."""
    t0 = 50
    zeros = jnp.zeros((2, 9))

    def sample(t):
        f = zeros.at[0].set(jnp.asarray(DEFAULT.mtu.f_max) * (0.5 if t >= t0 else 0.1))
        return sensors.Sensors(f=f, l_ce=jnp.ones((2, 9)), v_ce=zeros, load=jnp.asarray([1.0, 0.0]),
                               contact=jnp.asarray([1.0, 0.0]), theta=jnp.asarray(0.0), dtheta=jnp.asarray(0.0),
                               phi_h=jnp.full((2,), np.pi), phi_k=jnp.full((2,), np.pi),
                               d_ank=jnp.zeros(2), v_ank=jnp.zeros(2))

    w = jnp.asarray(wparams.defaults(), jnp.float32)
    stim = _delayed_loop(sample, t0 + 60, w)
    for name, one_way in (("GLU", 5), ("VAS", 10), ("SOL", 20)):
        m = MUSCLES.index(name)
        s = stim[:, 0, m]
        assert np.all(s[t0 // 2:t0] == s[t0 - 1])  # settled before the step (after the start-up fill)
        changed = t0 // 2 + np.nonzero(np.abs(s[t0 // 2:] - s[t0 - 1]) > 1e-6)[0]
        assert changed.size and changed[0] == t0 + 2 * one_way, (name, changed[:3])


def test_closed_loop_rollout_of_8_w_in_one_vmapped_call_is_finite_and_default_w_steps():
    ec = st.EnvConsts.build(backend="planar")
    sc = scenario.make([3.0], t_end=1.0)
    w0 = jnp.asarray(wparams.defaults(), jnp.float32)
    ws = jnp.concatenate([w0[None], w0 * (1 + 0.03 * jax.random.normal(jax.random.key(3), (7, 64)))])
    ws = jnp.clip(ws, jnp.asarray(wparams.lower(), jnp.float32), jnp.asarray(wparams.upper(), jnp.float32))
    s0 = st.reset(ec, sc)
    m, s = jax.jit(jax.vmap(lambda w: rollout.rollout(ec, w, jnp.zeros(5), sc, s0, 1000)))(ws)
    assert int(m.n_steps[0]) >= 1  # the default w takes at least one step
    for leaf in jax.tree_util.tree_leaves((m, s)):
        a = np.asarray(leaf)
        if np.issubdtype(a.dtype, np.floating):
            assert not np.any(np.isnan(a)), "NaN in the rollout"  # +-inf are documented sentinels (t_fall, t_lo)
    assert len(np.unique(np.asarray(s.phys.qpos[:, 0]))) == 8  # 8 different gaits
