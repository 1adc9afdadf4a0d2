"""The model side of the human-gait study (docs/human_gait.md): what the plant's numbers do on a HUMAN
running cycle, with no search and no rollout.

Three read-outs, each a pure function of `neuromech.body.DEFAULT` and the Hamner & Delp 2013 mean joint
curves at 3 m/s (`experiments/data/human_running.json`):
  * `operating_ranges`: each MTU's CE length l_CE/l_opt along the human cycle (tendon at slack length plus
    the strain of a force `f_frac` F_max), its force-length factor f_L, the cycle share with f_L < 0.5, and
    the passive (PE) joint torques it would exert;
  * `stop_contact`: the share of the human cycle beyond each soft joint stop;
  * `sensor_maps`: how well the controller's linear fibre-length maps (facts §5.1, NT-ctrl constants fitted
    on Song's model) read the leg angle alpha, the knee and the hip angle of THIS geometry along the human
    swing: bias and slope of the angle the map implies against the true one.

    python -m experiments.beyond.human_audit [--json OUT.json] [--fig OUT.png]

Angle conventions (human -> model inner angles): phi_h = 180 deg - hip flexion (hip flexion is the thigh
on the pelvis in OpenSim; the model's HAT carries the pelvis), phi_k = 180 deg - knee flexion,
phi_a = 90 deg - ankle dorsiflexion (OpenSim 0 = foot perpendicular to the shank; the model's 90 deg puts the
sole perpendicular to the shank, `neuromech.skeleton`).
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from neuromech.body import DEFAULT, DEG, MUSCLES, Body, with_ankle_reference

EPS_REF = DEFAULT.mus.eps_ref


# The facts sheet's numbers (shared/reference/model_facts.md; S14 = Song 2014, G06 = Geyer 2006), typed in
# here as the reference the plant is checked against: (section, name, value, unit).
_M = ("HFL", "GLU", "HAM", "RF", "VAS", "BFSH", "GAS", "SOL", "TA")
FACTS = (
    [("§1.1", "m_hat", 53.5, "kg"), ("§1.1", "i_hat", 2.5, "kg m^2 (S14; G06 3.0)"), ("§1.1", "hat_com", 0.35, "m"),
     ("§1.1", "m_thigh", 8.5, "kg"), ("§1.1", "i_thigh", 0.15, "kg m^2"), ("§1.1", "l_thigh", 0.46, "m (S14)"),
     ("§1.1", "thigh_com_from_distal", 0.28, "m"), ("§1.1", "m_shank", 3.5, "kg"), ("§1.1", "i_shank", 0.05, "kg m^2"),
     ("§1.1", "l_shank", 0.46, "m (S14)"), ("§1.1", "shank_com_from_distal", 0.28, "m"), ("§1.1", "m_foot", 1.25, "kg"),
     ("§1.1", "i_foot", 0.005, "kg m^2"), ("§1.1", "ankle_height", 0.08, "m (S14)"),
     ("§1.3", "ankle_lo", 70.0, "deg"), ("§1.3", "ankle_hi", 130.0, "deg"), ("§1.3", "knee_hi", 175.0, "deg"),
     ("§1.3", "hip_hi", 230.0, "deg"), ("§3", "k_n", 78480.0, "N/m"), ("§3", "k_t", 7848.0, "N/m"),
     ("§3", "v_n_max", 0.03, "m/s"), ("§3", "mu_slide", 0.8, "1"), ("§3", "mu_stick", 0.9, "1"),
     ("§4", "delay_short", 0.0025, "s"), ("§4", "delay_mid", 0.005, "s"), ("§4", "delay_long", 0.010, "s")]
    + [("§2.1", f"f_max {m}", v, "N") for m, v in zip(_M, (2000, 1500, 3000, 1200, 6000, 350, 1500, 4000, 800))]
    + [("§2.1", f"l_opt {m}", v, "m") for m, v in zip(_M, (0.11, 0.11, 0.10, 0.08, 0.08, 0.12, 0.05, 0.04, 0.06))]
    + [("§2.1", f"l_slack {m}", v, "m") for m, v in zip(_M, (0.10, 0.13, 0.31, 0.35, 0.23, 0.10, 0.40, 0.26, 0.24))]
    + [("§2.1", f"v_max {m}", v, "l_opt/s") for m, v in zip(_M, (12, 12, 12, 12, 12, 12, 12, 6, 12))]
    + [("§2.3", f"phi_ref {m}@{j}", v, "deg") for m, j, v in (
        ("HFL", "hip", 160), ("GLU", "hip", 120), ("HAM", "hip", 150), ("HAM", "knee", 180), ("RF", "hip", 170),
        ("RF", "knee", 125), ("VAS", "knee", 120), ("BFSH", "knee", 160), ("GAS", "knee", 165), ("GAS", "ankle", 80),
        ("SOL", "ankle", 90), ("TA", "ankle", 110))]
    + [("§2.3", f"r_max {m}@{j}", v, "m") for m, j, v in (
        ("HFL", "hip", 0.08), ("GLU", "hip", 0.08), ("HAM", "hip", 0.08), ("HAM", "knee", 0.05), ("RF", "hip", 0.08),
        ("RF", "knee", 0.06), ("VAS", "knee", 0.06), ("BFSH", "knee", 0.04), ("GAS", "knee", 0.05),
        ("GAS", "ankle", 0.06), ("SOL", "ankle", 0.06), ("TA", "ankle", 0.04))]
    + [("§2.3", f"rho {m}@{j}", v, "1") for m, j, v in (
        ("HFL", "hip", 0.5), ("GLU", "hip", 0.5), ("HAM", "hip", 0.5), ("HAM", "knee", 0.5), ("RF", "hip", 0.3),
        ("RF", "knee", 0.5), ("VAS", "knee", 0.6), ("BFSH", "knee", 0.7), ("GAS", "knee", 0.7), ("GAS", "ankle", 0.7),
        ("SOL", "ankle", 0.5), ("TA", "ankle", 0.7))]
)


def ours(body: Body, name: str) -> float:
    """The plant's value of a FACTS entry, in the facts' unit."""
    seg, lim, con, dl, t = body.seg, body.limits, body.contact, body.delays, body.mtu
    if hasattr(seg, name):
        return float(getattr(seg, name))
    if hasattr(lim, name) and name != "c":
        return float(getattr(lim, name)) / DEG
    if hasattr(con, name):
        return float(getattr(con, name))
    if name.startswith("delay_"):
        return float(getattr(dl, name[6:]))
    field, mj = name.split(" ")
    m, _, j = mj.partition("@")
    i = MUSCLES.index(m)
    if not j:
        return float(getattr(t, field)[i])
    k = ("hip", "knee", "ankle").index(j)
    return float({"phi_ref": t.phi_ref_deg, "r_max": t.r_max, "rho": t.rho}[field][i, k])


def facts_identity(body: Body = DEFAULT) -> list[dict]:
    """Every FACTS entry beside the plant's value: section, name, ours, facts, unit, same (rel. 1e-9)."""
    return [dict(section=sec, name=n, ours=ours(body, n), facts=float(v), unit=u,
                 same=bool(math.isclose(ours(body, n), float(v), rel_tol=1e-9, abs_tol=1e-12)))
            for sec, n, v, u in FACTS]


