"""Running one stage of the pipeline into OUT/<stage>/, from the folders of the stages before it.

Each kind reuses its command: a `run` stage is `experiments.runs.run.run` (checkpoints, `--resume`,
`--max-minutes`, [init] pinning), `speedmap`, `figures` and `robustness` are the `neuromech speedmap`,
`plot` and `robustness` commands (`neuromech`'s own parsers of them), pointed at the upstream folders. A finished
stage writes OUT/<stage>/stage.json: budget, inputs (path under OUT and sha256), wall time, machine.
"""
from __future__ import annotations

import hashlib
import json
import os
import platform
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any, Callable, Mapping

from experiments.paper import budget as budget_mod
from experiments.paper.spec import Pipeline, PipelineError, Stage
from optim import checkpoint

STAGE_FILE = "stage.json"
EXIT_STOPPED = 3  # as `neuromech run`: stopped by --max-minutes, checkpointed; --resume continues


def machine() -> str:
    """CPU model and core count of this host (what a stage's wall time was measured on)."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()}-core {model}"


def sha256(path: Path) -> str:
    """sha256 of a file, or of a folder's files (names and contents, sorted; checkpoints left out)."""
    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file()
                                                 and "checkpoints" not in p.relative_to(path).parts)
    for f in files:
        h.update(str(f.relative_to(path.parent if path.is_file() else path)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def rel(path: Path) -> str:
    """A path as the stage files store it: relative to the current directory when under it."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def resolve_inputs(stage: Stage, out: Path) -> dict[str, Path]:
    """The stage's inputs as paths under `out`; PipelineError naming the first one that is missing."""
    paths = {k: out / p for k, p in stage.inputs.items()}
    for k, p in paths.items():
        if not p.exists():
            raise PipelineError(f"stage {stage.name}: input {k} = {p} does not exist; run stage "
                                f"{stage.inputs[k].split('/')[0]} first (neuromech reproduce --stage ...)")
    return paths


def done(out: Path, stage: Stage, budget_name: str) -> dict | None:
    """The stage.json of a finished stage at this budget, else None."""
    f = out / stage.name / STAGE_FILE
    if not f.is_file():
        return None
    d = json.loads(f.read_text())
    return d if d.get("status") == "done" and d.get("budget") == budget_name else None


def changed_inputs(out: Path, rec: Mapping[str, Any]) -> list[str]:
    """The inputs a finished stage's stage.json (`rec`) read whose files under `out` differ now (sha256), or
    are gone: an upstream stage ran again since, so this stage's folder is of the upstream's earlier state."""
    return [k for k, v in rec.get("inputs", {}).items()
            if not (out / v["path"]).exists() or sha256(out / v["path"]) != v["sha256"]]


def _record(out: Path, stage: Stage, budget_name: str, inputs: Mapping[str, Path], status: str, wall_s: float,
            extra: Mapping[str, Any] | None = None) -> dict:
    d = {"stage": stage.name, "item": stage.item, "kind": stage.kind, "config": stage.config, "budget": budget_name,
         "status": status, "inputs": {k: {"path": str(p.relative_to(out)), "sha256": sha256(p)} for k, p in inputs.items()},
         "wall_s": round(wall_s, 1), "machine": machine(), "date": time.strftime("%Y-%m-%d", time.gmtime()),
         **(extra or {})}
    checkpoint.write_json(out / stage.name / STAGE_FILE, d)
    return d


# ---------------------------------------------------------------- run stages
def stage_config_text(pipe: Pipeline, stage: Stage, budget_name: str, inputs: Mapping[str, Path]) -> str:
    """The TOML that `neuromech run` reads for this stage: the packaged config, the budget, the inputs."""
    from experiments.configs import config as config_mod
    cfg = config_mod.load(stage.config).model_dump(mode="json")
    sizes = stage.budgets.get(budget_name, {})
    cfg = budget_mod.apply_budget(cfg, budget_name, pipe.budget(budget_name), sizes)
    if "start" in sizes:  # this budget's own start (a seed file in the repository) instead of the inputs'
        cfg = budget_mod.with_inputs(cfg, dict(sizes["start"]))
    elif inputs:
        cfg = budget_mod.with_inputs(cfg, {k: rel(p) for k, p in inputs.items()})
    elif "first_init" in pipe.budget(budget_name):  # the first stage's start under this budget
        cfg = budget_mod.with_inputs(cfg, dict(pipe.budget(budget_name)["first_init"]))
    text = budget_mod.to_toml(cfg, f"stage {stage.name} of experiments/paper/pipeline.toml, budget {budget_name}, "
                                   f"from experiments/configs/{stage.config}.toml")
    config_mod.validate(tomllib.loads(text), f"stage {stage.name}")  # refused here, not mid-run
    return text


def improved(history: list[dict], patience: int, min_delta: float) -> bool:
    """Whether any search's best-so-far J fell by more than min_delta over the last `patience` generations."""
    by_search: dict[int, dict[int, float]] = {}
    for r in history:
        by_search.setdefault(int(r["search"]), {})[int(r["generation"])] = float(r["best_so_far"])
    for rows in by_search.values():
        g = max(rows)
        if g < patience:
            return True
        if rows[g - patience] - rows[g] > min_delta:
            return True
    return False


def run_stage_search(pipe: Pipeline, stage: Stage, budget_name: str, out: Path, inputs: Mapping[str, Path],
                     resume: bool, log: Callable[[str], None], max_minutes: float | None = None) -> tuple[str, dict]:
    """`neuromech run` of the stage's config into OUT/<stage>; the paper budget in early-stop chunks."""
    from experiments.runs import run
    from experiments.store import results
    dest = out / stage.name
    text = stage_config_text(pipe, stage, budget_name, inputs)
    # `neuromech run` reads a TOML file: a temporary one (the run keeps config.resolved.json; a --resume
    # regenerates the same text, and run refuses one whose config differs)
    tmp = tempfile.NamedTemporaryFile("w", suffix=".toml", prefix=f"{stage.name}_", delete=False)
    with tmp:
        tmp.write(text)
    cfg_file = Path(tmp.name)
    try:
        return _run_chunks(pipe, stage, budget_name, dest, cfg_file, text, resume, log, max_minutes)
    finally:
        cfg_file.unlink(missing_ok=True)


def _run_chunks(pipe: Pipeline, stage: Stage, budget_name: str, dest: Path, cfg_file: Path, text: str,
                resume: bool, log: Callable[[str], None], max_minutes: float | None = None) -> tuple[str, dict]:
    from experiments.runs import run
    from experiments.store import results
    bud = pipe.budget(budget_name)
    G = int(tomllib.loads(text)["generations"])
    minutes = stage.budgets.get(budget_name, {}).get("max_minutes", bud.get("max_minutes"))
    if max_minutes is not None:
        minutes = max_minutes if minutes is None else min(float(minutes), max_minutes)
    t0 = time.perf_counter()
    chunk = int(pipe.early_stop["chunk"]) if bud.get("early_stop") and G > 0 else G
    target, status, early = 0, "done", False
    have = resume and (dest / results.CONFIG_FILE).is_file()
    while True:
        hist = results.read_history(dest) if (dest / "history.csv").is_file() and have else []
        g_done = 1 + max((int(r["generation"]) for r in hist), default=-1)
        target = min(G, max(g_done, target) + chunk) if chunk else 0
        left = None if minutes is None else float(minutes) - (time.perf_counter() - t0) / 60.0
        if left is not None and left <= 0:
            status = "stopped"
            break
        # an evaluation (generations 0) has no checkpoint to continue: it is evaluated again
        code = run.run(run.RunArgs(config=str(cfg_file), out=str(dest), resume=have and G > 0,
                                   overwrite=have and G == 0, generations=target, max_minutes=left))
        have = True
        if code == EXIT_STOPPED:
            status = "stopped"
            break
        if code != 0:
            raise PipelineError(f"stage {stage.name}: neuromech run ended with status {code}")
        if target >= G:
            break
        hist = results.read_history(dest)
        if not improved(hist, int(pipe.early_stop["patience"]), float(pipe.early_stop["min_delta"])):
            log(f"[reproduce] {stage.name}: no best-so-far J improved by more than "
                f"{pipe.early_stop['min_delta']} over {pipe.early_stop['patience']} generations: early stop at {target}")
            early = True
            break
    hist = results.read_history(dest) if (dest / "history.csv").is_file() else []
    gens = 1 + max((int(r["generation"]) for r in hist), default=-1)
    conf = tomllib.loads(text)
    return status, {"population": conf["population"], "generations": gens, "generations_planned": G,
                    "early_stop": early, "backend": conf.get("backend")}


# ---------------------------------------------------------------- tool stages (the CLI commands)
def _provenance(dest: Path, upstream: Path, wall_s: float, step: str) -> None:
    """provenance.json of a tool stage's output (a speed map, figures, robustness reports): the plant of the
    result it simulated (its stored config, on this host now, on the implementation `step` the tool ran
    where the plant allows it) and what the tool cost."""
    from experiments.configs import config as config_mod
    from experiments.store import provenance, results
    cfg = results.read_config(upstream)
    cfg = config_mod.validate(config_mod.on_step(cfg.model_dump(mode="json"), step), f"{rel(upstream)} on {step}")
    prov = provenance.record(dest, cfg, generations=0, wall_s=wall_s, process_s=wall_s, first_generation=0)
    prov["notes"] = f"{dest.name}: a tool stage of experiments/paper/pipeline.toml on {rel(upstream)}"
    checkpoint.write_atomic(dest / provenance.PROVENANCE_FILE, provenance.text(prov))


def _cli(argv: list[str]) -> int:
    """A `speedmap` or `robustness` command, parsed as `neuromech` parses it, by the parser of those commands
    (the pipeline stands below the command line: `experiments.cli` imports it, not the other way round)."""
    import argparse
    from experiments.robustness import cli
    p = argparse.ArgumentParser(prog="neuromech")
    cli.add_commands(p.add_subparsers(dest="command", required=True))
    args = p.parse_args(argv)
    return int(args.func(args) or 0)


def _t_args(bud: Mapping[str, Any]) -> list[str]:
    """Rollout length and window of the constant-speed tools: the smoke budget's short runs."""
    if "t_sim" not in bud:
        return []
    return ["--t-sim", f"{float(bud['t_sim']):g}", "--settle", f"{float(bud.get('settle', 0.0)):g}"]


def _step(bud: Mapping[str, Any]) -> str:
    """The budget's implementation of the step (`step`, default the JAX step)."""
    return str(bud.get("step", "jax"))


def run_speedmap(pipe: Pipeline, stage: Stage, budget_name: str, out: Path, inputs: Mapping[str, Path]) -> dict:
    bud = pipe.budget(budget_name)
    t0 = time.perf_counter()
    code = _cli(["speedmap", str(inputs["result"]), "--out", str(out / stage.name), "--targets",
                 str(bud["speedmap_targets"]), "--max-evals", str(bud["speedmap_evals"]), "--step", _step(bud),
                 *_t_args(bud)])
    _provenance(out / stage.name, inputs["result"], time.perf_counter() - t0, _step(bud))
    return {"converged": code == 0, "step": _step(bud)}


def run_figures(pipe: Pipeline, stage: Stage, budget_name: str, out: Path, inputs: Mapping[str, Path]) -> dict:
    """The budget's figures of each upstream result into OUT/figures/<name>/; a K result's Fig. 4 draws
    K ∘ f with the speedmap stage's map (none where that stage did not converge)."""
    from experiments.figures import plots
    bud = pipe.budget(budget_name)
    smap = inputs["speedmap"] / "speedmap.json" if "speedmap" in inputs else None
    made = {}
    for name, figs in bud["figures"].items():
        t0 = time.perf_counter()
        k = _kind(inputs[name])[0] == "K"
        files = plots.plot_result(inputs[name], figs, t_sim=bud.get("t_sim"), out_dir=out / stage.name / name,
                                  speedmap=(smap if smap is not None and smap.is_file() else False) if k else None)
        _provenance(out / stage.name / name, inputs[name], time.perf_counter() - t0, "jax")  # recordings: JAX
        made[name] = sorted(f"fig{n}" for n in files)
    return {"figures": made}


def _kind(result: Path) -> tuple[str, bool]:
    """(search, has schedules) of a result folder, from its config.resolved.json."""
    d = json.loads((result / "config.resolved.json").read_text())
    return d["search"], bool(d.get("schedule"))


ROBUSTNESS_INPUT = "robustness_input.json"  # which upstream state and which commands a robustness folder is of


def run_robustness(pipe: Pipeline, stage: Stage, budget_name: str, out: Path, inputs: Mapping[str, Path],
                   resume: bool = False) -> dict:
    """Each upstream result on unseen courses (constant speeds; a K also through its speed map; speed
    changes on their own schedules) on the budget's implementation of the step, then the same under each
    CPU ISA of the budget (on the JAX step: the ISA is XLA:CPU's). Each result's folder ends with
    robustness_input.json (the result's sha256 and the commands); with `resume`, a result whose file says
    the same result and the same commands is not run again (the stage's results are independent: a stage cut
    by a time-limited command continues where it stopped)."""
    bud = pipe.budget(budget_name)
    seeds, conds, isas = str(bud["robustness_seeds"]), ",".join(bud["robustness_conditions"]), list(bud["isas"])
    smap = inputs["speedmap"] / "speedmap.json" if "speedmap" in inputs else None  # a converged map only
    ran = {}
    for name, res in inputs.items():
        if name == "speedmap":
            continue
        search, change = _kind(res)
        dest = out / stage.name / name
        jobs = []
        if search == "w" or (search == "K" and not _is_eval(res)):
            extra = ["--speedmap", str(smap)] if search == "K" and smap is not None and smap.is_file() else []
            jobs.append(["robustness", str(res), "--out", str(dest), "--seeds", seeds, "--conditions", conds,
                         "--step", _step(bud), *_t_args(bud), *extra])
        if change:
            jobs.append(["robustness", str(res), "--change", "--out", str(dest), "--seeds", seeds,
                         "--conditions", conds, "--step", _step(bud)])
        key = {"input": str(res.relative_to(out)), "sha256": sha256(res), "isas": isas,
               "commands": [[a if not a.startswith(str(out)) else str(Path(a).relative_to(out)) for a in argv]
                            for argv in jobs]}
        if resume and (dest / ROBUSTNESS_INPUT).is_file() and json.loads((dest / ROBUSTNESS_INPUT).read_text()) == key:
            ran[name] = len(jobs)
            continue
        t0 = time.perf_counter()
        for argv in jobs:
            _cli(argv)
            if isas:
                _cli([*argv, "--isas", ",".join(isas)])
        _provenance(dest, res, time.perf_counter() - t0, _step(bud))
        checkpoint.write_json(dest / ROBUSTNESS_INPUT, key)
        ran[name] = len(jobs)
    return {"robustness": ran, "isas": isas, "seeds": seeds, "conditions": list(bud["robustness_conditions"]),
            "step": _step(bud), "isa_step": "jax"}


def _is_eval(res: Path) -> bool:
    return int(json.loads((res / "config.resolved.json").read_text()).get("generations", 0)) == 0


TOOLS = {"speedmap": run_speedmap, "figures": run_figures, "robustness": run_robustness}


def run_stage(pipe: Pipeline, stage: Stage, budget_name: str, out: Path, resume: bool,
              log: Callable[[str], None], max_minutes: float | None = None) -> dict:
    """Run one stage (its inputs must exist); returns its stage.json. max_minutes: a wall budget of this
    call on top of the stage's own (a run stage stops checkpointed; the tool stages are not split)."""
    inputs = resolve_inputs(stage, out)
    t0 = time.perf_counter()
    if stage.kind == "run":
        status, extra = run_stage_search(pipe, stage, budget_name, out, inputs, resume, log, max_minutes)
        if "start" in stage.budgets.get(budget_name, {}):  # where it started instead of the inputs
            extra = {**extra, "start": dict(stage.budgets[budget_name]["start"])}
    else:
        (out / stage.name).mkdir(parents=True, exist_ok=True)
        tool = TOOLS[stage.kind]
        status, extra = "done", (tool(pipe, stage, budget_name, out, inputs, resume=resume) if tool is run_robustness
                                 else tool(pipe, stage, budget_name, out, inputs))
    extra = {**extra, "step": _step(pipe.budget(budget_name))}  # the implementation it ran on (budget or --step)
    return _record(out, stage, budget_name, inputs, status, time.perf_counter() - t0, extra)
