"""The fused kernel (`envs.fused`) against the JAX step, which defines the plant.

1. One step from random states (contact and flight, stops engaged, latches and rings random), every
   field of the EnvState compared with the JAX step's. Tolerance, per float field: |fused - jax| <=
   RTOL * (the field's largest |value| in the batch) + ATOL. Why 1e-4: the JAX step is float32 (unit
   roundoff 6e-8) through ~10^4 dependent operations (8 muscle substeps, 4 active-set rounds of a 9 x 9
   solve whose condition number reaches ~10^3 under a loaded foot), the kernel float64 rounded to float32
   once per step; the two differ by 1e-6 to 1e-5 of a field's scale here, while a wrong term, sign or
   index moves a field by far more than 1e-3 of its scale. The joint velocities get 1e-3: a loaded foot's
   velocity comes out of a system whose contact damping dt b is 10^3-10^4 times the foot's inertia
   (docs/model.md, "Dot precision"), so float32 rounding is amplified there; the JAX step itself moves
   an ankle rate by 1.2e-4 of the field's scale between XLA:CPU ISAs (SSE4_2 against AVX2, 2026-12-22),
   against 3e-6 between the kernel and JAX on AVX2. Discrete fields (contact latches, controller phases,
   touch-down counts) must be equal.
2. A committed gait (`results/paper/runner_3ms`) over 10 s on flat ground and on a rough course it was
   not searched on: same branch, not fallen, and its measures within MEAS_TOL of the JAX step's, stored
   in `tests/test_fused_reference.json` (`python tests/test_fused.py --write-reference` regenerates it
   from the JAX step). As across XLA:CPU ISAs (docs/model.md), the two trajectories part within seconds;
   measures averaged over the 6 s window agree to ~2e-3 (measured 2026-12-22: v_avg 2.9892 vs 2.9914 m/s
   flat, 2.9999 vs 3.0015 rough); MEAS_TOL is about ten times that and five times below the 0.1 m/s
   that makes a gait "on speed".
3. The dispatch: `envs.rollout.evaluate` with `kernel="fused"` inside jit equals the direct call, and the
   config key `backend = "fused"` builds it.
"""
from __future__ import annotations

import datetime
import json
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from envs import rollout, scenario, step as st  # noqa: E402
from neuromech import wparams  # noqa: E402

# one worker runs this module: its module-scoped fixture is built once, not once per xdist worker
pytestmark = pytest.mark.xdist_group("fused")

RUNNER = ROOT / "results" / "paper" / "runner_3ms" / "best_w.json"
REFERENCE = pathlib.Path(__file__).resolve().parent / "test_fused_reference.json"
RTOL, ATOL = 1e-4, 1e-6
# see the module docstring; v_wrong is a small difference of two speeds (v_ref - v_step, cancellation)
RTOL_FIELD = {".phys.qvel": 1e-3, ".meas.v_wrong": 1e-3}
T_END, SETTLE, V = 10.0, 4.0, 3.0
MEAS_TOL = {"v_avg": 0.02, "step_len_mean": 0.01, "grf_peak": 0.1}  # m/s, m, BW
C_E_RTOL = 0.01
N_RANDOM = 24


def _w():
    return jnp.asarray(wparams.load(RUNNER), jnp.float32)


@pytest.fixture(scope="module")
def ec():
    return st.EnvConsts.build(backend="planar")


