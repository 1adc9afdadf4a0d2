"""Step size: the plant converges at first order in its step, its error at dt = 0.5 ms is the muscles',
and 8 muscle substeps (the default) give the trajectory of the finest step (docs/model.md, the dt table);
a config says when its plant step is coarser than the converged one."""
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import physics, rollout, scenario, step as st
from experiments.configs import config
from neuromech import wparams

# one worker runs this module: its module-scoped fixture is built once, not once per xdist worker
pytestmark = pytest.mark.xdist_group("dt")

# the coarse-plant staging gait (results/paper/staging until 2026-12-22, now a test fixture)
GAIT = pathlib.Path(__file__).resolve().parent / "data" / "staging_coarse" / "best_w.json"
T = 1.0  # s: three steps of running, short enough that the runs have not parted chaotically


def _qpos(dt: float, substeps: int, muscle_substeps: int) -> np.ndarray:
    ec = st.EnvConsts.build(dt=dt, backend="planar", substeps=substeps, muscle_substeps=muscle_substeps)
    sc = scenario.make([3.0], t_end=T, settle=0.5)
    n = int(round(T / dt))
    w = jnp.asarray(wparams.load(GAIT), jnp.float32)
    traj, _ = jax.jit(lambda w: rollout.record(ec, w, jnp.zeros(5), sc, n, n // 10))(w)
    return np.asarray(traj.qpos)  # (10, 9) every 0.1 s


FINE = (1.25e-4, 1, 8)  # muscles at 16 us


@pytest.fixture(scope="module")
def runs():
    # four plants, four compiles (each ~20 s on a 2-core CPU); the finest is the reference of both tests
    keys = ((5e-4, 1, 1), (2.5e-4, 1, 1), (5e-4, 1, 8), FINE)
    return {k: _qpos(*k) for k in keys}


def _err(a, b):
    d = np.abs(a - b)
    return d[:, 0].max(), d[:, 2:].max()  # m of pelvis x, rad of the trunk and joint angles


def test_halving_dt_halves_the_error_first_order(runs):
    ref = runs[FINE]
    x1, a1 = _err(runs[(5e-4, 1, 1)], ref)
    x2, a2 = _err(runs[(2.5e-4, 1, 1)], ref)
    # semi-implicit Euler: the distance to the finest run shrinks with dt (2x from 0.5 to 0.25 ms for an
    # exact first-order error against the true path, 3x against a 0.125 ms run; allow 1.5x-6x)
    assert 1.5 < a1 / a2 < 6.0 and x2 < x1
    assert a1 < 0.3 and x1 < 0.03  # and it is small: < 0.3 rad, < 3 cm after 1 s


def test_the_error_at_half_a_millisecond_is_mostly_the_muscles_and_muscle_substeps_remove_it(runs):
    x1, a1 = _err(runs[(5e-4, 1, 1)], runs[FINE])
    x8, a8 = _err(runs[(5e-4, 1, 8)], runs[FINE])  # only the muscles at 62.5 us: 1.26x the cost
    # after 1 s: angles 0.21 -> 0.07 rad, pelvis 1.4 -> 1.0 cm (4 plant substeps, 5x the cost: 0.04 rad,
    # 1.1 cm); what is left is the skeleton's own first-order error, which the gait measures do not feel
    # (the dt table)
    assert a8 < a1 / 2.5 and x8 < x1
    assert x8 < 0.015 and a8 < 0.1


def test_the_default_plant_is_the_converged_one_and_a_coarser_config_is_warned_about():
    assert physics.PhysConsts.build().muscle_substeps == physics.MUSCLE_SUBSTEPS == config.CONVERGED_MUSCLE_SUBSTEPS
    cfg = config.load("smoke")
    assert cfg.plant_step_warning() is None
    coarse = config.override(cfg).model_copy(update={"muscle_substeps": 1})
    assert "docs/model.md" in coarse.plant_step_warning() and "muscle_substeps = 8" in coarse.plant_step_warning()
