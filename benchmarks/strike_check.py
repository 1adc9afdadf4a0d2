"""The touch-down force spike of a stored result, checked against the contact law and the body's momentum.

    python benchmarks/strike_check.py RESULT V_TGT [--t-end T] [--vnmax F1,F2,...] [--json OUT] [--fig OUT.png]
    python benchmarks/strike_check.py --figure-only OUT1.json [OUT2.json ...] --fig OUT.png

Records the result's stored best (search 0, or for a w result of several speeds the one nearest V_TGT) at
the constant command V_TGT m/s on flat ground for T s (--t-end, default 6) at its config's dt, every step
(stride 1), and over the stances that start after 2 s reports, per leg touch-down, then as median and range:

- the strike: which point (heel, ball) is loaded first and how many ms later the other one; the stance's
  spike (the largest force in its first 10 %: peak BW, ms after touch-down, width at half height, its end
  at the force's first local minimum after it, the trough), the active hump (the largest after that), the
  joint-stop and ankle muscle torques at the peak;
- per landing event (a point's first loading, to the next point's or to the spike's end): the point's
  velocity (x, z) and the foot's and shank's CoM velocity on the step before; peak, width, the point's and
  the leg's impulse; the impulse that stops the foot (m_foot |v_z|), foot and shank; the point's effective
  mass 1 / (J M⁻¹ Jᵀ) of its vertical row with every joint free, the ankle held, ankle and knee held, the
  leg held, and with the points already down held in x and z; the observed mass (the point's impulse over
  its vertical velocity change); for a second landing the plastic stop of all the foot's loaded points
  from the state before (the impulse W⁻¹ (−J v) on their vertical rows, or x and z rows) and the flat-foot
  mass 1ᵀ (J M⁻¹ Jᵀ)⁻¹ 1; a one-mass drop on the contact law (m ẍ = −k_n δ (1 − v_n/v_n,max) per point,
  no gravity, at 0.1 µs) at those masses and the point's speed: peak, time to peak, half width;
- the momentum check: the applied vertical force rebuilt step by step from the momentum change,
  M(q_k)(v_k+1 − v_k)/dt + bias(q_k, v_k) on the root's vertical slide (docs/model.md, one ground force),
  against the recorded one (largest difference, BW), and per event and over the strike ∫(F_z − BW) dt
  against the change of the body's vertical momentum (M v)[1];
- the force as it would be seen coarser: point samples every 1, 5, 10 ms (at the sampling phase that
  sees the most and at the one that sees the least), box means over 1, 5, 10 ms (largest over alignments),
  means over 1 % and 2 % bins of the gait cycle (touch-down to the next one of the same leg), and a
  zero-lag 4th-order Butterworth low-pass at 50 and 20 Hz: each one's largest value in the first 10 % of
  stance (where the spike is) and after it (the active hump), BW.

--vnmax 0.5,2: also records the same w with the contact law's v_n,max scaled by each factor
(`Body.contact.v_n_max`, passed to `EnvConsts.build`; the model's default is untouched) and reports its
v_avg, fall, spike peak and active hump. Prints a summary and writes everything as one JSON (--json);
--fig draws one stance's force at full resolution and in the coarser views (the JSON keeps that stance's
per-point force, so --figure-only draws several results' JSONs as one figure, one row each).
"""
from __future__ import annotations

import argparse
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
from scipy import signal

from envs import rollout, step
from envs.scenario import stack
from experiments.api import load_result
from neuromech import planar, skeleton
from neuromech.body import DEFAULT

WINDOW_FROM = 2.0  # s


