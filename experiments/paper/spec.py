"""The pipeline file (`experiments/paper/pipeline.toml`) as frozen data: stages in order, budgets, rules.

A bad file is refused with one line naming the file, the key and what is allowed (`PipelineError`).
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

PIPELINE_FILE = Path(__file__).resolve().parent / "pipeline.toml"
REPO = Path(__file__).resolve().parents[2]
BUDGETS = ("smoke", "cpu", "paper")
KINDS = ("run", "speedmap", "figures", "robustness")
RUN_KEYS = ("population", "generations", "max_minutes", "sigma0")


class PipelineError(ValueError):
    """A pipeline file or a `reproduce` request that cannot be used (the message names file and key)."""


@dataclass(frozen=True)
class Stage:
    """One stage: `kind` run (a config), speedmap, figures or robustness; inputs map an [init] key (or,
    for the tool stages, a name) to a path under the pipeline's output folder."""

    name: str
    item: str
    kind: str
    config: str | None = None
    inputs: Mapping[str, str] = field(default_factory=dict)
    budgets: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)  # cpu / paper: population, ...

    def upstream(self) -> tuple[str, ...]:
        """The stages this one reads from (first path component of each input)."""
        return tuple(dict.fromkeys(p.split("/")[0] for p in self.inputs.values()))


@dataclass(frozen=True)
class Pipeline:
    stages: tuple[Stage, ...]
    budgets: Mapping[str, Mapping[str, Any]]
    early_stop: Mapping[str, float]
    counting: Mapping[str, Any]
    source: str

    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.stages)

    def on_step(self, budget_name: str, step: str) -> "Pipeline":
        """This pipeline with `budget_name` run on the implementation `step` ("fused" or "jax") where a stage's
        plant allows it: the same budget on another implementation of the same plant, e.g. the paper budget on
        the fused kernel of a many-core CPU host (the stage's provenance.json records which one ran)."""
        from experiments.configs.config import STEPS
        if step not in STEPS:
            raise PipelineError(f"--step {step}: allowed: {', '.join(STEPS)}")
        return replace(self, budgets={**self.budgets, budget_name: {**self.budget(budget_name), "step": step}})

    def stage(self, name: str) -> Stage:
        for s in self.stages:
            if s.name == name:
                return s
        raise PipelineError(f"--stage {name}: no such stage; the stages are {', '.join(self.names())}")

    def budget(self, name: str) -> Mapping[str, Any]:
        if name not in BUDGETS:
            raise PipelineError(f"--budget {name}: allowed: {', '.join(BUDGETS)}")
        return self.budgets[name]


def _need(cond: bool, src: str, key: str, msg: str) -> None:
    if not cond:
        raise PipelineError(f"{src}: {key}: {msg}")


def parse(data: dict, src: str) -> Pipeline:
    """Validate the TOML data of a pipeline file; every stage may read only stages before it."""
    for k in data:
        _need(k in ("early_stop", "counting", "budget", "stage"), src, k,
              "unknown key; allowed: early_stop, counting, budget, stage")
    budgets = data.get("budget", {})
    for b in BUDGETS:
        _need(b in budgets, src, f"budget.{b}", "missing")
        _need(budgets.get(b, {}).get("step", "jax") in ("jax", "fused"), src, f"budget.{b}.step",
              "the implementation of the step: jax or fused")
    es = data.get("early_stop", {})
    for k in ("chunk", "patience", "min_delta"):
        _need(isinstance(es.get(k), (int, float)) and es[k] > 0, src, f"early_stop.{k}", "a number > 0")
    cnt = data.get("counting", {})
    _need(isinstance(cnt.get("min_fraction"), (int, float)) and 0 < cnt["min_fraction"] <= 1, src,
          "counting.min_fraction", "a number in (0, 1]")
    stages, seen = [], set()
    for i, s in enumerate(data.get("stage", [])):
        key = f"stage.{i}"
        for k in s:
            _need(k in ("name", "item", "kind", "config", "inputs", "cpu", "paper"), src, f"{key}.{k}",
                  "unknown key; allowed: name, item, kind, config, inputs, cpu, paper")
        name = s.get("name")
        _need(isinstance(name, str) and name.replace("_", "").isalnum() and name not in seen, src, f"{key}.name",
              "a distinct name of letters, digits and _")
        _need(s.get("kind") in KINDS, src, f"{key}.kind", f"one of {', '.join(KINDS)}")
        _need((s["kind"] == "run") == isinstance(s.get("config"), str), src, f"{key}.config",
              "a config name for a run stage, none for the others")
        inputs = s.get("inputs", {})
        for k, p in inputs.items():
            _need(isinstance(p, str) and p.split("/")[0] in seen, src, f"{key}.inputs.{k}",
                  f"a path under a stage before this one ({', '.join(sorted(seen)) or 'none'})")
        bud = {}
        for b in ("cpu", "paper"):
            t = s.get(b, {})
            for k, v in t.items():
                if k == "start":  # the config's [init] at this budget, in place of the inputs' (a seed file)
                    _need(isinstance(v, dict) and all(isinstance(x, str) and (REPO / x).is_file() for x in v.values()),
                          src, f"{key}.{b}.start", "a table of [init] keys to files in the repository")
                    continue
                _need(k in RUN_KEYS and isinstance(v, (int, float)) and v > 0, src, f"{key}.{b}.{k}",
                      f"one of {', '.join(RUN_KEYS)} (a number > 0), or start")
            bud[b] = dict(t)
        stages.append(Stage(name=name, item=str(s.get("item", "")), kind=s["kind"], config=s.get("config"),
                            inputs=dict(inputs), budgets=bud))
        seen.add(name)
    _need(bool(stages), src, "stage", "at least one stage")
    return Pipeline(stages=tuple(stages), budgets=budgets, early_stop=es, counting=cnt, source=src)


def load(path: str | Path = PIPELINE_FILE) -> Pipeline:
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise PipelineError(f"{p}: {e}") from None
    return parse(data, p.name if p == PIPELINE_FILE else str(p))
