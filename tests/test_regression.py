"""Regression: the committed 3.0 m/s runner still runs at its speed, on courses it was not searched on.

`make test` runs this file once more under each XLA:CPU vector ISA (SSE4_2, AVX, AVX2): float32 bits
differ between them, and a committed gait has to run on every host, not on the bits of one. The
perturbations are new terrain seeds (the search used 0-2), start speeds 3 % off, start joint angles
1 degree off, and flat ground; if a change to the model (muscles, contact, controller, delays,
measures) breaks the gait of `results/paper/runner_3ms`, this fails.
"""
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import rollout, scenario, step as st
from neuromech import wparams
from optim import costs

pytestmark = pytest.mark.isa

RESULT = pathlib.Path(__file__).resolve().parent.parent / "results" / "paper" / "runner_3ms" / "best_w.json"
V_TGT = 3.0
V_TOL = 0.1  # m/s of v_avg over [4, 10] s
T_END, SETTLE = 10.0, 4.0


def _specs():
    base = dict(label="", v_tgt=(V_TGT,), seg_start=(0.0,), t_end=T_END, settle=SETTLE, rough_start=10.0)
    return [scenario.ScenarioSpec(**{**base, "label": "flat", "rough_seed": None, "v_start": V_TGT}),
            scenario.ScenarioSpec(**{**base, "label": "seed 101", "rough_seed": 101, "v_start": V_TGT}),
            scenario.ScenarioSpec(**{**base, "label": "seed 102, start 3 % slow", "rough_seed": 102,
                                     "v_start": 0.97 * V_TGT}),
            scenario.ScenarioSpec(**{**base, "label": "seed 103, start 3 % fast", "rough_seed": 103,
                                     "v_start": 1.03 * V_TGT}),
            scenario.ScenarioSpec(**{**base, "label": "seed 104, start angles 1 deg off", "rough_seed": 104,
                                     "v_start": V_TGT, "pose_jitter_deg": (1.0, -1.0, 1.0, -1.0, 1.0, -1.0)})]


def test_committed_3ms_runner_runs_steadily_at_its_speed_on_new_courses_and_starts():
    w = jnp.asarray(wparams.load(RESULT), jnp.float32)
    ec = st.EnvConsts.build(backend="planar")
    specs = _specs()
    cols = rollout.Columns.build(ec, specs, int(round(T_END / ec.dt)))
    n = len(specs)
    m = cols.evaluate(jnp.broadcast_to(w, (1, n, w.shape[-1])), jnp.zeros((1, n, 5)))
    th = costs.Thresholds(d_steady_max=1.0, min_steps=6)
    for j, spec in enumerate(specs):
        mj = jax.tree_util.tree_map(lambda x: x[0, j], m)
        sc = spec.make()
        assert not bool(mj.fallen), f"{spec.label}: fell at x = {float(mj.x_fall):.2f} m"
        assert int(costs.branch_w(mj, th)) == costs.STEADY, spec.label
        assert abs(float(mj.v_avg[0]) - V_TGT) < V_TOL, (spec.label, float(mj.v_avg[0]))
        assert float(mj.t_ds) == 0.0 and float(mj.t_flight) > 0.2, spec.label  # running, not walking
        assert np.isfinite(float(costs.J_w(mj, sc, th))), spec.label

