"""Paper Fig. 4, speed and step length: (a) commanded vs actual speed, (b) step length vs actual speed.

A w result's rows come from its `sweep.json` + `best_measures.json` (no simulation); a K or dc result
adds its K curve (`experiments.runs.recording.kcurve_for`) beside the w results its K was fitted to.
It reads result files rather than a trajectory, so it is apart from the trajectory figures.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from experiments.runs import recording
from experiments.store import pinning, results
from experiments.figures.common import figure
from experiments.progress import Progress, say

# Human running step lengths for Fig. 4b, (speed m/s, step length m) = speed / preferred step frequency.
# CHOICE: the paper's source (Cavagna et al. 1988, its ref. [23]) gives its data only in a figure we could
# not read; these are published preferred frequencies instead (docs/figures.md):
#   van Oeveren et al. 2017, PLOS ONE 12:e0184273: 77, 79, 80 strides/min at 2.4, 2.6, 2.9 m/s
#   (12 inexperienced runners); "Individual optimal step frequency during outdoor running", Eur J Sport
#   Sci 2020, 20:182: 165 steps/min at 3.04 m/s (21 experienced recreational runners, outdoors).
HUMAN_STEP_LENGTH = tuple((v, round(v * 60.0 / f, 3)) for v, f in
                          ((2.4, 2 * 77.0), (2.6, 2 * 79.0), (2.9, 2 * 80.0), (3.04, 165.0)))


def _sweep_rows(res: Path) -> list[dict] | None:
    sw, bm = res / "sweep.json", res / "best_measures.json"
    if not (sw.is_file() and bm.is_file()):
        return None
    s, m = json.loads(sw.read_text()), json.loads(bm.read_text())
    rows = []
    for i, (v, b) in enumerate(zip(s["v_tgt"], s["branch"])):
        scen = m["searches"][i]["scenarios"].values()
        num = lambda x: float(x) if not isinstance(x, str) else float("nan")
        v_avg = [num(np.atleast_1d(sc["v_avg"])[0]) for sc in scen if "v_avg" in sc]
        sl = [num(np.atleast_1d(sc["step_len_mean"])[0]) for sc in scen if "step_len_mean" in sc]
        rows.append({"v_tgt": float(v), "branch": b, "v_avg": float(np.mean(v_avg)) if v_avg else math.nan,
                     "step_len": float(np.mean(sl)) if sl else math.nan})
    return rows


def _pooled_w_rows(folders) -> list[dict]:
    rows = []
    for f in ([folders] if isinstance(folders, str) else list(folders or ())):
        rows += _sweep_rows(Path(f)) or []
    return sorted(rows, key=lambda r: r["v_tgt"])


def fig4(res: Path, progress: Progress = say, record: bool | None = None, speedmap: str | Path | bool | None = None,
         kcurve: Path | None = None, t_sim: float | None = None):
    """Paper Fig. 4 of a w result (sweep.json + best_measures.json) or of a K / dc result (its K curve
    and the w results it was fitted to); None if the result has neither.

    (a) actual speed v_avg (mean over terrain seeds) vs commanded v_tgt, (b) step length vs v_avg.
    Filled: searches that ended in steady running (branch success / steady); hollow grey: the others.
    Black: the K policy at constant commands (paper's black line); red: K with its speed map f (`speedmap`:
    a speedmap.json, False none, None RESULT/speedmap.json if present). kcurve: where the K curve is kept
    (default RESULT/kcurve.json; `recording.kcurve_for`); t_sim: its runs' length (default 10 s).
    Grey triangles in (b): human preferred step lengths (`HUMAN_STEP_LENGTH`; not the paper's source).
    `fig.fig4_data` holds the w rows plotted, `fig.fig4_k` the K curve (or None).
    """
    res = Path(res)
    rows, kc = _sweep_rows(res), None
    if rows is None and (res / "config.resolved.json").is_file():
        cfg = results.read_config(res)
        if cfg.search in ("K", "dc"):
            rows = _pooled_w_rows(pinning.pinned(cfg, res).init.w_sweep)  # the w rows its K started from
            kc = recording.kcurve_for(res, record=record, progress=progress, speedmap=speedmap, save_to=kcurve,
                                      t_sim=t_sim)
    if not rows and kc is None:
        progress("fig4: skipped, the result has no sweep.json + best_measures.json and is no K result with a "
                 "K curve (Fig. 4 needs a w sweep or a K policy)")
        return None
    steady = [r for r in rows if r["branch"] in recording.STEADY_BRANCHES]
    other = [r for r in rows if r["branch"] not in recording.STEADY_BRANCHES]
    fig = figure(9, 4)
    ax_a, ax_b = fig.subplots(1, 2)
    vt = np.array([r["v_tgt"] for r in rows] + list((kc or {}).get("speeds", [])) or [3.0])
    lo, hi = float(vt.min()) - 0.2, float(vt.max()) + 0.2
    ax_a.plot([lo, hi], [lo, hi], color="0.6", ls="--", lw=1, label="v = v_tgt")
    if steady:
        ax_a.plot([r["v_tgt"] for r in steady], [r["v_avg"] for r in steady], "o-", color="C0", ms=4,
                  label="w per speed (steady)", gid="fig4a_steady")
        ax_b.plot([r["v_avg"] for r in steady], [r["step_len"] for r in steady], "o-", color="C0", ms=4,
                  label="w per speed (steady)", gid="fig4b_steady")
    if other:
        ax_a.plot([r["v_tgt"] for r in other], [r["v_avg"] for r in other], "o", mfc="none", color="0.5",
                  ms=4, label="not steady", gid="fig4a_other")
    for key, color, label in (("K", "k", "K policy"), ("K_speedmap", "C3", "K with speed map f")):
        kr = [r for r in (kc or {}).get(key, []) if r["branch"] in recording.STEADY_BRANCHES]
        if kr:
            ax_a.plot([r["v_tgt"] for r in kr], [r["v_avg"] for r in kr], "s-", color=color, ms=3, lw=1.2,
                      label=label, gid=f"fig4a_{key}")
            ax_b.plot([r["v_avg"] for r in kr], [r["step_len"] for r in kr], "s-", color=color, ms=3, lw=1.2,
                      label=label, gid=f"fig4b_{key}")
    ax_a.set_xlabel("target speed v_tgt (m/s)")
    ax_a.set_ylabel("actual speed v_avg (m/s)")
    ax_a.set_title("(a) commanded vs actual speed", fontsize=10)
    ax_a.legend(fontsize=8)
    hv, hl = zip(*HUMAN_STEP_LENGTH)
    ax_b.plot(hv, hl, "^", color="0.45", ms=5, label="human, preferred (van Oeveren 2017; EJSS 2020)",
              gid="fig4b_human")
    ax_b.set_xlabel("actual speed v_avg (m/s)")
    ax_b.set_ylabel("step length (m)")
    ax_b.set_title("(b) step length", fontsize=10)
    ax_b.legend(fontsize=8, loc="lower right")
    if len(ax_b.get_lines()) == 1:
        progress("fig4: no speed reached steady running; panel (b) is empty")
    fig.fig4_data, fig.fig4_k = rows, kc
    return fig