def _record(res, v, t_end, vn_scale=1.0):
    search = 0
    if res.cfg.search == "w" and res.n_search > 1:
        search = min(range(res.n_search), key=lambda i: abs(res.cfg.speeds[i] - v))
    cfg = res.cfg
    kw = cfg.env_kwargs()
    body = kw.get("body", DEFAULT)
    if vn_scale != 1.0:
        body = dataclasses.replace(body, contact=dataclasses.replace(
            body.contact, v_n_max=body.contact.v_n_max * vn_scale))
    kw["body"] = body
    ec = step.EnvConsts.build(**kw)
    spec = res.scenario(v_tgt=v, t_end=t_end, settle=WINDOW_FROM)
    w, dc = res.params(spec, search)
    n = round(t_end / cfg.dt)
    n -= n % 100
    tr, m = rollout.record_columns(ec, jnp.asarray(w)[None], jnp.asarray(dc)[None], stack([spec]), n, 1)
    tr = jax.tree.map(lambda x: np.asarray(x[0]), tr)
    meas = dict(v_avg=float(m.v_avg[0, 0]), grf_peak_bw=float(m.grf_peak[0]), fallen=bool(m.fallen[0]))
    return ec, tr, meas


def _stances(fz, dt, t, min_ms=20.0):
    """(start, end) sample indices of each loaded interval of fz (n,) longer than min_ms, starting after
    WINDOW_FROM and ending before the record does."""
    on = fz > 0.0
    d = np.diff(on.astype(int))
    ups, downs = np.flatnonzero(d == 1) + 1, np.flatnonzero(d == -1) + 1
    out = []
    for a in ups:
        later = downs[downs > a]
        if len(later) and (later[0] - a) * dt * 1e3 >= min_ms and t[a] >= WINDOW_FROM:
            out.append((int(a), int(later[0])))
    return out


