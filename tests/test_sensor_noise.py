"""Sensor noise (`[robust] sensor_noise`): white noise of a stated size on every sensor sample, one
stream per ensemble member, drawn only where it is asked for."""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import rollout, scenario, step as st
from experiments.configs import config
from neuromech import sensors, wparams

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_ensemble import robust_cfg  # noqa: E402

SIGMA = 0.02
N_STEPS = 40


def _samples(ec, specs):
    """(n_col, N_STEPS, N_SIG) the afferent sample each column wrote at each step, from one start."""
    scen = scenario.stack(specs)
    s0 = rollout.reset(ec, scen)
    w = jnp.asarray(wparams.defaults(), jnp.float32)
    dc = jnp.zeros((st.N_DC,), jnp.float32)

    def one(sc, s):
        def body(c, _):
            c = st.step(ec, w, dc, sc, c)
            return c, c.ring_aff[(c.t - 1) % ec.n_aff]
        return jax.lax.scan(body, s, None, length=N_STEPS)[1]
    return np.asarray(jax.jit(jax.vmap(one))(scen, s0))


def test_each_member_gets_its_own_noise_stream_and_the_courses_stay(tmp_path):
    cfg = robust_cfg(tmp_path, f"members = 3\nseed = 2\nsensor_noise = {SIGMA}")
    specs = cfg.scenario_specs()[0]
    assert all(s.sensor_noise == SIGMA for s in specs) and len({s.noise_seed for s in specs}) == 3
    assert cfg.env_kwargs()["sensor_noise"] is True
    plain = robust_cfg(tmp_path, "members = 3\nseed = 2")
    # the noise draws come after the others: the same courses as the config without noise
    assert [s.rough_seed for s in specs] == [s.rough_seed for s in plain.scenario_specs()[0]]
    assert plain.env_kwargs()["sensor_noise"] is False and all(s.sensor_noise == 0.0 for s in plain.scenario_specs()[0])


def test_a_sensor_noise_out_of_range_names_the_key(tmp_path):
    with pytest.raises(config.ConfigError, match="robust.sensor_noise"):
        robust_cfg(tmp_path, "members = 2\nsensor_noise = 0.5")


def test_the_noise_has_its_stated_size_per_signal_and_is_white():
    """Same start, same w: a noisy column's samples minus the noiseless column's are, in units of
    `sensors.noise_scale`, zero-mean with std sigma over the first steps (before the paths part), the
    contact flags untouched; the same seed draws the same noise, another seed other noise."""
    base = scenario.ScenarioSpec(label="a", v_tgt=(3.0,), seg_start=(0.0,), t_end=1.0, settle=0.5,
                                 rough_seed=None, rough_start=10.0)
    noisy = [dataclasses.replace(base, sensor_noise=SIGMA, noise_seed=k) for k in (7, 7, 8)]
    ec = st.EnvConsts.build(backend="planar", sensor_noise=True)
    x = _samples(ec, [base] + noisy)
    scale = sensors.noise_scale(ec.body)
    on = scale > 0
    # only the first step: later samples differ also through the noisy column's own motion
    z = (x[1:, 0] - x[0, 0])[:, on] / scale[on]  # (3, n_on)
    assert np.array_equal(x[1], x[2]) and not np.array_equal(x[1], x[3])  # seed decides, bit for bit
    assert np.all(x[1:][..., ~on] == x[0][..., ~on])  # the contact switch is not perturbed (in flight here)
    pooled = np.concatenate([z[0], z[2]])
    assert abs(pooled.std() / SIGMA - 1.0) < 0.2 and abs(pooled.mean()) < 0.3 * SIGMA
    # white: the draws of successive steps are independent (the state barely moves in 1 step)
    d = (x[1, 1:6][:, on] - x[1, :5][:, on]) / scale[on]  # (5, n_on)
    assert abs(np.std(d) / (np.sqrt(2) * SIGMA) - 1.0) < 0.2


def test_noise_switched_on_at_zero_size_replays_the_noiseless_run_bit_for_bit():
    base = scenario.ScenarioSpec(label="a", v_tgt=(3.0,), seg_start=(0.0,), t_end=1.0, settle=0.5,
                                 rough_seed=None, rough_start=10.0)
    off = _samples(st.EnvConsts.build(backend="planar"), [base])
    on = _samples(st.EnvConsts.build(backend="planar", sensor_noise=True), [base])
    assert np.array_equal(off, on)
