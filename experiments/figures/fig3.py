"""Paper Fig. 3, the gait cycle of the right leg, drawn over the human curves of `experiments.figures.human`
(Hamner & Delp 2013), and the table of its gait measures beside the human values (fig3_measures.md).

The one figure that draws human data next to the model, and the only consumer of the gait-cycle
analysis (`experiments.figures.gait_cycles`), so it is apart from the speed figures.
"""
from __future__ import annotations

import numpy as np

from experiments.figures import human
from experiments.store import results
from experiments.figures.gait_cycles import G, gait_cycles
from experiments.figures.common import figure
from experiments.progress import Progress, say

FIG3_PANELS = (  # (key, row, col, title, y label)
    ("trunk", 0, 0, "trunk lean", "forward lean (deg)"),
    ("hip", 0, 1, "hip angle", "flexion (deg)"),
    ("knee", 0, 2, "knee angle", "flexion (deg)"),
    ("ankle", 0, 3, "ankle angle", "dorsiflexion (deg)"),
    ("grf", 1, 0, "vertical GRF", "F_z (body weight)"),
    ("tau_hip", 1, 1, "hip torque", "extension (N m)"),
    ("tau_knee", 1, 2, "knee torque", "extension (N m)"),
    ("tau_ankle", 1, 3, "ankle torque", "plantarflexion (N m)"),
)