def human_cycle(speed: float = 3.0) -> dict:
    """Mean human joint curves (deg, model inner angles) over the gait cycle x_pct (0-100 %)."""
    from experiments.figures import human
    c = {q: human.curve(q, speed) for q in ("hip_angle", "knee_angle", "ankle_angle")}
    x = np.asarray(c["hip_angle"]["x_pct"], float)
    return dict(x_pct=x, phi_h=180.0 - np.asarray(c["hip_angle"]["mean"]),
                phi_k=180.0 - np.asarray(c["knee_angle"]["mean"]),
                phi_a=90.0 - np.asarray(c["ankle_angle"]["mean"]))


def _geometry(body: Body, phi_deg: np.ndarray):
    """(n, 9) MTU lengths (m) and (n, 9, 3) moment arms (m) at inner angles phi_deg (n, 3) [hip, knee, ankle]."""
    t = body.mtu
    p = phi_deg[:, None, :] * DEG
    s, var = t.s, t.r_min > 0
    s1 = np.where(var, s, 1.0)
    phi_max, phi_ref = t.phi_max_deg * DEG, t.phi_ref_deg * DEG
    r = np.where(var, t.r_max * np.cos(s1 * (p - phi_max)), t.r_max)
    integ = np.where(var, (t.r_max / s1) * (np.sin(s1 * (p - phi_max)) - np.sin(s1 * (phi_ref - phi_max))),
                     t.r_max * (p - phi_ref))
    l_mtu = t.l_opt + t.l_slack + np.sum(-t.a * t.rho * integ, axis=-1)  # facts §2.3
    return l_mtu, r


