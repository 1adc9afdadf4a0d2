"""Regression: a committed running result still runs at its speed on the CPU.

If a change to the model (muscles, contact, controller, delays, measures) breaks the gait that
`results/w_3ms_stage1/best_w.json` produced when it was found, this fails."""
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from envs import rollout, scenario, step as st
from neuromech import wparams

RESULT = pathlib.Path(__file__).resolve().parent.parent / "results" / "w_3ms_stage1" / "best_w.json"
V_TOL = 0.15  # m/s: found at v_avg = 2.976 over its 4 s search rollout


def test_committed_3ms_runner_still_runs_steadily_at_its_speed():
    w = jnp.asarray(wparams.load(RESULT), jnp.float32)
    ec = st.EnvConsts.build()
    sc = scenario.make([3.0], t_end=4.0, settle=1.5)  # the search's own scenario (flat, 4 s)
    s0 = st.reset(ec, sc)
    m, s = jax.jit(lambda w: rollout.rollout(ec, w, jnp.zeros(5), sc, s0, 8000))(w)
    assert not bool(m.fallen), f"fell at x = {float(m.x_fall):.2f} m"
    assert abs(float(m.v_avg[0]) - 3.0) < V_TOL, float(m.v_avg[0])
    assert int(m.n_steps) >= 12
    assert float(m.t_ds) == 0.0 and float(m.t_flight) > 0.2  # running: flight, no double support
    assert np.isfinite(float(m.cost_of_transport))