def fig3(d: dict, progress: Progress = say):
    """Paper Fig. 3 from a trajectory dict; None (with a message) if no rollout has a complete cycle.

    One colour per rollout; line = mean over the gait cycles (right leg, touch-down to touch-down),
    band = +- 1 sd; dotted vertical line = mean toe-off. Figure attribute `fig3_data` holds, per
    rollout label, the `gait_cycles` dict that was plotted.
    """
    cycles = {}
    for r, lab in enumerate(map(str, d["label"])):
        g = gait_cycles(d, r)
        n = g["bounds"].shape[0]
        if n == 0:
            progress(f"fig3: rollout {lab} has no complete gait cycle of the right leg; left out")
            continue
        if not g["in_window"]:
            progress(f"fig3: rollout {lab}: no cycle inside its v_avg window; using {n} cycles after the first")
        cycles[lab] = g
    if not cycles:
        return None
    fig = figure(13, 5.6)
    axs = fig.subplots(2, 4, sharex=True)
    colors = [f"C{k}" for k in range(10)]
    for k, (lab, g) in enumerate(cycles.items()):
        c = colors[k % 10]
        name = f"{lab}: {np.mean(g['speed']):.2f} m/s (n = {g['bounds'].shape[0]})"
        for key, row, col, title, ylab in FIG3_PANELS:
            ax = axs[row, col]
            mean, sd = g[key].mean(axis=0), g[key].std(axis=0)
            ax.fill_between(g["pct"], mean - sd, mean + sd, color=c, alpha=0.2, lw=0)
            ax.plot(g["pct"], mean, color=c, lw=1.6, label=name, gid=f"{lab}:{key}")
            st = np.nanmean(g["stance_pct"]) if np.isfinite(g["stance_pct"]).any() else None
            if st is not None:
                ax.axvline(st, color=c, ls=":", lw=1)
            if key == "grf" and "grf_peak_bw" in g:  # the largest force over every step: the spike samples miss
                ax.plot(g["grf_peak_pct"], g["grf_peak_bw"], ls="none", marker="x", ms=4, mew=0.8, color=c,
                        gid=f"{lab}:grf_peak")
            lim = f"lim_{key[4:]}" if key.startswith("tau_") else None
            if lim in g and np.abs(g[lim]).max() > 0.0:  # the passive joint stop's share of the torque
                ax.plot(g["pct"], g[lim].mean(axis=0), color=c, lw=1.0, ls="--", gid=f"{lab}:{lim}")
    _human_fig3(axs, cycles, float(results.meta_of(d).get("body_mass", 80.0)))
    for key, row, col, title, ylab in FIG3_PANELS:
        ax = axs[row, col]
        ax.set_title(title, fontsize=10)
        ax.set_ylabel(ylab)
        ax.axhline(0.0, color="0.6", lw=0.6)
        ax.set_xlim(0, 100)
        if row == 1:
            ax.set_xlabel("gait cycle (%)")
    axs[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle("Running kinematics and dynamics over the gait cycle (right leg, touch-down to touch-down)\n"
                 "mean ± sd; dotted: toe-off; dashed: joint-stop torque; x: each cycle's vGRF peak over every step; "
                 "grey: human, Hamner & Delp 2013", fontsize=10)
    fig.fig3_data = cycles
    return fig


def _human_fig3(axs, cycles: dict, body_mass: float) -> None:
    """Grey: the human curves (experiments.figures.human) at the recorded speeds nearest the model's rollouts,
    darker for faster, one per speed."""
    speeds = sorted({human.curve("knee_angle", float(np.mean(g["speed"])))["speed_m_s"] for g in cycles.values()})
    drawn = set()  # (panel, label): a quantity recorded at fewer speeds (the torques) is drawn once
    for k, v in enumerate(speeds):
        grey = str(0.75 - 0.45 * k / max(len(speeds) - 1, 1))
        for key, row, col, _, _ in FIG3_PANELS:
            h = human.fig3_curve(key, v, body_mass)
            if h is None or (key, h[3]) in drawn:
                continue
            drawn.add((key, h[3]))
            pct, mean, sd, lab = h
            ax = axs[row, col]
            ax.fill_between(pct, mean - sd, mean + sd, color=grey, alpha=0.25, lw=0, zorder=0)
            ax.plot(pct, mean, color=grey, lw=1.2, zorder=1, label=lab, gid=f"human:{key}:{v:g}")
    for row in (0, 1):
        axs[row, 1].legend(handles=[ln for ln in axs[row, 1].get_lines() if str(ln.get_gid()).startswith("human")],
                           fontsize=6, loc="best")


def fig3_measures(d: dict) -> str | None:
    """The gait-measure table of Fig. 3's rollouts beside the human values (markdown), None if no rollout
    has a complete cycle. Measured over each rollout's last v_avg window, and says how the vGRF peak was
    read (every step, or the samples of an older recording)."""
    mass = float(results.meta_of(d).get("body_mass", 80.0))
    rows = []
    for r, lab in enumerate(map(str, d["label"])):
        t = np.asarray(d["t"][r], np.float64)
        done = np.asarray(d["done"][r]) if "done" in d else np.zeros(t.size, bool)
        t1 = float(d["win_end"][r][-1]) if "win_end" in d else t[-1]
        t0 = float(d["win_start"][r][-1]) if "win_start" in d else t[0]
        if done.any():
            t1 = min(t1, float(t[done][0]))
        phi = np.rad2deg(np.asarray(d["phi"][r], np.float64))
        cot = float(np.atleast_1d(d["meas_cost_of_transport"][r])[0]) if "meas_cost_of_transport" in d else np.nan
        peak = np.asarray(d["grf_peak"][r], np.float64) if "grf_peak" in d else None
        m = human.gait_measures(t, np.asarray(d["grf"][r][:, :, 1], np.float64), 180.0 - phi[:, :, 1],
                                np.rad2deg(np.asarray(d["qpos"][r][:, 2], np.float64)),
                                np.asarray(d["qpos"][r][:, 0], np.float64), mass * G, t0, t1, cot, peak)
        if np.isfinite(m["speed"]):
            rows.append((lab, m))
    if not rows:
        return None
    stride = results.meta_of(d).get("stride", "N")
    how = ("the largest vertical force over every simulation step of a stance (`grf_peak`)" if "grf_peak" in d
           else f"the largest recorded sample of a stance (every {stride}th step; this recording has no "
                "`grf_peak`, so an impact spike narrower than the sample interval is under-read: record again)")
    return human.table(rows) + f"\n\nvGRF peak: {how}, averaged over the stances of both legs."
