#!/usr/bin/env python
"""Gait measures of one stored w at several step sizes: the dt-convergence table of docs/model.md.

One flat-ground run per dt (the same start, the same w), full-resolution recording, and from it:
v_avg over the window, step length and frequency, contact time, peak vertical GRF and its time in
stance, vertical impulse per stride over body weight times stride time, C_E and J (Eq. 2). Each
column is compared with the finest dt (the reference); the default dt of the model is the largest
whose measures all lie within TOL of it.

    python benchmarks/dt_convergence.py results/paper/staging/best_w.json --v 3.0 --t 10 --md out.md
    python benchmarks/dt_convergence.py results/paper/runner_3ms/best_w.json --rows 0.5:1:1,0.5:1:8,0.125:1:8

--rows lists dt_ms:plant_substeps:muscle_substeps in the table's order; the last row is the reference.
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

from envs import physics, rollout, scenario, step as st  # noqa: E402
from experiments.figures.human import MIN_STANCE  # noqa: E402  (a graze is not a stance, as Fig. 3's table)
from neuromech import wparams  # noqa: E402
from optim import costs  # noqa: E402

DTS_MS = (1.0, 0.5, 0.25, 0.125)
TOL = 0.02  # relative; issue "Physics you can trust": within 2 % of the finest step
KEYS = ("v_avg", "step_len", "step_freq", "contact_ms", "vgrf_peak_bw", "vgrf_peak_pct", "impulse_ratio",
        "c_e", "J")




def _stances(fz_leg: np.ndarray, dt: float, t0: float):
    """(start, end) sample indices of the complete stances (>= MIN_STANCE) of one leg after t0."""
    on = fz_leg > 0.0
    d = np.diff(on.astype(int))
    a = np.flatnonzero(d == 1) + 1
    b = np.flatnonzero(d == -1) + 1
    out = []
    for s in a[a * dt >= t0]:
        e = b[b > s]
        if len(e) and (e[0] - s) * dt >= MIN_STANCE:
            out.append((int(s), int(e[0])))
    return out


def measure(w: np.ndarray, v: float, t_end: float, settle: float, dt: float, backend: str,
            th: costs.Thresholds, substeps: int = 1, muscle_substeps: int = 1, ce_velocity: str = "end_state") -> dict:
    ec = st.EnvConsts.build(dt=dt, backend=backend, substeps=substeps, muscle_substeps=muscle_substeps,
                            ce_velocity=ce_velocity)
    sc = scenario.make([v], t_end=t_end, settle=settle, v_start=v)  # the running start at the target
    n = int(round(t_end / dt))
    traj, m = jax.jit(lambda w: rollout.record(ec, w, jnp.zeros(5), sc, n, 1))(jnp.asarray(w, jnp.float32))
    J, branch = costs.cost_and_branch("w", m, sc, th)
    weight = ec.phys.weight
    fz = np.asarray(traj.grf[..., 1], np.float64)  # (n, 2) per leg
    done = np.asarray(traj.done)
    contact, peaks, peak_pct, ratios = [], [], [], []
    for leg in range(2):
        for s, e in _stances(fz[:, leg], dt, settle):
            if done[e]:
                continue
            contact.append((e - s) * dt)
            k = int(np.argmax(fz[s:e, leg]))
            peaks.append(fz[s + k, leg] / weight)
            peak_pct.append(100.0 * k / (e - s))
        if leg == 0:  # strides from right touch-down to right touch-down
            tds = [s for s, _ in _stances(fz[:, 0], dt, settle)]
            total = fz.sum(axis=1)
            ratios = [total[a:b].sum() * dt / (weight * (b - a) * dt) for a, b in zip(tds[:-1], tds[1:])
                      if not done[b]]
    n_steps_win = int(np.sum(np.asarray(m.n_steps_win)))
    nan = float("nan")
    return {
        "dt_ms": dt * 1e3, "fallen": bool(m.fallen), "branch": int(branch), "J": float(J),
        "v_avg": float(m.v_avg[0]), "step_len": float(m.step_len_mean[0]),
        # v / step length, not steps counted in the window: a count moves in whole steps (1/6 s^-1 = 5 %)
        "step_freq": float(m.v_avg[0]) / float(m.step_len_mean[0]) if n_steps_win else nan,
        "contact_ms": 1e3 * float(np.mean(contact)) if contact else nan,
        "vgrf_peak_bw": float(np.mean(peaks)) if peaks else nan,
        "vgrf_peak_pct": float(np.mean(peak_pct)) if peak_pct else nan,
        "impulse_ratio": float(np.mean(ratios)) if ratios else nan,
        "c_e": float(m.cost_of_transport),
    }


def table(rows: list[dict]) -> str:
    ref = rows[-1]
    head = ("| dt (ms) | plant substeps | muscle substeps | branch | v_avg (m/s) | step length (m) | step freq (1/s) | contact (ms) | vGRF peak (BW) "
            "| peak at (% stance) | ∫F_z dt / (BW T) | C_E (J/(kg m)) | J |")
    lines = [head, "|" + "---|" * 13]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['dt_ms']:g} | {r.get('substeps', 1)} | {r.get('muscle_substeps', 1)} | {r['error']} |"
                         + " |" * 9)
            continue
        cells = [f"{r['dt_ms']:g}", str(r.get("substeps", 1)), str(r.get("muscle_substeps", 1)),
                 costs_branch_name(r["branch"])]
        for k in KEYS:
            rel = (r[k] - ref[k]) / abs(ref[k]) if ref.get(k) not in (None, 0.0) and np.isfinite(ref[k]) else float("nan")
            mark = "" if r is ref or not np.isfinite(rel) else f" ({100 * rel:+.1f} %)"
            cells.append(f"{r[k]:.3f}{mark}" if k != "contact_ms" else f"{r[k]:.1f}{mark}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def costs_branch_name(b: int) -> str:
    return {costs.SUCCESS: "success", costs.STEADY: "steady", costs.DOUBLE: "double stance",
            costs.NONSTEADY: "non-steady", costs.FALL: "fall"}.get(int(b), str(b))


def within(rows: list[dict], tol: float = TOL) -> list[float]:
    """The dts (ms) whose every measure is within tol of the finest one, and which did not fall."""
    ref = rows[-1]
    ok = []
    for r in rows:
        if "error" in r or r["fallen"] or r["branch"] != ref["branch"]:
            continue
        keys = [k for k in KEYS if k not in ("J", "vgrf_peak_pct") and np.isfinite(ref[k]) and ref[k] != 0]
        if all(abs(r[k] - ref[k]) <= tol * abs(ref[k]) for k in keys):
            ok.append(f"{r['dt_ms']:g}" + (f" x {r['substeps']} substeps" if r.get("substeps", 1) > 1 else "")
                      + f" ({r.get('muscle_substeps', 1)} muscle substeps)")
    return ok


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("w_json", help="a best_w.json")
    p.add_argument("--v", type=float, default=3.0, help="target speed (m/s), also the start speed")
    p.add_argument("--t", type=float, default=10.0, help="simulated time (s)")
    p.add_argument("--settle", type=float, default=4.0, help="s before the measuring window")
    p.add_argument("--dts", type=str, default=",".join(f"{d:g}" for d in DTS_MS), help="ms, comma list")
    p.add_argument("--backend", choices=("planar", "mjx"), default="planar")
    p.add_argument("--substeps", type=str, default="1", help="skeleton substeps per dt: one value, or one per dt")
    p.add_argument("--muscle-substeps", type=int, default=physics.MUSCLE_SUBSTEPS, help="muscle substeps (with --dts)")
    p.add_argument("--rows", type=str, default=None,
                   help="dt_ms:substeps:muscle_substeps,... in table order, the last the reference (overrides --dts)")
    p.add_argument("--ce-velocity", choices=physics.CE_VELOCITIES, default="end_state",
                   help="the CE velocity the muscles report (envs.physics.CE_VELOCITIES; docs/model.md)")
    p.add_argument("--md", type=str, default=None, help="write the table as markdown here")
    p.add_argument("--json", type=str, default=None, help="write the rows as JSON here")
    a = p.parse_args(argv)
    w = wparams.load(a.w_json)
    th = costs.Thresholds(d_steady_max=1.0, min_steps=4)
    rows = []
    if a.rows:
        spec = [tuple(x.split(":")) + ("1", "1")[: 3 - len(x.split(":"))] for x in a.rows.split(",")]
        plan = [(float(d), int(n), int(m)) for d, n, m in spec]
    else:
        dts = sorted((float(x) for x in a.dts.split(",")), reverse=True)
        subs = [int(x) for x in a.substeps.split(",")]
        subs = subs * len(dts) if len(subs) == 1 else subs
        plan = [(d, ns, a.muscle_substeps) for d, ns in zip(dts, subs)]
    for d, ns, nm in plan:
        try:
            r = measure(w, a.v, a.t, a.settle, d * 1e-3, a.backend, th, ns, nm, a.ce_velocity)
            r["substeps"], r["muscle_substeps"] = ns, nm
        except ValueError as e:  # e.g. a dt that does not divide the neural delays
            r = {"dt_ms": d, "substeps": ns, "muscle_substeps": nm, "error": str(e).split(";")[0]}
        rows.append(r)
        print(json.dumps(r), flush=True)
    good = within([r for r in rows])
    meta = (f"{datetime.date.today()}, {platform.machine()} CPU, jax {jax.__version__}, float32, "
            f"`python benchmarks/dt_convergence.py {' '.join(argv if argv is not None else sys.argv[1:])}`")
    text = (table(rows) + f"\n\nwithin {100 * TOL:g} % of dt = {rows[-1]['dt_ms']:g} ms on every measure "
            f"(J and the peak's timing excepted): dt = {', '.join(good) or 'none'} ms. {meta}\n")
    print(text)
    if a.md:
        pathlib.Path(a.md).write_text(text)
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
