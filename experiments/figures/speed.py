"""Paper Figs. 5 and 6, speed over time from a recorded trajectory: through one speed change (rollouts
with 2 target segments) and tracking a target that changes several times (3 or more).

The two are one drawing (`speed_figure`) over different rollouts, so they share this module.
"""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from experiments.figures.common import figure
from experiments.progress import Progress, say

def _speed_rollouts(d: dict, n_seg_ok: Callable[[int], bool]) -> list[int]:
    seg = np.asarray(d["seg_v_tgt"]) if "seg_v_tgt" in d else None
    if seg is None:
        return []
    seg = seg.reshape(seg.shape[0], -1)
    return [r for r in range(seg.shape[0]) if n_seg_ok(seg.shape[1])]


def speed_figure(d: dict, rollouts: Sequence[int], title: str):
    """Speed over time of the given rollouts: v_step (solid), v_tgt (dashed), pelvis vx (faint)."""
    fig = figure(9, 3.8)
    ax = fig.subplots()
    for k, r in enumerate(rollouts):
        lab, c = str(d["label"][r]), f"C{k % 10}"
        t = d["t"][r]
        if "vx" in d:
            ax.plot(t, d["vx"][r], color=c, lw=0.5, alpha=0.35, label=f"{lab}: pelvis v_x", gid=f"{lab}:vx")
        ax.plot(t, d["v_step"][r], color=c, lw=1.8, label=f"{lab}: v_step", gid=f"{lab}:v_step")
        ax.plot(t, d["v_tgt"][r], color=c, lw=1.2, ls="--", label=f"{lab}: v_tgt", gid=f"{lab}:v_tgt")
        if "done" in d and np.asarray(d["done"][r]).any():
            tf = float(t[np.asarray(d["done"][r])][0])
            ax.axvline(tf, color=c, lw=1, ls=":")
            ax.annotate("fall", (tf, ax.get_ylim()[1]), color=c, fontsize=8, va="top")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("speed (m/s)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, ncol=min(3, len(rollouts)), loc="best")
    return fig


def fig5(d: dict, progress: Progress = say):
    """Paper Fig. 5: speed through a speed change (rollouts with exactly 2 target segments)."""
    rs = _speed_rollouts(d, lambda n: n == 2)
    if not rs:
        progress("fig5: skipped, the trajectory has no rollout with one speed change (2 target segments)")
        return None
    return speed_figure(d, rs, "Speed change under the speed policy: step speed v_step vs target v_tgt")


def fig6(d: dict, progress: Progress = say):
    """Paper Fig. 6: tracking a target that changes several times (rollouts with >= 3 segments)."""
    rs = _speed_rollouts(d, lambda n: n >= 3)
    if not rs:
        progress("fig6: skipped, the trajectory has no tracking rollout (3 or more target segments)")
        return None
    return speed_figure(d, rs, "Speed tracking: step speed v_step vs target v_tgt")