def operating_ranges(body: Body = DEFAULT, cyc: dict | None = None, f_frac: float = 0.3) -> dict:
    """Per muscle over the human cycle: l_CE/l_opt min/max, f_L min, share of the cycle with f_L < 0.5, the
    largest passive torque of the PE at each joint (N m), with the tendon carrying f_frac F_max."""
    cyc = human_cycle() if cyc is None else cyc
    phi = np.stack([cyc["phi_h"], cyc["phi_k"], cyc["phi_a"]], -1)
    l_mtu, r = _geometry(body, phi)
    t, m = body.mtu, body.mus
    l_se = t.l_slack * (1.0 + EPS_REF * math.sqrt(f_frac))  # f_SE = ((l/l_s - 1)/eps)^2 = f_frac
    l_n = (l_mtu - l_se) / t.l_opt
    f_l = np.exp(np.log(m.c) * np.abs((l_n - 1.0) / m.w) ** 3)
    # passive force at slack tendon: the PE, once the CE passes l_opt (facts §2.4); torque a r F
    l_n0 = (l_mtu - t.l_slack) / t.l_opt
    f_pe = np.square(np.clip((l_n0 - 1.0) / m.w, 0.0, None)) * t.f_max
    tau_pe = t.a[None] * r * f_pe[..., None]  # (n, 9, 3)
    out = {}
    for i, name in enumerate(MUSCLES):
        out[name] = dict(l_min=float(l_n[:, i].min()), l_max=float(l_n[:, i].max()),
                         f_l_min=float(f_l[:, i].min()), weak_share=float(np.mean(f_l[:, i] < 0.5)),
                         pe_force_max=float(f_pe[:, i].max()),
                         tau_pe_max={j: float(np.abs(tau_pe[:, i, k]).max()) for k, j in enumerate(("hip", "knee", "ankle"))})
    out["_joint_pe"] = {j: dict(max_abs=float(np.abs(tau_pe[..., k].sum(1)).max()),
                                at_pct=float(cyc["x_pct"][np.argmax(np.abs(tau_pe[..., k].sum(1)))]))
                        for k, j in enumerate(("hip", "knee", "ankle"))}
    return out


def stop_contact(body: Body = DEFAULT, cyc: dict | None = None) -> dict:
    """Share of the human cycle (and the largest depth, deg) beyond each soft joint stop (facts §1.3)."""
    cyc = human_cycle() if cyc is None else cyc
    L = body.limits
    rows = {"ankle dorsiflexion (phi_a < %.0f deg)" % (L.ankle_lo / DEG): L.ankle_lo / DEG - cyc["phi_a"],
            "ankle plantarflexion (phi_a > %.0f deg)" % (L.ankle_hi / DEG): cyc["phi_a"] - L.ankle_hi / DEG,
            "knee hyperextension (phi_k > %.0f deg)" % (L.knee_hi / DEG): cyc["phi_k"] - L.knee_hi / DEG,
            "hip hyperextension (phi_h > %.0f deg)" % (L.hip_hi / DEG): cyc["phi_h"] - L.hip_hi / DEG}
    return {k: dict(share=float(np.mean(v > 0)), depth_deg=float(max(v.max(), 0.0))) for k, v in rows.items()}


