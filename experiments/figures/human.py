"""Published human running data beside the model: Fig. 3's grey curves and the gait-measure table.

The data (`experiments/data/human_running.json`, described in `experiments/data/human_running.md`) are
mean ± sd curves over the gait cycle from foot strike (hip, knee, ankle angles at 2-5 m/s; joint moments
at 5 m/s; vertical GRF) of Hamner & Delp 2013's ten runners, and gait measures computed from the same
cycles, with sign conventions already those of Fig. 3 (flexion, dorsiflexion, extension moment +).
`gait_measures` computes the same measures from a recorded model rollout, so the two sit in one table.
"""
from __future__ import annotations

import functools
import json
import math
from pathlib import Path
from typing import Sequence

import numpy as np

DATA = Path(__file__).resolve().parents[1] / "data" / "human_running.json"
G = 9.81
MIN_STANCE = 0.02  # s: a swing foot grazing the ground for a few ms (~0 BW) is not a stance (as the dt table)
# Fig. 3 panel key -> human curve quantity, and the factor from the human unit to the panel's
FIG3_QUANTITY = {"hip": "hip_angle", "knee": "knee_angle", "ankle": "ankle_angle", "grf": "vgrf",
                 "tau_hip": "hip_moment", "tau_knee": "knee_moment", "tau_ankle": "ankle_moment"}
# the rows of the gait-measure table: (key, label, unit, human quantity)
MEASURES = (
    ("step_length", "step length", "m", "step_length"),
    ("step_frequency", "step frequency", "1/s", "step_frequency"),
    ("contact_time", "contact time", "s", "contact_time"),
    ("flight_time", "flight time", "s", "flight_time"),
    ("duty_factor", "duty factor", "1", "duty_factor"),
    ("vgrf_peak", "vGRF peak", "BW", "vgrf_peak"),
    ("vgrf_peak_pct", "vGRF peak at", "% stance", "vgrf_peak_pct"),
    ("knee_stance_peak", "stance knee flexion (peak)", "deg", "knee_stance_peak"),
    ("knee_swing_peak", "swing knee flexion (peak)", "deg", "knee_swing_peak"),
    ("trunk_lean", "trunk lean (cycle mean)", "deg", "trunk_lean"),
    ("cost_of_transport", "cost of transport (model: gross, Eq. 2a C_E; human: net)", "J/(kg m)",
     "net_cost_of_transport"),
)


@functools.lru_cache(maxsize=1)
def load() -> dict:
    """The human data set (sources, curves, measures)."""
    return json.loads(DATA.read_text())


def curve(quantity: str, speed: float, phase: str = "gait cycle") -> dict | None:
    """The curve of `quantity` at the recorded speed nearest `speed` (m/s) whose phase starts with
    `phase` ("gait cycle" from foot strike, or "stance"); None if there is none."""
    cands = [c for c in load()["curves"] if c["quantity"] == quantity and c["phase"].startswith(phase)]
    if not cands:
        return None
    return min(cands, key=lambda c: abs(c["speed_m_s"] - speed))


def fig3_curve(key: str, speed: float, body_mass: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, str] | None:
    """(pct, mean, sd, label) of the human curve for a Fig. 3 panel key, in the panel's units (deg, body
    weights, N m scaled by the model's body mass); None if the data set has none."""
    q = FIG3_QUANTITY.get(key)
    c = curve(q, speed) if q else None
    if c is None:
        return None
    scale = body_mass if c["units"].startswith("N m/kg") else 1.0
    mean = np.asarray(c["mean"], np.float64) * scale
    sd = np.asarray(c["sd"], np.float64) * scale if c.get("sd") is not None else np.zeros_like(mean)
    return np.asarray(c["x_pct"], np.float64), mean, sd, f"human {c['speed_m_s']:g} m/s ({c['source']})"


def human_measure(quantity: str, speed: float) -> dict | None:
    """The human measure nearest `speed` (m/s)."""
    cands = [m for m in load()["measures"] if m["quantity"] == quantity]
    if not cands:
        return None
    return min(cands, key=lambda m: 0.0 if m.get("speed_m_s") is None else abs(m["speed_m_s"] - speed))


def human_measure_at(quantity: str, speed: float) -> float | None:
    """The human mean of `quantity` at `speed` (m/s), linear between the data's speeds (2, 3, 4, 5 m/s for
    Hamner & Delp 2013), the end value outside them."""
    pts = sorted((m["speed_m_s"], m["mean"]) for m in load()["measures"]
                 if m["quantity"] == quantity and m.get("speed_m_s") is not None)
    if not pts:
        return None
    return float(np.interp(speed, [v for v, _ in pts], [x for _, x in pts]))


