#!/usr/bin/env python
"""How far the muscles' own integration is from converged along one gait: each MTU driven open loop.

A stored w runs on flat ground on the default plant (dt 0.5 ms, 8 muscle substeps) and is recorded at every
step. Then each of the 18 MTUs is integrated alone (`neuromech.muscles.advance`, the plant's update) along
the recorded MTU lengths (linear in time within a step) and stimulations, with n = 8, 16, ..., N_REF
substeps per step, from the same start (static equilibrium at the recorded activation, 0.2 s before the
window). Against n = N_REF, per muscle: the bias of the step-mean force (the force whose impulse the skeleton
gets) over the window and its RMS, both over F_max, and the bias of the work the MTU does on the skeleton.
The last two columns are the candidate update `ce_velocity = "implicit_step"` of
`neuromech.muscles.advance` at n = 8. A closed-loop dt table (`benchmarks/dt_convergence.py`) says whether a gait's measures move with the substeps;
this says which muscle moves them.

    python benchmarks/muscle_substeps.py results/beyond/human_hold_grf1000_pb_gpu/best_w.json --v 3.0 \
        --md OUT.md --json OUT.json
"""
from __future__ import annotations

import argparse
import datetime
import json
import pathlib
import platform
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from envs import rollout, scenario, step as st  # noqa: E402
from neuromech import muscles, wparams  # noqa: E402
from neuromech.body import MUSCLES  # noqa: E402

NS = (8, 16, 32, 64)
N_REF = 256


def record(w: np.ndarray, v: float, t_end: float, dt: float):
    """Every step of one flat run on the default plant: (phi (n, 2, 3) rad, stim (n, 2, 9), done (n,))."""
    ec = st.EnvConsts.build(dt=dt, backend="planar")
    sc = scenario.make([v], t_end=t_end, settle=min(4.0, t_end / 2), v_start=v)
    n = int(round(t_end / dt))
    traj, _ = jax.jit(lambda w: rollout.record(ec, w, jnp.zeros(5), sc, n, 1))(jnp.asarray(w, jnp.float32))
    return ec, np.asarray(traj.phi), np.asarray(traj.stim), np.asarray(traj.done), np.asarray(traj.qvel)


def integrate(mc, l_mtu: np.ndarray, stim: np.ndarray, dt: float, n_sub: int, act0, lce0,
              ce_velocity: str = "end_state"):
    """Each MTU along l_mtu (n+1, 2, 9), step i from l_mtu[i] to l_mtu[i+1] under stim[i], by
    `muscles.advance` with `ce_velocity`: the step-mean force (n, 2, 9) N, as `envs.physics._advance_muscles`
    hands it to the skeleton, the CE velocity the last substep reports (n, 2, 9) in l_opt/s, what the sensors
    read (the swing reflexes' velocity terms), and the step's mean CE velocity (n, 2, 9) in l_opt/s."""
    h = dt / n_sub

    def one(ms, xs):
        l0, l1, s = xs

        def sub(k, c):
            ms, f, _ = c
            ms, mo = muscles.advance(mc, ms, s, l0 + (l1 - l0) * ((k + 1) / n_sub), h, ce_velocity)
            return ms, f + mo.f_mtu, mo.v_ce_norm

        ms, f, v_n = jax.lax.fori_loop(0, n_sub, sub, (ms, jnp.zeros_like(l0), jnp.zeros_like(l0)))
        return ms, (f / n_sub, v_n, ms.l_ce)

    ms0 = muscles.MuscleState(l_ce=lce0, act=act0)
    xs = (jnp.asarray(l_mtu[:-1]), jnp.asarray(l_mtu[1:]), jnp.asarray(stim))
    _, (f, v_n, l_ce) = jax.jit(lambda ms, xs: jax.lax.scan(one, ms, xs))(ms0, xs)
    l_ce = np.concatenate([np.asarray(lce0, np.float64)[None], np.asarray(l_ce, np.float64)])
    v_mean = np.diff(l_ce, axis=0) / dt / np.asarray(mc.l_opt, np.float64)  # the step's mean CE velocity
    return np.asarray(f, np.float64), np.asarray(v_n, np.float64), v_mean


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("w_json")
    p.add_argument("--v", type=float, default=3.0, help="target and start speed (m/s)")
    p.add_argument("--t", type=float, default=6.0, help="simulated time (s)")
    p.add_argument("--window", type=float, default=2.0, help="s compared, ending at --t")
    p.add_argument("--dt", type=float, default=0.5e-3)
    p.add_argument("--md", default=None)
    p.add_argument("--json", default=None)
    a = p.parse_args()
    jax.config.update("jax_enable_x64", False)
    w = wparams.load(a.w_json)
    ec, phi, stim, done, qvel = record(w, a.v, a.t, a.dt)
    if done.any():
        raise SystemExit(f"{a.w_json} fell at {np.argmax(done) * a.dt:.2f} s: no gait to integrate along")
    mc = ec.phys.mtu
    l_mtu = np.asarray(jax.vmap(lambda ph: muscles.mtu_length(mc, ph))(jnp.asarray(phi)))  # (n, 2, 9)
    n = len(phi)
    i0 = int(round((a.t - a.window - 0.2) / a.dt))  # the start, 0.2 s before the window
    iw = int(round((a.t - a.window) / a.dt)) - i0
    seg_l, seg_s = l_mtu[i0:], stim[i0 + 1:n]
    act0 = jnp.asarray(stim[i0])  # activation has followed the stimulation for 10 ms time constants
    lce0 = muscles.equilibrium_l_ce(mc, jnp.asarray(seg_l[0]), act0)
    ref, v_ref, vm_ref = (x[iw:] for x in integrate(mc, seg_l, seg_s, a.dt, N_REF, act0, lce0))
    # the work on the skeleton: -F dl_mtu (a shortening MTU under tension does positive work)
    dl = np.diff(seg_l, axis=0)[iw:]
    fmax = np.asarray(mc.f_max, np.float64)
    f_nw, v_nw, _ = (x[iw:] for x in integrate(mc, seg_l, seg_s, a.dt, NS[0], act0, lce0, "implicit_step"))
    nw_rms = np.sqrt(((v_nw - v_ref) ** 2).mean(axis=0))
    nw_bias = (f_nw - ref).mean(axis=0) / fmax
    t_win = a.window
    rows = []
    for ns in NS:
        f, v_n, vm = (x[iw:] for x in integrate(mc, seg_l, seg_s, a.dt, ns, act0, lce0))
        v_rms = np.sqrt(((v_n - v_ref) ** 2).mean(axis=0))
        vm_rms = np.sqrt(((vm - vm_ref) ** 2).mean(axis=0))
        bias = (f - ref).mean(axis=0) / fmax  # (2, 9)
        rms = np.sqrt(((f - ref) ** 2).mean(axis=0)) / fmax
        work = (-(f - ref) * dl).sum(axis=0) / t_win  # W, bias of the mean power
        for leg in range(2):
            for m, name in enumerate(MUSCLES):
                rows.append(dict(n_sub=ns, leg="rl"[leg], muscle=name, bias_fmax=float(bias[leg, m]),
                                 rms_fmax=float(rms[leg, m]), power_bias_W=float(work[leg, m]),
                                 v_rms=float(v_rms[leg, m]), v_ref_rms=float(np.sqrt((v_ref[:, leg, m] ** 2).mean())),
                                 v_mean_rms=float(vm_rms[leg, m]), newton_v_rms=float(nw_rms[leg, m]),
                                 newton_bias_fmax=float(nw_bias[leg, m]),
                                 mean_force_N=float(ref[:, leg, m].mean())))
    meta = dict(w=a.w_json, v=a.v, t=a.t, window=a.window, dt=a.dt, n_ref=N_REF,
                date=datetime.date.today().isoformat(), machine=f"{platform.machine()} CPU",
                jax=jax.__version__,
                command="python benchmarks/muscle_substeps.py " + " ".join(sys.argv[1:]))
    md = table(rows, meta)
    print(md)
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(dict(meta=meta, rows=rows), indent=1))
    if a.md:
        pathlib.Path(a.md).write_text(md)


