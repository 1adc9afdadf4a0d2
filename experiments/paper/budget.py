"""A stage's config under a budget: the packaged config with the pipeline's inputs and the budget's sizes.

Pure functions on config dicts (`Config.model_dump(mode="json")`), and the TOML text `neuromech run`
reads. The smoke budget shrinks time (t_sim, settle, target switches, pushes) by one factor, keeps one
course, relaxes the steadiness bounds so that sub-second runs can count as steady, and runs few speeds.
"""
from __future__ import annotations

import json
import math
from typing import Any, Mapping

DT_GRID = 5e-4  # s: times are rounded to whole plant steps


def _on_grid(t: float) -> float:
    return round(round(t / DT_GRID) * DT_GRID, 6)


def shrink_time(cfg: dict, t_sim: float) -> dict:
    """`cfg` with t_sim set and settle, every target switch and every push window scaled by the same
    factor (rounded to whole 0.5 ms steps), so that a schedule keeps its shape."""
    f = t_sim / float(cfg["t_sim"])
    out = {**cfg, "t_sim": t_sim, "settle": _on_grid(float(cfg["settle"]) * f)}
    if cfg.get("schedule"):
        out["schedule"] = [{**s, "t_switch": [_on_grid(t * f) for t in s["t_switch"]]} for s in cfg["schedule"]]
    if cfg.get("push"):
        out["push"] = [{**p, "start": _on_grid(p["start"] * f), "duration": max(DT_GRID, _on_grid(p["duration"] * f))}
                       for p in cfg["push"]]
    return out


def apply_budget(cfg: dict, budget_name: str, budget: Mapping[str, Any], stage_sizes: Mapping[str, Any]) -> dict:
    """The config dict of a run stage under a budget. smoke: the budget's sizes for every stage; cpu and
    paper: the stage's own [stage.cpu] / [stage.paper] population and generations. An evaluation-only
    config (generations 0) stays one. A budget's `step` ("fused" or "jax") moves the stage onto that
    implementation of the step where its plant allows (`experiments.configs.config.on_step`)."""
    out = dict(cfg)
    evaluation = int(cfg.get("generations", 0)) == 0
    sizes = budget if budget_name == "smoke" else stage_sizes
    if "population" in sizes:
        out["population"] = int(sizes["population"])
    if "generations" in sizes and not evaluation:
        out["generations"] = int(sizes["generations"])
    if "sigma0" in sizes and budget_name != "smoke":  # the stage's own step size at this budget (its start's)
        out["sigma0"] = float(sizes["sigma0"])
    if "step" in budget:  # the budget's implementation of the step, where the stage's plant allows it
        from experiments.configs import config as config_mod
        out = config_mod.on_step(out, str(budget["step"]))
    if budget_name != "smoke":
        return out
    out = shrink_time(out, float(budget["t_sim"]))
    if "settle" in budget:
        out["settle"] = float(budget["settle"])
    out["checkpoint_every"] = 1
    for k in ("min_steps", "d_steady_max", "t_ds_max", "sigma0"):
        out[k] = budget[k]
    out["terrain"] = {**out["terrain"], "seeds": list(budget["terrain_seeds"])}
    if out.get("sweep"):
        out["sweep"], out["v_tgt"] = None, list(budget["speeds"])
    if out.get("dc") and out["dc"].get("search") and out["search"] == "dc":
        keep = [s for s in out["dc"]["search"] if s in budget["dc_search"]] or list(budget["dc_search"])
        out["dc"] = {**out["dc"], "search": keep}
    return out


def with_inputs(cfg: dict, init: Mapping[str, str | list[str]]) -> dict:
    """`cfg` whose [init] is exactly `init` (the pipeline's inputs replace the packaged paths)."""
    return {**cfg, "init": dict(init)}


# ---------------------------------------------------------------- TOML text (tomllib only reads)
def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "inf" if v == math.inf else "-inf" if v == -math.inf else "nan" if v != v else repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items() if x is not None) + " }"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def to_toml(cfg: Mapping[str, Any], header: str = "") -> str:
    """TOML text of a config dict: keys with None are left out (absent = the schema's 'not given')."""
    lines = [f"# {line}" for line in header.splitlines()]
    lines += [f"{k} = {_value(v)}" for k, v in cfg.items() if v is not None and not (isinstance(v, dict) and not v)]
    return "\n".join(lines) + "\n"