def sensor_maps(body: Body = DEFAULT, cyc: dict | None = None, swing_from_pct: float = 40.0) -> dict:
    """The controller's linear length maps (facts §5.1) against this geometry along the human swing
    (cycle share >= swing_from_pct; stance ends at 39 % at 3 m/s), slack tendon: the angle each map implies
    from l_CE/l_opt minus the true angle (deg: mean, min, max) and the fitted slope (1 = exact)."""
    cyc = human_cycle() if cyc is None else cyc
    sw = cyc["x_pct"] >= swing_from_pct
    phi = np.stack([cyc["phi_h"][sw], cyc["phi_k"][sw], cyc["phi_a"][sw]], -1)
    l_mtu, _ = _geometry(body, phi)
    return _map_errors(_map_readings(body, (l_mtu - body.mtu.l_slack) / body.mtu.l_opt, phi[:, 0] * DEG,
                                     phi[:, 1] * DEG))


def _map_readings(body: Body, l_n: np.ndarray, phi_h: np.ndarray, phi_k: np.ndarray) -> dict:
    """{map name: (true angle rad, the angle the map implies from l_n rad)} of the §5.1 length maps, from
    fibre lengths l_n (n, 9) in l_opt at the inner angles phi_h, phi_k (n,) rad; alpha = phi_h - phi_k / 2
    (trunk frame, equal thigh and shank)."""
    from neuromech.reflex import CtrlConsts
    cc = CtrlConsts.from_body(body, 5e-4)
    g = lambda x: float(np.asarray(x))  # noqa: E731
    alpha = phi_h - phi_k / 2
    i = {m: MUSCLES.index(m) for m in MUSCLES}
    return {
        "alpha from l_RF (M6 HFL, Sw2 end)": (alpha, g(cc.alpha_ref_RF) + (l_n[:, i["RF"]] - 1) / g(cc.k_RF)),
        "alpha from l_HAM (M6 GLU, M9, Sw3)": (alpha, g(cc.alpha_ref_HAM) - (l_n[:, i["HAM"]] - 1) / g(cc.k_HAM)),
        "phi_k from l_BFSH (Sw1 end)": (phi_k, g(cc.phi_ref_BFSH) + (l_n[:, i["BFSH"]] - 1) / g(cc.k_BFSH)),
        "phi_h from l_HFL (M10)": (phi_h, g(cc.phi_ref_HFL) + (l_n[:, i["HFL"]] - 1) / g(cc.k_HFL)),
        "phi_h from l_GLU (M10)": (phi_h, g(cc.phi_ref_GLU) - (l_n[:, i["GLU"]] - 1) / g(cc.k_GLU)),
    }


def _map_errors(readings: dict) -> dict:
    """Per map of `_map_readings`: the implied minus the true angle (deg: mean, min, max) and the fitted
    slope of implied on true (1 = exact)."""
    out = {}
    for name, (true, est) in readings.items():
        err = (est - true) / DEG
        out[name] = dict(bias_mean_deg=float(err.mean()), bias_min_deg=float(err.min()),
                         bias_max_deg=float(err.max()), slope=float(np.polyfit(true, est, 1)[0]))
    return out


# Geyer & Herr 2010's hip attachments (facts §2.3, G06 table; the muscles' F_max, l_opt, l_slack are S14's = G06's):
# (muscle, r m, phi_ref deg, rho) at the hip
G06_HIP = (("HFL", 0.10, 180.0, 0.5), ("GLU", 0.10, 150.0, 0.5), ("HAM", 0.08, 155.0, 0.7))


