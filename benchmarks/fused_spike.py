#!/usr/bin/env python
"""The technology spike of the fused kernel: two pieces of the step, numba against jitted JAX, same run.

Pieces (both from the fused kernel's own source, `envs.fused.body`, and the JAX modules they mirror):
  muscles: the 18 MTUs over one 0.5 ms plant step with 8 muscle substeps (`physics._advance_muscles`:
           activation, linearly implicit l_ce step, forces), the substep lengths from a given rate;
  implicit: the one-sided implicit solve of a loaded double stance (`implicit.step`, 4 active-set rounds,
           14 rows), mass matrix and rows given.
Each is run `--iters` times per member in a loop whose input changes every iteration (the JAX side is a
`lax.scan` of a vmapped call, the numba side a `prange` over members of a plain loop), and reported in
µs per member-iteration at each batch. Timing: median of 3 after a warm-up.

    python benchmarks/fused_spike.py --batches 64,192 --iters 200
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
import pathlib

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))


def _median(fn, n=3):
    fn()
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batches", default="64,192")
    ap.add_argument("--iters", type=int, default=200)
    a = ap.parse_args(argv)
    import jax
    import jax.numpy as jnp
    import numba
    import numpy as np
    from envs import physics, rollout, scenario, step as st
    from envs.fused import compile as fc, host
    from neuromech import implicit, muscles

    ec = st.EnvConsts.build(backend="planar")
    pc = ec.phys
    cf, ci = host.consts(ec)
    ns = fc.namespace(lambda f: numba.njit(f, **fc.device_options(f.__name__)))  # as compile.cpu builds them
    LCE, ACT, LMTU, LDOT, STIMM = (ns[k] for k in ("LCE", "ACT", "LMTU", "LDOT", "STIMM"))
    adv, consts, n_wk, n_wf = ns["advance_muscles"], ns["muscle_consts"], ns["N_WK"], ns["N_WF"]
    MM, RR, AN, BN, AT, BT, MU, JJ = (ns[k] for k in ("MM", "RR", "AN", "BN", "AT", "BT", "MU", "JJ"))
    imp, VN, n_wi = ns["implicit_step"], ns["VN"], ns["N_WI"]
    dt, n_sub = pc.dt, pc.muscle_substeps

    @numba.njit(parallel=True)
    def nb_muscles(cf, l_ce, act, stim, l_mtu, l_dot, iters):
        for b in numba.prange(l_ce.shape[0]):
            wk = np.zeros(n_wk)
            wf = np.zeros(n_wf, np.float32)
            consts(cf, wk, wf)
            for k in range(18):
                wk[LCE + k] = l_ce[b, k]
                wk[ACT + k] = act[b, k]
                wk[STIMM + k] = stim[b, k]
                wk[LDOT + k] = l_dot[b, k]
            for it in range(iters):
                for k in range(18):
                    wk[LMTU + k] = l_mtu[b, k] + 1e-4 * ((it % 7) - 3)
                adv(cf, n_sub, dt, STIMM, wk, wf)
            for k in range(18):
                l_ce[b, k] = wk[LCE + k]
                act[b, k] = wk[ACT + k]

    @numba.njit(parallel=True)
    def nb_implicit(mm, rr, an, bn, at, bt, mu, jj, v0, out, iters):
        for b in numba.prange(mm.shape[0]):
            wk = np.zeros(n_wk)
            wi = np.zeros(n_wi, np.int64)
            v = v0[b].copy()
            for i in range(81):
                wk[MM + i] = mm[b, i]
            for i in range(126):
                wk[JJ + i] = jj[b, i]
            for i in range(10):
                wk[AN + i] = an[b, i]
                wk[BN + i] = bn[b, i]
            for i in range(4):
                wk[AT + i] = at[b, i]
                wk[BT + i] = bt[b, i]
                wk[MU + i] = mu[b, i]
            for it in range(iters):
                for i in range(9):
                    wk[RR + i] = rr[b, i] * (1.0 + 1e-3 * ((it % 5) - 2))
                imp(wk, wi, v, dt, 4)
                for i in range(9):
                    v[i] = 0.5 * v[i] + 0.5 * wk[VN + i]
            out[b] = v

    # inputs from the committed runner's state 0.3 s into a run (mid stance)
    spec = scenario.ScenarioSpec("s", (3.0,), (0.0,), t_end=10.0, settle=4.0, rough_seed=None, rough_start=10.0)
    cols = rollout.Columns.build(ec, [spec], 0)
    sc = jax.tree_util.tree_map(lambda x: x[0], cols.scen)
    s = jax.tree_util.tree_map(lambda x: x[0], cols.s0)
    from neuromech import wparams
    w = jnp.asarray(wparams.load(pathlib.Path(__file__).resolve().parent.parent / "results/paper/runner_3ms/best_w.json"), jnp.float32)
    s, _ = jax.lax.scan(lambda c, _: (st.step(ec, w, jnp.zeros(5), sc, c), None), s, None, length=600)
    sd, _ = physics.sense(pc, s.phys, sc.terrain)
    rows, _ = physics._rows(pc, s.phys.qpos, sd)
    from neuromech import planar
    mass, bias = planar.mass_and_bias(pc.seg, s.phys.qpos, s.phys.qvel)
    l_dot = jax.jvp(lambda phi: muscles.mtu_length(pc.mtu, phi), (sd.phi,), (sd.rate,))[1]
    stim = jnp.full((2, 9), 0.3, jnp.float32)

    def jx_muscles_fn(iters):
        def one(ms, l_mtu, l_dot, stim):
            def body(c, it):
                lm = l_mtu + 1e-4 * ((it % 7) - 3).astype(jnp.float32)
                n = n_sub
                for k in range(n):
                    c, mo = muscles.advance(pc.mtu, c, stim, lm + ((k + 1) * dt / n) * l_dot, dt / n)
                return c, None
            return jax.lax.scan(body, ms, jnp.arange(iters))[0]
        return jax.jit(jax.vmap(one))

    def jx_implicit_fn(iters):
        def one(mass, r, v0, rows):
            def body(v, it):
                sol = implicit.step(mass, r * (1.0 + 1e-3 * ((it % 5) - 2)).astype(jnp.float32), v, rows, dt)
                return 0.5 * v + 0.5 * sol.qvel, None
            return jax.lax.scan(body, v0, jnp.arange(iters))[0]
        return jax.jit(jax.vmap(one))

    print(f"load average {__import__('os').getloadavg()}")
    print("| piece | batch | JAX µs/member-iter | numba µs/member-iter | ratio |")
    print("|---|---|---|---|---|")
    for B in [int(x) for x in a.batches.split(",")]:
        rep = lambda x: jnp.broadcast_to(x, (B,) + x.shape)  # noqa: E731
        ms = jax.tree_util.tree_map(rep, s.phys.mus)
        fj = jx_muscles_fn(a.iters)
        args = (ms, rep(sd.l_mtu), rep(l_dot), rep(stim))
        tj = _median(lambda: jax.block_until_ready(fj(*args)))
        l_ce = np.asarray(ms.l_ce, np.float64).reshape(B, 18)
        act = np.asarray(ms.act, np.float64).reshape(B, 18)
        st_ = np.asarray(rep(stim), np.float64).reshape(B, 18)
        lm = np.asarray(rep(sd.l_mtu), np.float64).reshape(B, 18)
        ld = np.asarray(rep(l_dot), np.float64).reshape(B, 18)
        tn = _median(lambda: nb_muscles(cf, l_ce.copy(), act.copy(), st_, lm, ld, a.iters))
        n = B * a.iters
        print(f"| muscles (18 MTUs x 8 substeps) | {B} | {tj / n * 1e6:.2f} | {tn / n * 1e6:.2f} | {tj / tn:.2f} |")
        fi = jx_implicit_fn(a.iters)
        r = jnp.zeros(9, jnp.float32) - bias
        argsi = (rep(mass), rep(r), rep(s.phys.qvel), jax.tree_util.tree_map(rep, rows))
        tj = _median(lambda: jax.block_until_ready(fi(*argsi)))
        f64 = lambda x, k: np.asarray(rep(x), np.float64).reshape(B, k)  # noqa: E731
        jac = jnp.concatenate([rows.jac_n, rows.jac_t])
        out = np.zeros((B, 9))
        tn = _median(lambda: nb_implicit(f64(mass, 81), f64(r, 9), f64(rows.a_n, 10), f64(rows.b_n, 10),
                                         f64(rows.a_t, 4), f64(rows.b_t, 4), f64(rows.mu, 4), f64(jac, 126),
                                         f64(s.phys.qvel, 9), out, a.iters))
        print(f"| implicit step (4 rounds, 14 rows) | {B} | {tj / n * 1e6:.2f} | {tn / n * 1e6:.2f} | {tj / tn:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