def _spike(f, dt):
    """peak index, end index (first local minimum after the peak), half-width samples of a stance's force
    f (from touch-down), the peak searched in the first 10 % of the stance."""
    n10 = max(3, len(f) // 10)
    ip = int(np.argmax(f[:n10]))
    ie = ip
    while ie + 1 < len(f) and f[ie + 1] <= f[ie]:
        ie += 1
    half = f[ip] / 2
    lo = ip
    while lo > 0 and f[lo - 1] >= half:
        lo -= 1
    hi = ip
    while hi + 1 < len(f) and f[hi + 1] >= half:
        hi += 1
    return ip, ie, hi - lo + 1


def _drop(m, v0, k, vmax, n_pts=1, dt=1e-7, t_max=0.05):
    """A mass m landing at v0 (m/s, down > 0) on n_pts points of the law F = n k δ (1 + v/vmax) (v down),
    no gravity: (peak N, ms to peak, half width ms, ms to 5 % of v0, impulse to then N s)."""
    x, v, t = 0.0, v0, 0.0
    ts, fs = [], []
    while t < t_max:
        f = n_pts * k * x * (1.0 + v / vmax) if x > 0 else 0.0
        f = max(f, 0.0)
        v -= f / m * dt
        x += v * dt
        t += dt
        ts.append(t)
        fs.append(f)
        if v < 0.05 * v0:
            break
    fs, ts = np.array(fs), np.array(ts)
    ip = int(np.argmax(fs))
    above = ts[fs >= fs[ip] / 2]
    return dict(peak_N=float(fs[ip]), t_peak_ms=float(ts[ip] * 1e3), half_width_ms=float((above[-1] - above[0]) * 1e3),
                t_stop_ms=float(t * 1e3), impulse_Ns=float(m * (v0 - v)))


def _coarse(f, cycle, dt, bw):
    """The force f (n,) N of one stance (from touch-down) and its cycle (touch-down to next, samples) in
    the coarser views: {view: (largest in the first 10 % of stance, largest after that) BW}."""
    n = len(f)
    n10 = max(3, n // 10)
    out = {"full": (f[:n10].max() / bw, f[n10:].max() / bw)}
    for ms in (1, 5, 10):
        s = max(1, round(ms * 1e-3 / dt))
        seen = []
        for ph in range(s):  # point samples every s steps, each sampling phase
            idx = np.arange(ph, n, s)
            a = f[idx[idx < n10]].max() if (idx < n10).any() else 0.0
            seen.append((a, f[idx[idx >= n10]].max()))
        seen.sort()
        out[f"sample_{ms}ms"] = (seen[-1][0] / bw, seen[-1][1] / bw)  # the luckiest phase
        out[f"sample_{ms}ms_unluckiest"] = (seen[0][0] / bw, seen[0][1] / bw)
        box = np.convolve(f, np.ones(s) / s, mode="valid")  # box means, every alignment
        out[f"mean_{ms}ms"] = (box[:n10].max() / bw, box[n10:].max() / bw)
    fc = np.zeros(cycle)
    fc[:n] = f[:cycle]
    for pct in (1, 2):
        edges = np.linspace(0, cycle, 100 // pct + 1).round().astype(int)
        means = np.array([fc[a:b].mean() for a, b in zip(edges[:-1], edges[1:])])
        cut = max(1, int(np.ceil(0.1 * n / cycle * len(means))))
        out[f"cycle_{pct}pct_bins"] = (means[:cut].max() / bw, means[cut:].max() / bw)
    for hz in (50, 20):
        b, a = signal.butter(4, hz, fs=1.0 / dt)
        pad = np.concatenate([np.zeros(n), f, np.zeros(n)])
        y = signal.filtfilt(b, a, pad)[n:2 * n]
        out[f"butter_{hz}hz"] = (y[:n10].max() / bw, y[n10:].max() / bw)
    return {k: [float(x) for x in v] for k, v in out.items()}


def _eff_mass(mass, jz, held):
    keep = [i for i in range(9) if i not in held]
    mm, j = mass[np.ix_(keep, keep)], jz[keep]
    return float(1.0 / (j @ np.linalg.solve(mm, j)))


def _summ(xs):
    a = np.asarray(xs, float)
    if a.size == 0:
        return None
    return dict(median=float(np.median(a)), min=float(a.min()), max=float(a.max()))


def _event(ctx, leg, a, i0, i1, p, landed):
    """One landing of a stance (stance start a): point p lands at sample a + i0, the event lasts to a + i1
    (the next landing, or the spike's end); `landed` the points already on the ground [(sample, point)]."""
    dt, bw, seg, cc = ctx["dt"], ctx["bw"], ctx["seg"], ctx["cc"]
    fpts, pts_v, com_v, jac, mass, p_z = (ctx[x] for x in ("fpts", "pts_v", "com_v", "jac", "mass", "p_z"))
    f = fpts[a + i0:a + i1, leg].sum(-1)
    i_pre = a + i0 - 1
    pidx = 2 * leg  # skeleton.points order: heel_r, ball_r, heel_l, ball_l
    hip, knee, ankle = 3 + 3 * leg, 4 + 3 * leg, 5 + 3 * leg
    mm, jz = mass[i_pre], jac[i_pre, pidx + p, 1]
    m_eff = dict(free=_eff_mass(mm, jz, []), ankle_held=_eff_mass(mm, jz, [ankle]),
                 ankle_knee_held=_eff_mass(mm, jz, [ankle, knee]), leg_held=_eff_mass(mm, jz, [ankle, knee, hip]))
    plastic = {}
    if landed:  # the points already down held in x and z (stiction on a loaded point)
        jc = np.concatenate([jac[i_pre, pidx + q] for _, q in landed])
        mi_j, mi_c = np.linalg.solve(mm, jz), np.linalg.solve(mm, jc.T)
        mob = jz @ mi_j - (jc @ mi_j) @ np.linalg.solve(jc @ mi_c, jc @ mi_j)
        m_eff["other_point_held"] = float(1.0 / mob)
        # the foot's points stopped together, a plastic (rigid) impact from the state before: the impulse
        # that brings the vertical rows (rows_z) or the x and z rows (rows_xz) of all its loaded points to rest
        idx = [pidx + q for _, q in landed] + [pidx + p]
        vq = ctx["v"][i_pre]
        for name, rows in (("rows_z", [jac[i_pre, i, 1][None] for i in idx]), ("rows_xz", [jac[i_pre, i] for i in idx])):
            jj = np.concatenate(rows)
            ww = jj @ np.linalg.solve(mm, jj.T)
            lam = np.linalg.solve(ww, -(jj @ vq))
            zsel = np.arange(len(jj)) % (1 if name == "rows_z" else 2) == (0 if name == "rows_z" else 1)
            plastic[name] = float(lam[zsel].sum())
        jz2 = np.stack([jac[i_pre, i, 1] for i in idx])
        plastic["m_flat"] = float(np.ones(len(idx)) @ np.linalg.solve(jz2 @ np.linalg.solve(mm, jz2.T), np.ones(len(idx))))
        plastic["v_equiv"] = plastic["rows_z"] / plastic["m_flat"]
        plastic["drop_flat"] = _drop(plastic["m_flat"], plastic["v_equiv"], cc.k_n, cc.v_n_max, n_pts=len(idx))
    v = pts_v[i_pre, pidx + p]
    vz, vz_end = -float(v[1]), -float(pts_v[a + i1 - 1, pidx + p, 1])
    ip = int(np.argmax(f))
    half = f[ip] / 2
    above = np.flatnonzero(f >= half)
    base = float(fpts[i_pre, leg].sum())
    imp_pt = float(fpts[a + i0:a + i1, leg, p].sum() * dt)
    imp_leg = float(f.sum() * dt)
    m_obs = imp_pt / max(1e-6, vz - vz_end)
    m_model = m_eff.get("other_point_held", m_eff["free"])
    cfoot, cshank = com_v[i_pre, 3 + 3 * leg], com_v[i_pre, 2 + 3 * leg]
    return dict(
        point=("heel", "ball")[p], i0=int(i0), i1=int(i1), onset_ms=float(i0 * dt * 1e3),
        duration_ms=float((i1 - i0) * dt * 1e3), v_point=[float(v[0]), float(v[1])],
        v_point_end_z=float(-vz_end), v_foot_com=[float(x) for x in cfoot], v_shank_com=[float(x) for x in cshank],
        peak_bw=float(f[ip] / bw), t_peak_ms=float(ip * dt * 1e3),
        half_width_ms=float((above[-1] - above[0] + 1) * dt * 1e3), base_bw=base / bw,
        point_impulse_Ns=imp_pt, leg_impulse_Ns=imp_leg, leg_excess_impulse_Ns=imp_leg - base * (i1 - i0) * dt,
        stop_foot_Ns=float(seg.m_foot * max(0.0, -cfoot[1])),
        stop_foot_shank_Ns=float(seg.m_foot * max(0.0, -cfoot[1]) + seg.m_shank * max(0.0, -cshank[1])),
        m_eff=m_eff, m_eff_observed=float(m_obs), stop_m_eff_Ns=float(m_model * vz),
        drop=dict(model_mass=_drop(m_model, vz, cc.k_n, cc.v_n_max), observed_mass=_drop(m_obs, vz, cc.k_n, cc.v_n_max)),
        plastic_stop=plastic, momentum_change_Ns=float(p_z[a + i1 - 1] - p_z[i_pre]),
        impulse_minus_weight_Ns=float((fpts[a + i0:a + i1].sum(axis=(1, 2)) - bw).sum() * dt))


def analyse(ec, tr, verbose=True):
    seg, dt, bw = ec.body.seg, ec.dt, ec.phys.weight
    cc = ec.body.contact
    q, v, t = tr.qpos.astype(np.float64), tr.qvel.astype(np.float64), tr.t
    fpts = tr.grf_pts[..., 1].astype(np.float64)  # (n, leg, [heel, ball]) N
    f_leg = fpts.sum(-1)
    pts_v = np.asarray(jax.vmap(lambda a, b: jax.jvp(lambda x: skeleton.points(seg, x), (a,), (b,))[1])(
        jnp.asarray(q), jnp.asarray(v)))
    com_v = np.asarray(jax.vmap(lambda a, b: jax.jvp(lambda x: planar.com_positions(seg, x), (a,), (b,))[1])(
        jnp.asarray(q), jnp.asarray(v)))
    jac = np.asarray(jax.vmap(lambda a: skeleton.point_jacobian(seg, a))(jnp.asarray(q)))
    mass, bias = jax.vmap(lambda a, b: planar.mass_and_bias(seg, a, b))(jnp.asarray(q), jnp.asarray(v))
    mass, bias = np.asarray(mass), np.asarray(bias)
    # applied vertical force of the step k -> k+1 (recorded in sample k+1), from the momentum change
    rebuilt = np.einsum("nj,nj->n", mass[:-1, 1], (v[1:] - v[:-1]) / dt) + bias[:-1, 1]
    recorded = fpts[1:].sum(axis=(1, 2))
    p_z = np.einsum("nj,nj->n", mass[:, 1], v)
    ok = t[1:] >= WINDOW_FROM
    ctx = dict(dt=dt, bw=bw, seg=seg, cc=cc, v=v, fpts=fpts, pts_v=pts_v, com_v=com_v, jac=jac, mass=mass, p_z=p_z)
    rows = []
    for leg in range(2):
        st = _stances(f_leg[:, leg], dt, t)
        for k, (a, b) in enumerate(st):
            f = f_leg[a:b, leg]
            ups = np.flatnonzero(np.diff((f_leg[:, leg] > 0).astype(int)) == 1) + 1
            nxt = int(ups[ups > b][0]) if (ups > b).any() else None
            ip, ie, hw = _spike(f, dt)
            first = [int(np.flatnonzero(fpts[a:b, leg, p] > 0)[0]) if (fpts[a:b, leg, p] > 0).any() else None
                     for p in (0, 1)]
            order = sorted((x, p) for p, x in enumerate(first) if x is not None)  # [(sample, point)] by landing
            events = []
            for j, (i0, p) in enumerate(order):  # one event per landing: to the next landing, or to the
                if j + 1 < len(order):           # spike's end (or the end of its own spike, if later)
                    i1 = order[j + 1][0]
                else:
                    i1 = ie + 1 if ie + 1 > i0 else i0 + _spike(f[i0:], dt)[1] + 1
                if i1 > i0:
                    events.append(_event(ctx, leg, a, i0, i1, p, order[:j]))
            row = dict(
                leg="rl"[leg], t_td=float(t[a]), stance_ms=float((b - a) * dt * 1e3),
                first_point=("heel", "ball")[order[0][1]],
                other_after_ms=(float((order[1][0] - order[0][0]) * dt * 1e3) if len(order) > 1 else None),
                peak_bw=float(f[ip] / bw), t_peak_ms=float(ip * dt * 1e3), half_width_ms=float(hw * dt * 1e3),
                spike_end_ms=float(ie * dt * 1e3), trough_bw=float(f[ie] / bw),
                active_hump_bw=float(f[ie:].max() / bw),
                peak_event=next((j for j, e in enumerate(events) if e["i0"] <= ip < e["i1"]), None),
                ankle_deg_at_peak=float(np.degrees(tr.phi[a + ip, leg, 2])),
                ankle_stop_Nm_at_peak=float(tr.tau_lim[a + ip, leg, 2]),
                ankle_muscle_Nm_at_peak=float(tr.tau[a + ip, leg, 2]),
                knee_stop_Nm_at_peak=float(tr.tau_lim[a + ip, leg, 1]),
                strike_momentum_change_Ns=float(p_z[a + ie] - p_z[a - 1]),
                strike_impulse_minus_weight_Ns=float((fpts[a:a + ie + 1].sum(axis=(1, 2)) - bw).sum() * dt),
                events=events,
                coarse=(_coarse(f, nxt - a, dt, bw) if nxt is not None else None))
            rows.append(row)
    rows.sort(key=lambda r: r["t_td"])
    keys = ["peak_bw", "t_peak_ms", "half_width_ms", "spike_end_ms", "trough_bw", "active_hump_bw",
            "ankle_deg_at_peak", "ankle_stop_Nm_at_peak", "ankle_muscle_Nm_at_peak", "knee_stop_Nm_at_peak",
            "strike_momentum_change_Ns", "strike_impulse_minus_weight_Ns"]
    summ = {k: _summ([r[k] for r in rows]) for k in keys}
    summ["other_after_ms"] = _summ([r["other_after_ms"] for r in rows if r["other_after_ms"] is not None])
    summ["first_points"] = {s: sum(r["first_point"] == s for r in rows) for s in ("heel", "ball")}
    summ["peak_in_event"] = {str(j): sum(r["peak_event"] == j for r in rows) for j in range(2)}
    n_ev = max(len(r["events"]) for r in rows)
    ev_summ = []
    for j in range(n_ev):
        evs = [r["events"][j] for r in rows if len(r["events"]) > j]
        es = {"point": {s: sum(e["point"] == s for e in evs) for s in ("heel", "ball")}}
        for key in evs[0]:
            if key in ("point", "i0", "i1"):
                continue
            if isinstance(evs[0][key], dict):
                for k2 in max((e[key] for e in evs), key=len):
                    e0 = next(e for e in evs if k2 in e[key])
                    if isinstance(e0[key][k2], dict):
                        for k3 in e0[key][k2]:
                            es[f"{key}_{k2}_{k3}"] = _summ([e[key][k2][k3] for e in evs if k2 in e[key]])
                    else:
                        es[f"{key}_{k2}"] = _summ([e[key][k2] for e in evs if k2 in e[key]])
            elif isinstance(evs[0][key], list):
                for i, c in enumerate("xz"):
                    es[f"{key}_{c}"] = _summ([e[key][i] for e in evs])
            else:
                es[key] = _summ([e[key] for e in evs])
        ev_summ.append(es)
    summ["events"] = ev_summ
    coarse = [r["coarse"] for r in rows if r["coarse"]]
    summ["coarse_median"] = {k: [float(np.median([c[k][i] for c in coarse])) for i in (0, 1)] for k in coarse[0]}
    summ["rebuilt_minus_recorded_max_bw"] = float(np.abs(rebuilt[ok] - recorded[ok]).max() / bw)
    summ["n_stances"] = len(rows)
    trace = _trace(tr, dt, bw, rows)
    if verbose:
        for k, s in summ.items():
            if k == "events":
                for j, es in enumerate(s):
                    print(f"  event {j}:")
                    for k2, s2 in es.items():
                        print(f"    {k2}: {s2}")
            else:
                print(f"  {k}: {s}")
    return dict(summary=summ, stances=rows, trace=trace)


def _trace(tr, dt, bw, rows):
    """The force of the first stance with a complete cycle, every step from 10 ms before touch-down to
    the next touch-down of that leg: leg total and per point (BW), for the figure."""
    r = next(s for s in rows if s["coarse"])
    leg = "rl".index(r["leg"])
    a = int(np.argmin(np.abs(tr.t - r["t_td"])))
    nxt = next(s for s in rows if s["leg"] == r["leg"] and s["t_td"] > r["t_td"])
    b = int(np.argmin(np.abs(tr.t - nxt["t_td"])))
    pre = round(0.01 / dt)
    f = tr.grf_pts[a - pre:b, leg, :, 1].astype(np.float64) / bw
    return dict(leg=r["leg"], t_td=r["t_td"], first_point=r["first_point"], dt=dt, pre=pre, cycle=b - a,
                stance=round(r["stance_ms"] * 1e-3 / dt), heel_bw=[round(x, 5) for x in f[:, 0]],
                ball_bw=[round(x, 5) for x in f[:, 1]])


def figure(reports, path):
    """One row per report (a JSON of this script): the traced stance in full and its first 40 ms, at every
    step and in the coarser views."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(len(reports), 2, figsize=(12, 3.3 * len(reports)), squeeze=False)
    for rep, (ax0, ax1) in zip(reports, axes):
        tc = rep["trace"]
        dt, pre, cyc = tc["dt"], tc["pre"], tc["cycle"]
        heel, ball = np.array(tc["heel_bw"]), np.array(tc["ball_bw"])
        f = heel + ball
        tm = (np.arange(len(f)) - pre) * dt * 1e3
        fc = f[pre:pre + cyc]
        edges = np.linspace(0, cyc, 101).round().astype(int)
        bins = np.array([fc[x:y].mean() for x, y in zip(edges[:-1], edges[1:])])
        b_, a_ = signal.butter(4, 20, fs=1.0 / dt)
        pad = len(f)
        low = signal.filtfilt(b_, a_, np.concatenate([np.zeros(pad), f, np.zeros(pad)]))[pad:2 * pad]
        s5 = round(5e-3 / dt)
        box = np.convolve(f, np.ones(s5) / s5, mode="same")
        for ax, lim in ((ax0, (-5, tc["stance"] * dt * 1e3 + 5)), (ax1, (-2, 40))):
            ax.plot(tm, f, "k", lw=1.3, label=f"leg total, every step (dt {dt * 1e3:g} ms)")
            if ax is ax1:
                ax.plot(tm, heel, color="0.5", lw=0.8, ls="--", label="heel point")
                ax.plot(tm, ball, color="0.5", lw=0.8, ls=":", label="ball point")
            for ms, c in ((5, "tab:blue"), (10, "tab:cyan")):
                s = round(ms * 1e-3 / dt)
                ax.step(tm[pre::s], f[pre::s], where="post", color=c, lw=1, label=f"sampled every {ms} ms")
            ax.plot(tm, box, color="tab:orange", lw=1, label="5 ms moving mean")
            ax.step(tm[pre + edges[:-1]], bins, where="post", color="tab:red", lw=1.3,
                    label="means over 1 % of the gait cycle")
            ax.plot(tm, low, color="tab:green", lw=1, label="20 Hz low-pass (4th order, zero lag)")
            ax.set_xlim(*lim)
            ax.set_xlabel("ms from touch-down")
            ax.set_ylabel("vertical GRF (BW)")
            ax.grid(alpha=0.3)
        name = rep["result"].rstrip("/").split("/")[-1]
        ax0.set_title(f"{name}: a stance ({tc['leg']} leg, touch-down {tc['t_td']:.3f} s, {tc['first_point']} first)",
                      fontsize=9)
        ax1.set_title("its first 40 ms", fontsize=9)
        ax0.axhline(2.4, color="grey", ls=":", lw=1)
        ax0.text(ax0.get_xlim()[1], 2.45, "human active peak 2.4 BW", ha="right",
                 va="bottom", fontsize=7, color="grey")
    axes[0, 1].legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("result", help="a result folder, or with --figure-only the JSONs of earlier runs")
    ap.add_argument("more", nargs="*", help="with --figure-only: more JSONs")
    ap.add_argument("--figure-only", action="store_true")
    ap.add_argument("--t-end", type=float, default=6.0)
    ap.add_argument("--vnmax", default="")
    ap.add_argument("--json")
    ap.add_argument("--fig")
    args = ap.parse_args(argv)
    if args.figure_only:
        figure([json.load(open(p)) for p in [args.result, *args.more]], args.fig)
        return None
    args.v_tgt = float(args.more[0])
    res = load_result(args.result)
    ec, tr, meas = _record(res, args.v_tgt, args.t_end)
    print(args.result, meas, flush=True)
    out = dict(result=args.result, v_tgt=args.v_tgt, t_end=args.t_end, dt=ec.dt, weight_N=ec.phys.weight,
               k_n=ec.body.contact.k_n, v_n_max=ec.body.contact.v_n_max, measures=meas, **analyse(ec, tr))
    out["vnmax_scaled"] = {}
    for fac in [float(x) for x in args.vnmax.split(",") if x]:
        ec2, tr2, meas2 = _record(res, args.v_tgt, args.t_end, fac)
        print(f"v_n,max x {fac}", meas2, flush=True)
        rep = analyse(ec2, tr2, verbose=False)["summary"] if not meas2["fallen"] else None
        if rep:
            rep.pop("coarse_median", None)
        out["vnmax_scaled"][str(fac)] = dict(v_n_max=ec2.body.contact.v_n_max, measures=meas2, summary=rep)
        if rep:
            print({k: rep[k] for k in ("peak_bw", "t_peak_ms", "active_hump_bw", "half_width_ms")}, flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    if args.fig:
        figure([out], args.fig)
    return out


if __name__ == "__main__":
    main()