def _random_states(ec, n: int, seed: int = 0):
    """n start states of the runner's pose moved at random: half the members lowered 0-3 cm into the
    (rough) ground, joints and pitch moved, velocities, muscle states, ground forces, contact latches,
    controller latches, delay rings, step index and a few measures drawn at random."""
    rng = np.random.default_rng(seed)
    spec = scenario.ScenarioSpec("rand", (3.0, 3.4), (0.0, 1.0), t_end=4.0, settle=0.5, rough_seed=7,
                                 rough_start=0.0, push_f=(40.0, -30.0), push_start=(0.2, 1.5),
                                 push_end=(0.9, 2.5))
    scen = scenario.stack([spec] * n)
    s = rollout.reset(ec, scen)
    f = lambda a: np.array(jax.device_get(a))  # noqa: E731
    q, v = f(s.phys.qpos), f(s.phys.qvel)
    q[:, 1] -= np.where(np.arange(n) % 2 == 0, rng.uniform(0.0, 0.03, n), -0.02)
    q[:, 2:] += rng.uniform(-0.12, 0.12, (n, 7))
    q[:, 4] += np.where(np.arange(n) % 5 == 0, -0.3, 0.0)  # right knee hyperextended: its stop engages
    v += rng.normal(0.0, 0.5, v.shape)
    l_ce = f(s.phys.mus.l_ce) * rng.uniform(0.93, 1.07, (n, 2, 9))
    act = rng.uniform(0.01, 1.0, (n, 2, 9))
    touching = rng.random((n, 2, 2)) < 0.5
    f_n = np.where(touching, rng.uniform(0.0, 1500.0, (n, 2, 2)), 0.0)
    grf = np.stack([rng.uniform(-0.9, 0.9, (n, 2, 2)) * f_n, f_n], -1)
    anchor = f(s.phys.con.anchor) + q[:, :1, None] - f(s.phys.qpos)[:, :1, None] + rng.uniform(-0.01, 0.01, (n, 2, 2))
    con = s.phys.con.replace(anchor=jnp.asarray(anchor, jnp.float32), stick=jnp.asarray(rng.random((n, 2, 2)) < 0.7),
                             touching=jnp.asarray(touching))
    phys = s.phys.replace(qpos=jnp.asarray(q, jnp.float32), qvel=jnp.asarray(v, jnp.float32),
                          mus=s.phys.mus.replace(l_ce=jnp.asarray(l_ce, jnp.float32), act=jnp.asarray(act, jnp.float32)),
                          con=con, grf=jnp.asarray(grf, jnp.float32))
    ctrl = jax.tree_util.tree_map(lambda x: jnp.asarray(rng.random(x.shape) < 0.5), s.ctrl)
    ring = f(s.ring_aff) * rng.uniform(0.95, 1.05, np.shape(s.ring_aff))
    ring[:, :, 56:58] = rng.random((n, ring.shape[1], 2)) < 0.5  # the contact flags stay 0 / 1
    ring_eff = rng.uniform(0.01, 1.0, np.shape(s.ring_eff))
    t = rng.integers(0, 6000, n)
    t_now = t * ec.dt
    m = s.meas
    meas = m.replace(v_step=jnp.asarray(rng.uniform(2.6, 3.4, n), jnp.float32),
                     contact=jnp.asarray(rng.random((n, 2)) < 0.5), n_td=jnp.asarray(rng.integers(0, 4, (n, 2)), jnp.int32),
                     t_lo=jnp.asarray(t_now[:, None] - rng.uniform(0.0, 0.2, (n, 2)), jnp.float32),
                     t_td=jnp.asarray(t_now - 0.3, jnp.float32), x_td=jnp.asarray(q[:, 0] - 0.9, jnp.float32),
                     t_live=jnp.asarray(t_now, jnp.float32), x_live=jnp.asarray(q[:, 0], jnp.float32))
    s = s.replace(phys=phys, ctrl=ctrl, ring_aff=jnp.asarray(ring, jnp.float32),
                  ring_eff=jnp.asarray(ring_eff, jnp.float32), meas=meas,
                  phase=jnp.asarray(rng.integers(0, 5, (n, 2)), jnp.int32), t=jnp.asarray(t, jnp.int32))
    w = np.clip(np.asarray(_w()) * rng.uniform(0.95, 1.05, (n, 64)), wparams.lower(), wparams.upper())
    dc = np.concatenate([rng.normal(0.0, 20.0, (n, 3)), rng.normal(0.0, 0.05, (n, 2))], 1)
    w = np.stack([w, np.clip(w * 1.01, wparams.lower(), wparams.upper())], 1)  # one w per target segment
    return scen, s, jnp.asarray(w, jnp.float32), jnp.asarray(dc, jnp.float32)


def _one_step_matches(ec, n: int, seed: int = 0):
    from envs import fused
    scen, s, w, dc = _random_states(ec, n, seed)
    jx = jax.jit(jax.vmap(lambda w, dc, sc, s: st.step(ec, w, dc, sc, s)))(w, dc, scen, s)
    fz = fused.rollout_state(ec, w[None], dc[None], scen, s, 1)
    stance = np.asarray(jx.phys.grf[..., 1]).sum(-1) > 0
    assert stance.any() and (~stance).any(), "the random states must hold loaded and unloaded feet"
    assert np.any(np.asarray(jx.phys.tau_lim) != 0.0), "a joint stop must be engaged"
    for (path, a), b in zip(jax.tree_util.tree_flatten_with_path(jx)[0], jax.tree_util.tree_leaves(fz)):
        name = jax.tree_util.keystr(path)
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape, name
        if a.dtype.kind in "biu":
            assert np.array_equal(a, b), (name, np.argwhere(a != b)[:5])
            continue
        fin = np.isfinite(a)
        assert np.array_equal(fin, np.isfinite(b)), name
        if not fin.any():
            continue
        scale = np.max(np.abs(a[fin]))
        err = np.max(np.abs(a[fin] - b[fin]))
        assert err <= RTOL_FIELD.get(name, RTOL) * scale + ATOL, f"{name}: max |fused - jax| = {err:.3g} of scale {scale:.3g}"


