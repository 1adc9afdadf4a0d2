"""What a result folder holds, in a biomechanist's words: per search its cost J and what that J says about
the gait, per rollout the speed it ran, its steps and whether (and where) it fell; then the commands that
look at it. `neuromech run` prints it when a search finishes.

Reads config.resolved.json and best_measures.json only (no simulation): the measures are those of the
stored best as the search scored it (`experiments.store.results.export`).
"""
from __future__ import annotations

import math
import os
from pathlib import Path

from experiments.store import results

# what each branch of paper Eq. (2) / Eq. (3) (optim.costs) says about the gait, and how its J is made
BRANCH_WORDS = {
    "success": "changed speed as commanded, every window within v_tol of its target (Eq. 3a: J = -1000 + the "
               "seconds it took to reach the new speed)",
    "steady": "a steady run (Eq. 2a: J = 100 x |average speed - target| in m/s + the cost of transport in "
              "J/(kg m))",
    "double_stance": "both feet on the ground at once: a walk, not a run (Eq. 2b: J = 1000 + 100 x the "
                     "double-stance seconds + the speed error)",
    "non_steady": "upright, but no repeating stride or fewer steps than min_steps (Eq. 2c: J = 2000 + the "
                  "stride-to-stride change)",
    "fall": "fell (Eq. 2d: J = 3000 - the metres run before the fall)",
}
J_MEANING = ("J is the cost of paper Eq. (2) (Eq. (3) for a speed change); lower is better. Its branch says "
             "which kind of gait it is: below 0 a speed change that succeeded, 0-500 a steady run, 1000-1500 "
             "a walk, 2000-2500 not steady, 2500-3000 a fall. A search over several courses takes their mean, "
             "over several schedules (acceleration and deceleration) their sum.")


def _num(v) -> float:
    """A measure from best_measures.json as a float (inf / nan are stored as strings)."""
    return float(v)


def _speeds(vs) -> str:
    vs = vs if isinstance(vs, list) else [vs]
    return ", ".join(f"{_num(v):.2f}" for v in vs) + " m/s"


def rollout_line(label: str, m: dict, window: str) -> str:
    """One rollout's measures (a best_measures.json scenario dict) in words."""
    steps = int(m["n_steps"])
    step_len = m.get("step_len_mean")
    x = _num(m["x_fall"])
    fell = f"FELL after {x:.1f} m" if m["fallen"] else f"did not fall ({x:.1f} m run)"
    parts = [f"ran {_speeds(m['v_avg'])} {window}", f"{steps} steps"
             + (f" of {_speeds(step_len)[:-4]} m" if step_len is not None else ""), fell]
    if _num(m.get("t_ds", 0.0)) > 0:
        parts.append(f"{_num(m['t_ds']):.2f} s with both feet down")
    cot = _num(m.get("cost_of_transport", math.nan))
    if math.isfinite(cot):
        parts.append(f"cost of transport {cot:.2f} J/(kg m)")
    if "grf_peak" in m and math.isfinite(_num(m["grf_peak"])):
        parts.append(f"peak ground force {_num(m['grf_peak']):.1f} body weights")
    return f"  {label}: " + ", ".join(parts)


def _shown(folder: Path) -> str:
    """The folder as the user would type it: relative to the current directory when inside it."""
    try:
        return os.path.relpath(folder) if not os.path.relpath(folder).startswith("..") else str(folder)
    except ValueError:  # another drive
        return str(folder)


def lines(folder: str | Path, max_rollouts: int = 6, max_searches: int = 8) -> list[str]:
    """The summary of a result folder (or a file in it), one string per line; at most `max_searches`
    searches (a sweep has 26) and `max_rollouts` rollout lines per search. ValueError naming the file when
    it is not a result folder."""
    res = results.result_dir(folder)
    cfg = results.read_config(res)
    stored = results.read_measures(res).get("searches", [])
    specs = {s.label: s for per in cfg.scenario_specs() for s in per}
    out = [f"{cfg.name}: what the search found ({_shown(res)})"]
    for i, s in enumerate(stored[:max_searches]):
        head = f"search {i}" + (f" (target {cfg.speeds[i]:.2f} m/s)" if cfg.search == "w"
                                else f" ({cfg.search_label(i)})" if cfg.search_label(i) else "")
        words = BRANCH_WORDS.get(s["branch"], s["branch"])
        out.append(f"{head}: J = {_num(s['best_J']):.4g}, branch '{s['branch']}': {words}")
        rolls = list(s["scenarios"].items())
        for label, m in rolls[:max_rollouts]:
            sp = specs.get(label)
            window = ("" if sp is None else f"over {sp.settle:g}-{sp.t_end:g} s (target {_speeds(list(sp.v_tgt))})"
                      if len(sp.v_tgt) == 1 else f"in its {len(sp.v_tgt)} windows (targets {_speeds(list(sp.v_tgt))})")
            out.append(rollout_line(label, m, window))
        if len(rolls) > max_rollouts:
            out.append(f"  ... and {len(rolls) - max_rollouts} more rollouts (`neuromech replay` lists them all)")
    if len(stored) > max_searches:
        out.append(f"... and {len(stored) - max_searches} more searches (`neuromech replay` lists them all)")
    if not stored:
        out.append("no best_measures.json yet: the search has not finished a generation")
    d = _shown(res)
    out += [J_MEANING, "next:",
            f"  neuromech plot {d}",
            "      the gait's figures (Fig. 3: joint angles, torques, ground force beside human running); "
            "simulates the best once",
            f"  neuromech replay {d} --video {d}/run.mp4",
            "      simulates it again, prints its measures and renders a video (`make video-deps` installs the "
            "renderer)",
            f"  neuromech export {d} --format opensim",
            "      its motion, ground forces and muscle activations for OpenSim (--format c3d for Mokka; "
            "docs/export.md)"]
    return out


def run_folder(config: str, out: str | None) -> Path:
    """The folder `neuromech run CONFIG [--out OUT]` wrote (`experiments.runs.run.run`'s rule: --out, else
    results/<the config's name>)."""
    from experiments.configs import config as config_mod
    return Path(out) if out else Path("results") / config_mod.load(config).name