def g06_hip(body: Body = DEFAULT) -> Body:
    """`body` with G06's hip attachments of HFL, GLU and HAM in place of S14's (for comparison only: the paper
    uses S14's, "identical to those in [5]")."""
    import dataclasses
    t = body.mtu
    r, ref, rho = t.r_max.copy(), t.phi_ref_deg.copy(), t.rho.copy()
    for m, rr, pr, rh in G06_HIP:
        i = MUSCLES.index(m)
        r[i, 0], ref[i, 0], rho[i, 0] = rr, pr, rh
    return dataclasses.replace(body, mtu=dataclasses.replace(t, r_max=r, phi_ref_deg=ref, rho=rho))


def record_runner(folder: str = "results/paper/runner_3ms", seed: int = 0, t_end: float = 10.0, stride: int = 4,
                  plant: dict | None = None):
    """(Trajectory, Body) of a stored result on its course `seed` (its rough section), NumPy arrays; `plant`:
    config keys of a model variant (ankle_reference, swing_leg_angle) to record it on instead."""
    from experiments.api import Result, load_result
    res = load_result(folder)
    if plant:
        from experiments.configs import config as cfgmod
        res = Result(folder=res.folder, cfg=cfgmod.override(res.cfg, **plant), pmap=res.pmap)
    kw = res.cfg.env_kwargs()
    return res.record(res.scenario(v_tgt=res.cfg.speeds[0], t_end=t_end, rough_seed=seed), stride=stride), \
        kw.get("body", DEFAULT)


PAST_20 = "past the facts' 20 deg dorsiflexion"  # a model_cycle stance_on_stop key


def model_cycle(traj, body: Body = DEFAULT, t0: float = 4.0) -> dict:
    """What the human-cycle read-outs are on a recorded MODEL gait (both legs, samples from t0 s): each MTU's
    l_CE/l_opt range (tendon stretched by the recorded F_MTU, facts §2.4), the time share with f_L < 0.5,
    the same share while the muscle is active (a > 0.1) and the share in the buffer region (l_CE < (1 - w)
    l_opt); the joint ranges (deg); the share of stance on each ankle stop; the §5.1 length maps along the
    model's own swing (phase > 0), as `sensor_maps` does along the human's."""
    t = np.asarray(traj.t)
    sel = t >= t0
    phi = np.degrees(np.asarray(traj.phi)[sel])                     # (n, 2, 3)
    f = np.asarray(traj.f_mtu)[sel]                                  # (n, 2, 9)
    act = np.asarray(traj.act)[sel]
    swing = np.asarray(traj.phase)[sel] > 0                          # (n, 2)
    tb, m = body.mtu, body.mus
    ln, fl = [], []
    for leg in range(2):
        l_mtu, _ = _geometry(body, phi[:, leg, :])
        l_se = tb.l_slack * (1.0 + EPS_REF * np.sqrt(np.clip(f[:, leg] / tb.f_max, 0.0, None)))
        x = (l_mtu - l_se) / tb.l_opt
        ln.append(x)
        fl.append(np.exp(np.log(m.c) * np.abs((x - 1.0) / m.w) ** 3))
    ln, fl = np.stack(ln, 1), np.stack(fl, 1)                        # (n, 2, 9)
    out = {"muscles": {}}
    for i, name in enumerate(MUSCLES):
        on = act[..., i] > 0.1
        out["muscles"][name] = dict(
            l_min=float(ln[..., i].min()), l_max=float(ln[..., i].max()),
            weak_share=float(np.mean(fl[..., i] < 0.5)),
            weak_active_share=float(np.mean(fl[..., i][on] < 0.5)) if on.any() else float("nan"),
            active_share=float(np.mean(on)), buffer_share=float(np.mean(ln[..., i] < 1.0 - m.w)))
    out["joints"] = {j: dict(min=float(phi[..., k].min()), max=float(phi[..., k].max()))
                     for k, j in enumerate(("phi_h", "phi_k", "phi_a"))}
    st = ~swing
    L = body.limits
    pa = phi[..., 2][st]
    out["stance_on_stop"] = {"ankle dorsiflexion": float(np.mean(pa < L.ankle_lo / DEG)) if pa.size else 0.0,
                             "ankle plantarflexion": float(np.mean(pa > L.ankle_hi / DEG)) if pa.size else 0.0,
                             PAST_20: float(np.mean(pa < DEFAULT.limits.ankle_lo / DEG))
                             if pa.size else 0.0}
    out["stance_dorsiflexion_max_deg"] = float(90.0 - pa.min()) if pa.size else float("nan")
    ph, pk = phi[..., 0][swing] * DEG, phi[..., 1][swing] * DEG
    readings = _map_readings(body, ln[swing], ph, pk)
    out["sensor_maps"] = _map_errors(readings)
    alpha, alpha_rf = readings["alpha from l_RF (M6 HFL, Sw2 end)"]
    out["_curves"] = dict(t=t[sel], f_l=fl, swing=swing, alpha_true=alpha, alpha_rf=alpha_rf, phi_a=phi[..., 2])
    return out