@pytest.mark.isa
def test_one_step_from_random_states_matches_the_jax_step_in_every_field(ec):
    _one_step_matches(ec, N_RANDOM)


def _specs():
    base = dict(v_tgt=(V,), seg_start=(0.0,), t_end=T_END, settle=SETTLE, rough_start=10.0, v_start=V)
    return [scenario.ScenarioSpec(label="flat", rough_seed=None, **base),
            scenario.ScenarioSpec(label="rough seed 101", rough_seed=101, **base)]


def _summary(m, j: int) -> dict:
    from optim import costs
    mm = jax.tree_util.tree_map(lambda x: x[0, j], m)
    th = costs.Thresholds(d_steady_max=1.0, min_steps=6)
    return {"fallen": bool(mm.fallen), "branch": int(costs.branch_w(mm, th)), "v_avg": float(mm.v_avg[0]),
            "step_len_mean": float(mm.step_len_mean[0]), "cost_of_transport": float(mm.cost_of_transport),
            "grf_peak": float(mm.grf_peak), "n_td": [int(x) for x in np.asarray(mm.n_td)]}


def _run(kernel: str) -> list[dict]:
    ec = st.EnvConsts.build(backend="planar", kernel=kernel)
    specs = _specs()
    cols = rollout.Columns.build(ec, specs, int(round(T_END / ec.dt)))
    n = len(specs)
    m = cols.evaluate(jnp.broadcast_to(_w(), (1, n, 64)), jnp.zeros((1, n, 5)))
    return [{"label": s.label, **_summary(m, j)} for j, s in enumerate(specs)]


def test_committed_runner_keeps_its_branch_and_measures_on_flat_and_rough_ground():
    ref = json.loads(REFERENCE.read_text())
    got = _run("fused")
    for r, g in zip(ref["columns"], got):
        assert r["label"] == g["label"]
        assert not g["fallen"] and g["branch"] == r["branch"], (g, r)
        for k, tol in MEAS_TOL.items():
            assert abs(g[k] - r[k]) <= tol, (g["label"], k, g[k], r[k])
        assert abs(g["cost_of_transport"] - r["cost_of_transport"]) <= C_E_RTOL * r["cost_of_transport"], (g, r)
        assert max(abs(a - b) for a, b in zip(g["n_td"], r["n_td"])) <= 1, (g, r)


def test_fused_evaluate_inside_jit_equals_the_direct_call_and_the_config_key_selects_it(tmp_path):
    from envs import fused
    from experiments.configs import config as cfg_mod
    ec = st.EnvConsts.build(backend="planar", kernel="fused")
    specs = _specs()
    cols = rollout.Columns.build(ec, specs, 300)
    w = jnp.broadcast_to(_w(), (2, 2, 64)) * jnp.asarray([1.0, 1.02])[:, None, None]
    dc = jnp.zeros((2, 2, 5))
    direct = fused.evaluate(ec, w, dc, cols.scen, cols.s0, 300)
    inside = jax.jit(lambda w, dc, c: c.evaluate(w, dc))(w, dc, cols)
    for a, b in zip(jax.tree_util.tree_leaves(direct), jax.tree_util.tree_leaves(inside)):
        assert np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
    assert not np.array_equal(np.asarray(direct.x_live[0]), np.asarray(direct.x_live[1]))
    p = tmp_path / "f.toml"
    p.write_text('name = "f"\nsearch = "w"\nv_tgt = [3.0]\nt_sim = 4.0\nbackend = "fused"\n')
    env = cfg_mod.load(p).env_kwargs()
    assert env["backend"] == "planar" and env["kernel"] == "fused"
    assert st.EnvConsts.build(**env) == ec
    with pytest.raises(ValueError, match="planar skeleton"):
        st.EnvConsts.build(backend="mjx", kernel="fused")


def write_reference() -> None:
    """The JAX step's measures of the runner on the two courses (run from the repository root)."""
    doc = {"what": "JAX step (kernel='jax', planar, float32) measures of results/paper/runner_3ms over 10 s; "
                   "tests/test_fused.py compares the fused kernel with them",
           "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "jax": jax.__version__, "command": "python tests/test_fused.py --write-reference",
           "columns": _run("jax")}
    REFERENCE.write_text(json.dumps(doc, indent=1) + "\n")
    print(json.dumps(doc, indent=1))


if __name__ == "__main__":
    if sys.argv[1:] == ["--write-reference"]:
        write_reference()
    else:
        sys.exit("usage: python tests/test_fused.py --write-reference")
