"""What robustness writes and Table I reads: the robustness report as markdown, and the speed changes
of K / dc / push results as average accelerations.

Table I (`speed_change_rows`): for every 2-segment scenario of a K/dc/push result the average
acceleration a = (v_tgt,2 - v_tgt,1) / dt, dt = t_reach[1] - seg_start[1] (the Eq. (3a) time to reach
the new target, from best_measures.json), and the same with the measured window speeds.
Both only format or read stored numbers (no simulation), so they live apart from the rollouts of
`experiments.robustness.trials`.
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Sequence

# the robustness rollouts' defaults live here, not in experiments.robustness.trials (which imports them), so
# that the command line reads them without importing NumPy (`neuromech --help`)
T_SIM = 10.0  # s, each robustness rollout (the w searches' length)
SETTLE = 4.0  # s, v_avg over [4, 10] s
CONDITIONS = ("unseen_rough", "unseen_rough_3cm", "flat", "half_dt", "half_dt_rough", "noisy_rough")


def fmt(x, spec: str = "+.3f") -> str:
    return "–" if x is None else format(x, spec)


def condition_head(c: dict, on: str) -> list[str]:
    """The heading lines of one condition's table: its name, steps and overall fractions (`on` names the
    second fraction: "on speed", or "Eq. (3a) success" for a speed change)."""
    return [f"## {c['name']}: {c['label']} (dt {c['dt']:g} s, {c['n_steps']} steps, t_sim {c['t_sim']:g} s)", "",
            f"Running overall: {c['frac_running']:.0%}; {on}: {c['frac_on_speed']:.0%}.", ""]


def markdown(report: dict) -> str:
    """The robustness report as markdown: one table per condition."""
    p = report["policy"]
    head = [f"# Robustness of `{p['result']}`", "",
            f"Policy: {p['kind']} result" + (" with its speed map (w = K(f(v_tgt)))" if p["speedmap"] else "")
            + (", Δc " + ", ".join(f"{k} {v:g}" for k, v in p["dc"].items() if v) if any(p["dc"].values()) else ""),
            "", f"Running = Eq. (2) branch success or steady (d_steady ≤ {report['thresholds']['d_steady_max']}, "
            f"≥ {report['thresholds']['min_steps']} steps, no double stance, not fallen); on speed = running and "
            f"|v_avg − v_tgt| < {report['thresholds']['v_tol']} m/s; Δv = v_avg − v_tgt of the running runs.", ""]
    lines = list(head)
    for c in report["conditions"]:
        lines += condition_head(c, "on speed") + [
                  "| v_tgt (m/s) | running | on speed | mean Δv (m/s) | mean \\|Δv\\| | max \\|Δv\\| |",
                  "|---|---|---|---|---|---|"]
        for r in c["per_speed"]:
            lines.append(f"| {r['v_tgt']:.2f} | {r['n_running']}/{r['n_runs']} ({r['frac_running']:.0%}) | "
                         f"{r['n_on_speed']}/{r['n_runs']} | {fmt(r['err_mean'])} | {fmt(r['err_abs_mean'], '.3f')} | "
                         f"{fmt(r['err_abs_max'], '.3f')} |")
        lines.append("")
    return "\n".join(lines)


def thresholds_json(th) -> dict:
    """Thresholds as strict JSON: an unbounded value (the §III-C constraint off) becomes None."""
    return {k: (None if isinstance(v, float) and math.isinf(v) else v) for k, v in dataclasses.asdict(th).items()}


def _f(x) -> float:
    return float(x)  # numbers, or the strings "inf" / "nan" of best_measures.json


def speed_change_rows(result: str | Path) -> list[dict]:
    """Average acceleration of every 2-segment scenario of a result (from best_measures.json).

    a_tgt = (v_tgt[1] - v_tgt[0]) / dt and a_meas = (v_avg[1] - v_avg[0]) / dt, with
    dt = t_reach[1] - seg_start[1] (s; inf when the new target was never reached: a = 0)."""
    from experiments.store import results
    res = results.result_dir(result)
    resolved, bm = res / "config.resolved.json", res / "best_measures.json"
    for p in (resolved, bm):
        if not p.is_file():
            raise ValueError(f"{res} holds no {p.name} (run the config first: neuromech run ...)")
    cfg = results.read_config(res)  # strict: a key it lacks is refused
    meas = json.loads(bm.read_text())["searches"]
    specs = cfg.scenario_specs()
    rows = []
    for i, per in enumerate(specs):
        for s in per:
            if len(s.v_tgt) != 2:
                continue
            m = meas[i]["scenarios"][s.label]
            dt = _f(m["t_reach"][1]) - s.seg_start[1]
            v_avg = [_f(x) for x in m["v_avg"]]
            ok = math.isfinite(dt) and dt > 0
            rows.append({"result": cfg.name, "scenario": s.label, "v_tgt": list(s.v_tgt), "dt_reach": dt if ok else None,
                         "a_tgt": (s.v_tgt[1] - s.v_tgt[0]) / dt if ok else 0.0,
                         "a_meas": (v_avg[1] - v_avg[0]) / dt if ok else 0.0, "v_avg": v_avg,
                         "push": [p.model_dump() for p in cfg.push] if cfg.push else None,
                         "fallen": bool(m.get("fallen", False)), "branch": meas[i]["branch"],
                         # the §III-C wrong-way excursion (results made before it was measured: None)
                         "v_wrong": _f(m["v_wrong"][1]) if "v_wrong" in m else None})
    return rows


def speed_change_table(rows: Sequence[dict]) -> str:
    lines = ["| result | scenario | v_tgt (m/s) | push | Δt (s) | a = Δv_tgt/Δt (m/s²) | Δv_avg/Δt (m/s²) | "
             "wrong way (m/s) | branch |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        push = "–" if not r["push"] else "; ".join(f"{p['force']:+g} N {p['start']:g}–{p['start'] + p['duration']:g} s"
                                                   for p in r["push"])
        dt = "never" if r["dt_reach"] is None else f"{r['dt_reach']:.2f}"
        vw = r.get("v_wrong")
        vw = "–" if vw is None or not math.isfinite(vw) else f"{vw:.3f}"
        lines.append(f"| {r['result']} | {r['scenario']} | {r['v_tgt'][0]:g} → {r['v_tgt'][1]:g} | {push} | {dt} | "
                     f"{r['a_tgt']:+.2f} | {r['a_meas']:+.2f} | {vw} | {r['branch']} |")
    return "\n".join(lines)
