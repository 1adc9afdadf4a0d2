"""Gait-cycle analysis of a recorded trajectory (the data of Fig. 3): touch-downs and lift-offs from a
foot's normal force, the Fig. 3 signals in plot units, and every cycle resampled to 0..100 %.

Conventions of the plotted angles (paper Fig. 3 caption): positive = forward trunk lean, hip flexion,
knee flexion, ankle dorsiflexion, in degrees, from the inner angles phi (facts convention):
hip flexion = 180 - phi_h, knee flexion = 180 - phi_k, ankle dorsiflexion = 90 - phi_a. Joint torques
are the muscle torques on the inner angles, + = hip extension, knee extension, ankle plantarflexion (N m).
The vertical ground force is the right foot's normal force (heel + ball) in body weights.

Pure numpy, no matplotlib: the cycles are numbers that tests and tables read as well as the figure
(`experiments.figures.fig3`).
"""
from __future__ import annotations

import numpy as np

from experiments.store import results

TD_THRESHOLD = 5.0  # N: a foot is on the ground when its normal force exceeds this
TD_DEBOUNCE = 0.05  # s: a re-contact sooner than this after lift-off is a bounce (as envs.measures)
N_CYCLE = 101  # samples of a resampled gait cycle, 0..100 %
G = 9.81


def touchdowns(t: np.ndarray, fn: np.ndarray, threshold: float = TD_THRESHOLD,
               debounce: float = TD_DEBOUNCE) -> tuple[np.ndarray, np.ndarray]:
    """(touch-down times, lift-off times) of one foot from its normal force fn (n,) N at times t (n,) s.

    A touch-down is fn crossing `threshold` upwards, at least `debounce` s after the last lift-off
    (else a bounce: the stance goes on). Crossing times are interpolated linearly between samples.
    """
    t, fn = np.asarray(t, np.float64), np.asarray(fn, np.float64)
    on = fn > threshold

    def cross(i):  # threshold crossing between samples i-1 and i
        f0, f1 = fn[i - 1], fn[i]
        a = 0.0 if f1 == f0 else (threshold - f0) / (f1 - f0)
        return t[i - 1] + np.clip(a, 0.0, 1.0) * (t[i] - t[i - 1])

    tds, los = [], []
    last_lo = -np.inf
    for i in range(1, on.size):
        if on[i] and not on[i - 1]:
            tc = cross(i)
            if los and tc - last_lo < debounce:
                los.pop()  # a bounce: the stance goes on, its lift-off was not one
            else:
                tds.append(tc)
        elif on[i - 1] and not on[i]:
            last_lo = cross(i)
            los.append(last_lo)
    return np.asarray(tds), np.asarray(los)


def cycle_quantities(d: dict, r: int, leg: int = 0) -> dict[str, np.ndarray]:
    """The Fig. 3 signals (n,) of rollout r for one leg, in plot units (deg, N m, body weights)."""
    mass = float(results.meta_of(d).get("body_mass", 80.0))
    phi = np.rad2deg(np.asarray(d["phi"][r], np.float64))  # (n, 2, 3)
    tau = np.asarray(d["tau"][r], np.float64)
    return {
        "trunk": np.rad2deg(np.asarray(d["qpos"][r][:, 2], np.float64)),
        "hip": 180.0 - phi[:, leg, 0],
        "knee": 180.0 - phi[:, leg, 1],
        "ankle": 90.0 - phi[:, leg, 2],
        "tau_hip": tau[:, leg, 0],
        "tau_knee": tau[:, leg, 1],
        "tau_ankle": tau[:, leg, 2],
        "grf": np.asarray(d["grf"][r][:, leg, 1], np.float64) / (mass * G),
        **({f"lim_{j}": np.asarray(d["tau_lim"][r][:, leg, k], np.float64) for k, j in enumerate(("hip", "knee", "ankle"))}
           if "tau_lim" in d else {}),
        **({"grf_peak": np.asarray(d["grf_peak"][r][:, leg], np.float64) / (mass * G)} if "grf_peak" in d else {}),
    }


def gait_cycles(d: dict, r: int, leg: int = 0, window: int | None = -1,
                threshold: float = TD_THRESHOLD) -> dict:
    """Cut rollout r at the touch-downs of `leg`, resample every cycle to 0..100 % (N_CYCLE samples).

    Cycles are kept if they lie inside v_avg window `window` (None: anywhere) and end before a fall.
    The default is the last window, the speed a schedule ends at: the window `fig3.fig3_measures`
    measures, so the figure's legend and the gait-measure table name the same speed.
    If none lies in the window, every complete cycle before a fall is used but the first (the start
    transient). Returns {"pct": (N_CYCLE,), "<quantity>": (n_cycles, N_CYCLE), "stance_pct": (n_cycles,),
    "speed": (n_cycles,) m/s, "bounds": (n_cycles, 2) s, "in_window": bool}, and where the recording has
    `grf_peak`, each cycle's largest vertical force over every step, "grf_peak_bw" (n_cycles,) body weights,
    at "grf_peak_pct" (n_cycles,) % of the cycle (to the sample interval).
    """
    t = np.asarray(d["t"][r], np.float64)
    q = cycle_quantities(d, r, leg)
    fn = np.asarray(d["grf"][r][:, leg, 1], np.float64)
    tds, los = touchdowns(t, fn, threshold)
    done = np.asarray(d["done"][r]) if "done" in d else np.zeros(t.size, bool)
    t_end = t[done][0] if done.any() else t[-1]
    bounds = [(a, b) for a, b in zip(tds[:-1], tds[1:]) if b <= t_end]
    in_window = window is not None and "win_start" in d
    if in_window:
        w0, w1 = float(d["win_start"][r][window]), float(d["win_end"][r][window])
        inside = [(a, b) for a, b in bounds if a >= w0 - 1e-9 and b <= w1 + 1e-9]
        if inside:
            bounds = inside
        else:
            in_window = False
            bounds = bounds[1:]
    pct = np.linspace(0.0, 100.0, N_CYCLE)
    peak = q.pop("grf_peak", None)  # not resampled: interpolating a spike between samples smears it
    out = {k: np.zeros((len(bounds), N_CYCLE)) for k in q}
    stance, speed = np.zeros(len(bounds)), np.zeros(len(bounds))
    peak_bw, peak_pct = np.full(len(bounds), np.nan), np.full(len(bounds), np.nan)
    x = np.asarray(d["qpos"][r][:, 0], np.float64)
    for c, (a, b) in enumerate(bounds):
        tc = a + pct / 100.0 * (b - a)
        for k, v in q.items():
            out[k][c] = np.interp(tc, t, v)
        lo = los[(los > a) & (los < b)]
        stance[c] = 100.0 * (lo[0] - a) / (b - a) if lo.size else np.nan
        speed[c] = (np.interp(b, t, x) - np.interp(a, t, x)) / (b - a)
        if peak is not None:
            sel = np.flatnonzero((t > a) & (t <= b))
            k = sel[np.argmax(peak[sel])]
            peak_bw[c], peak_pct[c] = peak[k], 100.0 * (t[k] - a) / (b - a)
    out.update(pct=pct, stance_pct=stance, speed=speed, bounds=np.asarray(bounds).reshape(-1, 2),
               in_window=in_window)
    if peak is not None:
        out.update(grf_peak_bw=peak_bw, grf_peak_pct=peak_pct)
    return out