def gait_measures(t: np.ndarray, fz: np.ndarray, knee_flex_deg: np.ndarray, trunk_deg: np.ndarray,
                  x: np.ndarray, weight: float, t0: float, t1: float, cost_of_transport: float,
                  fz_peak: np.ndarray | None = None) -> dict:
    """The table's measures of one recorded rollout over [t0, t1] s.

    t (n,) s; fz (n, 2) N vertical GRF per leg; knee_flex_deg (n, 2); trunk_deg (n,); x (n,) m pelvis;
    fz_peak (n, 2) N, if recorded, the largest vertical GRF over the steps up to each sample (the vGRF
    peak is then read from it, else from the samples).
    Stance = fz > 20 N (as the human data) for at least MIN_STANCE. Step length = distance / steps;
    contact and flight per step; vGRF peak (the largest sample) and its timing per stance; knee peaks
    per stance / per swing.
    """
    t = np.asarray(t, np.float64)
    sel = (t >= t0) & (t <= t1)
    contact, peaks, peak_pct, k_st, k_sw, tds = [], [], [], [], [], []
    for leg in range(2):
        on = np.asarray(fz[:, leg], np.float64) > 20.0
        up = np.flatnonzero(~on[:-1] & on[1:]) + 1
        down = np.flatnonzero(on[:-1] & ~on[1:]) + 1
        ends = [down[down > a][0] if (down > a).any() else None for a in up]
        keep = [e is None or t[e] - t[a] >= MIN_STANCE for a, e in zip(up, ends)]
        up = up[np.asarray(keep, bool)] if len(up) else up  # grazes: neither a stance nor a step
        down = np.asarray([e for e, k in zip(ends, keep) if k and e is not None], int)
        for a in up:
            later = down[down > a]
            if not len(later) or t[a] < t0 or t[later[0]] > t1:
                continue
            b = later[0]
            tds.append(t[a])
            contact.append(t[b] - t[a])
            seg = np.asarray(fz[a:b, leg] if fz_peak is None else fz_peak[a:b + 1, leg], np.float64)
            peaks.append(seg.max() / weight)
            peak_pct.append(100.0 * min(int(np.argmax(seg)), b - a) / max(b - a, 1))
            k_st.append(float(np.max(knee_flex_deg[a:b, leg])))
            nxt = up[up > b]
            if len(nxt) and t[nxt[0]] <= t1:
                k_sw.append(float(np.max(knee_flex_deg[b:nxt[0], leg])))
    tds = np.sort(np.asarray(tds))
    n_steps = len(tds) - 1
    step_time = (tds[-1] - tds[0]) / n_steps if n_steps > 0 else math.nan
    dist = (np.interp(tds[-1], t, x) - np.interp(tds[0], t, x)) if n_steps > 0 else math.nan
    mean = lambda v: float(np.mean(v)) if len(v) else math.nan
    ct = mean(contact)
    return {
        "speed": dist / (tds[-1] - tds[0]) if n_steps > 0 else math.nan,
        "step_length": dist / n_steps if n_steps > 0 else math.nan,
        "step_frequency": 1.0 / step_time if n_steps > 0 else math.nan,
        "contact_time": ct, "flight_time": step_time - ct if n_steps > 0 else math.nan,
        "duty_factor": ct / (2.0 * step_time) if n_steps > 0 else math.nan,
        "vgrf_peak": mean(peaks), "vgrf_peak_pct": mean(peak_pct),
        "knee_stance_peak": mean(k_st), "knee_swing_peak": mean(k_sw),
        "trunk_lean": float(np.mean(np.asarray(trunk_deg, np.float64)[sel])),
        "cost_of_transport": float(cost_of_transport),
    }


def table(rows: Sequence[tuple[str, dict]]) -> str:
    """Markdown: one column per model rollout (label, measures) and the human value at the nearest
    recorded speed (mean ± sd, source) beside each."""
    head = "| measure | " + " | ".join(f"model {lab} ({m['speed']:.2f} m/s) | human" for lab, m in rows) + " |"
    lines = [head, "|---|" + "---|---|" * len(rows)]
    for key, label, unit, hq in MEASURES:
        cells = []
        for _, m in rows:
            h = human_measure(hq, m["speed"]) if np.isfinite(m["speed"]) else None
            at = "any speed" if h is None or h.get("speed_m_s") is None else f"{h['speed_m_s']:g} m/s"
            hv = "—" if h is None else (f"{h['mean']:.3g} ± {h['sd']:.2g} ({at})" if h.get("sd") is not None
                                        else f"{h['mean']:.3g} ({at})")
            v = m.get(key, math.nan)
            cells += [f"{v:.3g}" if np.isfinite(v) else "—", hv]
        lines.append(f"| {label} ({unit}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)