def table(rows: list[dict], meta: dict) -> str:
    """One row per muscle (both legs' mean): force bias and RMS at each n, the power bias at n = 8."""
    by = {}
    for r in rows:
        by.setdefault((r["muscle"]), {}).setdefault(r["n_sub"], []).append(r)
    head = ("| muscle | mean force (N) | " + " | ".join(f"bias n={n} (% F_max)" for n in NS)
            + f" | RMS n={NS[0]} (% F_max) | power bias n={NS[0]} (W) | v_CE RMS (l_opt/s) | "
            + " | ".join(f"v_CE error RMS n={n} (l_opt/s)" for n in NS)
            + f" | step-mean v_CE error RMS n={NS[0]} (l_opt/s) | one Newton correction, n={NS[0]}: step v_CE error"
            " RMS (l_opt/s) | and force bias (% F_max) |")
    lines = [head, "|" + "---|" * (8 + 2 * len(NS))]
    for name in MUSCLES:
        d = by[name]
        mean = lambda n, k: float(np.mean([r[k] for r in d[n]]))  # noqa: E731
        lines.append(f"| {name} | {mean(NS[0], 'mean_force_N'):.0f} | "
                     + " | ".join(f"{100 * mean(n, 'bias_fmax'):+.3f}" for n in NS)
                     + f" | {100 * mean(NS[0], 'rms_fmax'):.3f} | {sum(r['power_bias_W'] for r in d[NS[0]]):+.2f}"
                     + f" | {mean(NS[0], 'v_ref_rms'):.3f} | " + " | ".join(f"{mean(n, 'v_rms'):.4f}" for n in NS)
                     + f" | {mean(NS[0], 'v_mean_rms'):.4f} | {mean(NS[0], 'newton_v_rms'):.4f}"
                     + f" | {100 * mean(NS[0], 'newton_bias_fmax'):+.3f} |")
    foot = (f"\nEach MTU alone along the recorded lengths and stimulations of `{meta['w']}` ({meta['v']} m/s, flat, "
            f"the last {meta['window']} s of {meta['t']} s, dt {meta['dt'] * 1e3:g} ms), n substeps per step against "
            f"n = {meta['n_ref']} (the plant's update, its end-of-step velocity); both legs' mean (the power bias: "
            "both legs' sum). The last two columns: `ce_velocity = \"implicit_step\"` of "
            f"`neuromech.muscles.advance`, a candidate update (one Newton correction per substep, the reported velocity "
            f"the step's own), not the default plant. {meta['date']}, {meta['machine']}, "
            f"jax {meta['jax']}, float32, `{meta['command']}`\n")
    return "\n".join(lines) + "\n" + foot


if __name__ == "__main__":
    main()
