"""Beyond the paper: robustness of a speed-change result on its own schedules (`neuromech robustness --change`).

`experiments.robustness.trials` runs a result's final policy at constant commanded speeds. A K, Δc, push or
Fig. 6 result is a claim about a speed change, so this re-runs its stored best on its own schedules
(the Eq. (3) rollouts it was searched or evaluated on: acc 2.4 -> 3.9 m/s, dec 3.9 -> 2.4 m/s, a
pushed acceleration, the Fig. 6 track) under the same test conditions (`robustness.default_conditions`:
unseen +-2 / +-3 cm courses, flat, dt / 2, dt / 2 on the courses, sensor noise), and two of its own:
switch_phase, flat ground with each run's target switches (and pushes) moved by up to +-0.4 s, about a
stride, so that the command changes at other phases of the gait, and the same at dt / 2. The rollout length
and v_avg windows of the result's config. Each condition replaces the config's courses by an ensemble
(`experiments.configs.ensemble.Robust`: the unseen seeds, their height bound, the noise; flat ground: one
member of roughness 0), so all its rollouts are one batched evaluation (`optim.search.evaluate_point`).

Per search and schedule: the fraction of runs in Eq. (3a) success ("on speed": steady and every
v_avg window within v_tol of its target, the §III-C bound kept where the config has one), the
fraction running (Eq. (2) branch success or steady), and for a two-target schedule the average
acceleration a = (v_avg,2 - v_avg,1) / Δt of the successful runs, Δt the Eq. (3a) time to reach
the new target (as `neuromech accel` reads it from best_measures.json). Written to
RESULT/robustness_change.json and .md (atomic).
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from experiments.robustness import trials
from experiments.robustness.report import CONDITIONS, fmt, thresholds_json, condition_head

CHANGE_CONDITIONS = CONDITIONS + trials.CHANGE_ONLY
FILE = "robustness_change"  # RESULT/robustness_change.json, .md


def condition_config(cfg, cond: trials.Condition):
    """`cfg` with its courses replaced by those of `cond` (an ensemble of the unseen seeds, or one flat
    member) and dt by cond.dt; the schedules, pushes, windows and thresholds are kept."""
    from experiments.configs import config as config_mod
    d = cfg.model_dump()
    rough = cond.terrain == "rough"
    d["terrain"] = {**d["terrain"], "kind": "flat", "seeds": [0]}
    many = rough or cond.switch_jitter_s > 0  # one run per seed (flat: the seeds only index the runs)
    d["robust"] = {"seeds": list(cond.seeds) if many else [0], "roughness": cond.rough_amp if rough else 0.0,
                   "sensor_noise": cond.sensor_noise, "switch_jitter_s": cond.switch_jitter_s}
    d["dt"] = cond.dt
    if cond.backend is not None:  # the condition's implementation of the step (Condition.on_step)
        d["backend"] = cond.backend
    return config_mod.validate(d, f"{cfg.name}: robustness condition {cond.name}")


def used_seeds(cfg) -> set[int]:
    """The terrain seeds a config searched on (its courses and its ensemble's)."""
    used = set(cfg.terrain.seeds) if cfg.terrain.kind == "rough" else set()
    if cfg.robust is not None and cfg.robust.seeds is not None and cfg.robust.roughness != 0.0:
        used |= set(cfg.robust.seeds)
    if cfg.robust is not None and cfg.robust.seeds is None:
        used |= {s for s, *_ in cfg.robust.courses() if s is not None}
    return used


def summarise_change(labels: Sequence[str], v_tgt, seg_start, branch, v_avg, t_reach) -> list[dict]:
    """Per base schedule (label without the member suffix `_m<e>`): runs, running and successful
    counts, and the accelerations of the successful runs of a two-target schedule.

    labels (C,); v_tgt, seg_start, v_avg, t_reach (C, n_seg); branch (C,) int (`optim.costs` codes)."""
    from optim import costs
    groups: dict[str, list[int]] = {}
    for c, lab in enumerate(labels):
        groups.setdefault(lab.rsplit("_m", 1)[0], []).append(c)
    rows = []
    for lab, cols in groups.items():
        b = np.asarray(branch)[cols]
        ok = b == costs.SUCCESS
        vt = np.asarray(v_tgt, np.float64)[cols[0]]
        run = b <= costs.STEADY
        err = np.abs(np.asarray(v_avg, np.float64)[cols] - vt)[run]  # (running, n_seg) m/s
        row = {"schedule": lab, "v_tgt": vt.tolist(), "n_runs": len(cols), "n_running": int(np.sum(b <= costs.STEADY)),
               "n_success": int(ok.sum()),
               "dv_abs_mean": err.mean(axis=0).tolist() if err.size else None, "branches": {n: int(np.sum(b == k)) for k, n in enumerate(costs.BRANCH_NAMES)}}
        if vt.size == 2:
            dt = np.asarray(t_reach, np.float64)[cols, 1] - np.asarray(seg_start, np.float64)[cols, 1]
            va = np.asarray(v_avg, np.float64)[cols]
            a = (va[:, 1] - va[:, 0]) / np.where(dt > 0, dt, np.nan)
            a = a[ok & np.isfinite(a)]
            row |= {"a_mean": float(a.mean()) if a.size else None, "a_min": float(a.min()) if a.size else None,
                    "a_max": float(a.max()) if a.size else None}
        rows.append(row)
    return rows


def evaluate_condition(res_dir: Path, cfg, cond: trials.Condition, evaluate=None) -> list[dict]:
    """Rows (`summarise_change`, plus the search's label) of the stored best of every search of the
    result in `res_dir` under `cond`; one batched rollout."""
    import jax

    from envs import rollout
    from experiments.runs import runner
    from optim import costs
    from optim.search import evaluate_point
    c = condition_config(cfg, cond)
    cols = runner.build_columns(c)
    problem = runner.build_problem(c, runner.result_maps(c, res_dir)).check(cols)
    _, _, m = evaluate_point(problem, cols, np.zeros((problem.n_search, problem.n_z), np.float32), 1,
                             evaluate or rollout.evaluate)
    S, n = problem.n_search, cols.n_sc // problem.n_search
    sc = jax.tree.map(lambda x: x.reshape((S, n) + x.shape[1:]), cols.scen)
    b = np.asarray(jax.vmap(jax.vmap(lambda mm, ss: costs.branch_change(mm, ss, problem.th)))(m, sc))
    out = []
    for i, labs in enumerate(runner.labels(c)):
        take = lambda x: np.asarray(x)[i]
        for r in summarise_change(labs, take(sc.v_tgt), take(sc.seg_start), b[i], take(m.v_avg), take(m.t_reach)):
            out.append({"search": i, "search_label": c.search_label(i), **r})
    return out


def run_change(result: str | Path, *, seeds: Sequence[int] = trials.DEFAULT_SEEDS,
               condition_names: Sequence[str] = CHANGE_CONDITIONS, out: str | Path | None = None,
               log: Callable[[str], None] | None = None, evaluate=None,
               step: str | None = None) -> tuple[dict, list[Path]]:
    """Evaluate every search of a speed-change `result` under the conditions; write
    robustness_change.json / .md into `out` (default the result folder). step: the implementation of the
    step, as `experiments.robustness.trials.run_result`. Returns (report, files)."""
    from experiments.store import results
    from optim import checkpoint
    res_dir = results.result_dir(result)
    cfg = results.read_config(res_dir)
    if cfg.search == "w" or not cfg.schedule:
        raise ValueError(f"{res_dir}: --change needs a K, dc or push result with schedules (this is a "
                         f"{cfg.search} result); use neuromech robustness without --change")
    conds = trials.default_conditions(cfg.dt, cfg.t_sim, cfg.settle, seeds, cfg.terrain.rough_start,
                                          condition_names, getattr(cfg, "backend", None), cfg.start_speed,
                                          step, cfg.substeps, plant=cfg.plant_keys())
    clash = used_seeds(cfg) & set(int(s) for s in seeds)
    if clash and any(c.terrain == "rough" for c in conds):
        raise ValueError(f"seeds {sorted(clash)} were used by the search of {res_dir} (its config's terrain.seeds "
                         "or [robust]); robustness needs seeds never searched on")
    th = cfg.thresholds()
    rows = []
    for cond in conds:
        if log is not None:
            n_roll = sum(len(per) for per in condition_config(cfg, cond).scenario_specs())
            log(f"[robustness --change] {cond.name}: {cfg.n_search} search(es), {n_roll} rollouts "
                f"({cond.n_runs} per schedule), dt {cond.dt:g} s, {cond.n_steps} steps")
        per = evaluate_condition(res_dir, cfg, cond, evaluate)
        n = sum(r["n_runs"] for r in per)
        rows.append({**cond.as_dict(), "frac_running": sum(r["n_running"] for r in per) / n,
                     "frac_on_speed": sum(r["n_success"] for r in per) / n, "per_schedule": per})
    report = {"result": str(res_dir), "name": cfg.name, "search": cfg.search,
              "thresholds": thresholds_json(th), "conditions": rows}
    dest = Path(out) if out is not None else res_dir
    checkpoint.write_json(dest / f"{FILE}.json", report)
    checkpoint.write_atomic(dest / f"{FILE}.md", markdown(report) + "\n")
    return report, [dest / f"{FILE}.json", dest / f"{FILE}.md"]


def markdown(report: dict) -> str:
    """The speed-change robustness report: one table per condition."""
    th = report["thresholds"]
    lines = [f"# Speed-change robustness of `{report['name']}`", "",
             f"Each search's stored best on its own schedules. Success = Eq. (3a): steady and every v_avg window "
             f"within {th['v_tol']} m/s of its target; running = Eq. (2) success or steady; a = Δv_avg / Δt of the "
             "successful runs (Δt: time to reach the new target); |Δv| = |v_avg − v_tgt| of each window over the running runs.", ""]
    for c in report["conditions"]:
        lines += condition_head(c, "Eq. (3a) success") + [
                  "| search | schedule | running | success | a mean (min … max) m/s² | mean \\|Δv\\| per window (m/s) |",
                  "|---|---|---|---|---|---|"]
        for r in c["per_schedule"]:
            dv = "–" if not r.get("dv_abs_mean") else ", ".join(f"{x:.2f}" for x in r["dv_abs_mean"])
            acc = "–" if "a_mean" not in r else f"{fmt(r['a_mean'], '+.2f')} ({fmt(r['a_min'], '+.2f')} … {fmt(r['a_max'], '+.2f')})"
            lines.append(f"| {r['search']} | {r['schedule']} | {r['n_running']}/{r['n_runs']} | "
                         f"{r['n_success']}/{r['n_runs']} | {acc} | {dv} |")
        lines.append("")
    return "\n".join(lines)