def render_model(human: dict, model: dict, label: str) -> list[str]:
    """Markdown: the human cycle's read-outs (`operating_ranges`, `sensor_maps`) beside a model gait's
    (`model_cycle`)."""
    out = [f"| MTU | human 3 m/s cycle: share f_L < 0.5 | {label}: share f_L < 0.5 | {label}: share f_L < 0.5 "
           f"while active (a > 0.1) | {label}: l_CE/l_opt range |", "|---|---|---|---|---|"]
    for mname in MUSCLES:
        h, mm = human["operating_ranges"][mname], model["muscles"][mname]
        lo = "slack" if mm["l_min"] < 1.0 - DEFAULT.mus.w else f"{mm['l_min']:.2f}"
        out.append(f"| {mname} | {100 * h['weak_share']:.0f} % | {100 * mm['weak_share']:.0f} % | "
                   f"{100 * mm['weak_active_share']:.0f} % | {lo} … {mm['l_max']:.2f} |")
    hc = human_cycle()
    jn = {"phi_h": "hip phi_h", "phi_k": "knee phi_k", "phi_a": "ankle phi_a"}
    out += ["", f"| joint range, deg | human 3 m/s cycle | {label} |", "|---|---|---|"]
    for k, lab in jn.items():
        out.append(f"| {lab} | {hc[k].min():.0f} … {hc[k].max():.0f} | {model['joints'][k]['min']:.0f} … "
                   f"{model['joints'][k]['max']:.0f} |")
    out += ["", f"Share of {label}'s stance on the ankle dorsiflexion stop: "
            f"{100 * model['stance_on_stop']['ankle dorsiflexion']:.0f} %, on the plantarflexion stop: "
            f"{100 * model['stance_on_stop']['ankle plantarflexion']:.0f} %; its stance dorsiflexes up to "
            f"{model['stance_dorsiflexion_max_deg']:.1f}° (past the facts' 20° for "
            f"{100 * model['stance_on_stop'][PAST_20]:.0f} % of it).", "",
            f"| controller length map (facts §5.1) | along the human swing: bias mean (min … max) deg, slope | "
            f"along {label}'s swing |", "|---|---|---|"]
    for k, v in model["sensor_maps"].items():
        h = human["sensor_maps"][k]
        out.append(f"| {k} | {h['bias_mean_deg']:+.1f} ({h['bias_min_deg']:+.1f} … {h['bias_max_deg']:+.1f}), "
                   f"{h['slope']:.2f} | {v['bias_mean_deg']:+.1f} ({v['bias_min_deg']:+.1f} … "
                   f"{v['bias_max_deg']:+.1f}), {v['slope']:.2f} |")
    return out


def model_figure(path: Path, model: dict, label: str) -> None:
    """The model gait's f_L of HAM, GAS, GLU over time and the RF-read leg angle against the true one along
    its swing."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    c = model["_curves"]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    sel = (c["t"] >= c["t"][0]) & (c["t"] <= c["t"][0] + 1.5)
    for name in ("GLU", "HAM", "VAS", "GAS", "SOL"):
        ax[0].plot(c["t"][sel], c["f_l"][sel, 0, MUSCLES.index(name)], label=name)
    ax[0].set(xlabel="time (s), right leg", ylabel="f_L at the recorded tendon force", ylim=(0, 1.05),
              title=f"{label}: force-length factor")
    ax[0].legend(fontsize=7, ncol=3)
    ax[1].plot(np.degrees(c["alpha_true"]), np.degrees(c["alpha_rf"]), ".", ms=1.5, label="read through l_RF")
    lo, hi = np.degrees(c["alpha_true"]).min(), np.degrees(c["alpha_true"]).max()
    ax[1].plot([lo, hi], [lo, hi], "k--", lw=1, label="exact (joint angles)")
    ax[1].set(xlabel="leg angle alpha = phi_h - phi_k/2 (deg, trunk frame)", ylabel="alpha the RF map reads (deg)",
              title=f"{label}: the swing modules' leg angle")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def figure(path: Path, body: Body = DEFAULT) -> None:
    """f_L of each muscle along the human 3 m/s cycle, and the human ankle angle against the model's stops."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    cyc = human_cycle()
    phi = np.stack([cyc["phi_h"], cyc["phi_k"], cyc["phi_a"]], -1)
    l_mtu, _ = _geometry(body, phi)
    t, m = body.mtu, body.mus
    l_n = (l_mtu - t.l_slack * (1 + EPS_REF * math.sqrt(0.3))) / t.l_opt
    f_l = np.exp(np.log(m.c) * np.abs((l_n - 1.0) / m.w) ** 3)
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for i, name in enumerate(MUSCLES):
        ax[0].plot(cyc["x_pct"], f_l[:, i], label=name)
    ax[0].set(xlabel="human gait cycle at 3 m/s (%)", ylabel="f_L at 0.3 F_max tendon force",
              title="force-length factor on a human cycle", ylim=(0, 1.05))
    ax[0].legend(ncol=3, fontsize=7)
    ax[1].plot(cyc["x_pct"], 90.0 - cyc["phi_a"], "k", label="human ankle (dorsiflexion +)")
    ax[1].axhline(90.0 - body.limits.ankle_lo / DEG, color="r", ls="--", label="model dorsiflexion stop")
    ax[1].axhline(90.0 - body.limits.ankle_hi / DEG, color="b", ls="--", label="model plantarflexion stop")
    ax[1].set(xlabel="human gait cycle at 3 m/s (%)", ylabel="deg", title="human ankle against the model's stops")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> None:
    from optim import checkpoint
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path)
    ap.add_argument("--fig", type=Path)
    ap.add_argument("--md", type=Path, help="write the markdown tables (`render`) here")
    ap.add_argument("--model", metavar="RESULT", help="also record RESULT on its course 0 and write its read-outs "
                    "beside the human cycle's (`model_cycle`) to --model-md / --model-fig / --json")
    ap.add_argument("--model-md", type=Path)
    ap.add_argument("--model-fig", type=Path)
    a = ap.parse_args(argv)
    out = dict(facts_identity=facts_identity(), operating_ranges=operating_ranges(), stop_contact=stop_contact(),
               sensor_maps=sensor_maps())
    out["g06_hip"] = {m: v for m, v in operating_ranges(g06_hip()).items() if m in ("HFL", "GLU", "HAM")}
    ball = with_ankle_reference(DEFAULT, "ball_line")
    out["ankle_ball_line"] = dict(stop_contact=stop_contact(ball),
                                  operating_ranges={m: v for m, v in operating_ranges(ball).items() if m in ("GAS", "SOL", "TA")})
    if a.model:
        traj, body = record_runner(a.model)
        mc = model_cycle(traj, body)
        if a.model_md:
            a.model_md.write_text("\n".join(render_model(out, mc, Path(a.model).name)) + "\n")
        if a.model_fig:
            model_figure(a.model_fig, mc, Path(a.model).name)
        out["model_cycle"] = {"result": a.model, **{k: v for k, v in mc.items() if k != "_curves"}}
    print(json.dumps(out, indent=1))
    if a.json:
        checkpoint.write_atomic(a.json, json.dumps(out, indent=1) + "\n")
    if a.fig:
        figure(a.fig)
    if a.md:
        checkpoint.write_atomic(a.md, "\n".join(render(out)) + "\n")



def render(audit: dict) -> list[str]:
    """Markdown tables of an audit (the `main` JSON): the identity count, operating ranges, stops, sensor maps."""
    ident = audit["facts_identity"]
    diff = [r for r in ident if not r["same"]]
    out = [f"Tabulated plant numbers equal to the facts sheet: {len(ident) - len(diff)} of {len(ident)}"
           + ("" if not diff else " (differ: " + ", ".join(r["name"] for r in diff) + ")") + ".", "",
           "| MTU | l_CE/l_opt on the human cycle | min f_L | cycle share f_L < 0.5 | largest PE force N |",
           "|---|---|---|---|---|"]
    for m in MUSCLES:
        r = audit["operating_ranges"][m]
        lo = "slack" if r["l_min"] < 1.0 - DEFAULT.mus.w else f"{r['l_min']:.2f}"
        out.append(f"| {m} | {lo} … {r['l_max']:.2f} | {r['f_l_min']:.2f} | {100 * r['weak_share']:.0f} % | "
                   f"{r['pe_force_max']:.0f} |")
    jp = audit["operating_ranges"]["_joint_pe"]
    out += ["", "Largest passive (PE) joint torque on the human cycle: " + ", ".join(
        f"{j} {v['max_abs']:.0f} N m at {v['at_pct']:.0f} %" for j, v in jp.items()) + ".", "",
        "| joint stop | share of the human 3 m/s cycle beyond it | depth deg |", "|---|---|---|"]
    for k, v in audit["stop_contact"].items():
        out.append(f"| {k} | {100 * v['share']:.0f} % | {v['depth_deg']:.1f} |")
    if "ankle_ball_line" in audit:
        bl = audit["ankle_ball_line"]
        out += ["", "Read against the ankle-ball line (`ankle_reference = \"ball_line\"`, every ankle number 26.6° down): "
                + ", ".join(f"{k}: {100 * v['share']:.0f} % of the human cycle beyond it ({v['depth_deg']:.1f}°)"
                            for k, v in bl["stop_contact"].items() if k.startswith("ankle"))
                + "; " + ", ".join(f"{m} f_L < 0.5 for {100 * v['weak_share']:.0f} %" for m, v in bl["operating_ranges"].items())
                + " (sole: " + ", ".join(f"{m} {100 * audit['operating_ranges'][m]['weak_share']:.0f} %"
                                         for m in bl["operating_ranges"]) + ")."]
    if "g06_hip" in audit:
        out += ["", "| hip MTU on the human cycle | S14 (ours, the paper's): share f_L < 0.5, l_CE/l_opt | "
                "G06 hip attachments (Geyer & Herr 2010): share f_L < 0.5, l_CE/l_opt |", "|---|---|---|"]
        for m, g in audit["g06_hip"].items():
            r = audit["operating_ranges"][m]
            out.append(f"| {m} | {100 * r['weak_share']:.0f} %, {r['l_min']:.2f} … {r['l_max']:.2f} | "
                       f"{100 * g['weak_share']:.0f} %, {g['l_min']:.2f} … {g['l_max']:.2f} |")
    out += ["", "| controller length map (facts §5.1) | bias along the human swing, mean (min … max) deg | slope |",
            "|---|---|---|"]
    for k, v in audit["sensor_maps"].items():
        out.append(f"| {k} | {v['bias_mean_deg']:+.1f} ({v['bias_min_deg']:+.1f} … {v['bias_max_deg']:+.1f}) | "
                   f"{v['slope']:.2f} |")
    return out


if __name__ == "__main__":
    main()
