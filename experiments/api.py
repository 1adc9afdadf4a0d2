"""A stored result as a Python object: build a scenario, record a rollout, read the trajectory.

    from experiments.api import load_result
    res = load_result("results/paper/runner_3ms")
    traj = res.record(res.scenario(v_tgt=3.2, t_end=10.0, rough_seed=0), stride=10)
    traj.phi    # (n, 2, 3) rad inner joint angles [hip, knee, ankle] per leg (right, left)
    traj.grf    # (n, 2, 2) N ground force per foot [F_t, F_n]
    traj.grf_peak  # (n, 2) N largest F_n per foot over the steps since the last sample

`Result` holds the config a result was made with and its stored best (the parameter map whose z = 0 is
that best, exactly as `neuromech replay` uses it). `scenario` builds an `envs.scenario.ScenarioSpec` with
the result's own settle time and start speed unless told otherwise; `record` runs one recording rollout
(`envs.rollout.record_columns`) and returns its `envs.rollout.Trajectory` as NumPy arrays.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from envs import rollout, step
from envs.scenario import ScenarioSpec, stack
from experiments.runs import runner
from experiments.store import provenance, results
from experiments.configs.config import Config
from optim import maps


@dataclasses.dataclass(frozen=True)
class Result:
    """A result folder of `neuromech run`: its config, folder and stored best (`load_result`)."""

    folder: Path
    cfg: Config
    pmap: object  # stacked parameter map, leading axis n_search; z = 0 is the stored best

    @property
    def n_search(self) -> int:
        return self.cfg.n_search

    @property
    def provenance(self) -> dict | None:
        """The result's provenance.json (the plant it ran on, what it cost), or None when it has none."""
        return provenance.read(self.folder)

    def plant_statement(self) -> str:
        """One line: the plant `record` runs on here and whether it is the result's own."""
        return provenance.statement(self.folder, self.cfg, "Result.record runs")

    def scenario(self, v_tgt: float | Sequence[float], t_end: float, *, seg_start: Sequence[float] | None = None,
                 rough_seed: int | None = None, rough_start: float | None = None, settle: float | None = None,
                 v_start: float | None = None, label: str = "api") -> ScenarioSpec:
        """One rollout's scenario: target speed(s) v_tgt m/s (one per segment, segments starting at
        seg_start s, default one segment), t_end s long, flat ground or the rough section of rough_seed
        (from rough_start m, default the result's). settle s: the v_avg window starts this long after a
        segment (default the result's); v_start m/s: the running start (default the result's rule)."""
        v = (float(v_tgt),) if np.isscalar(v_tgt) else tuple(float(x) for x in v_tgt)
        starts = (0.0,) if seg_start is None else tuple(float(x) for x in seg_start)
        v0 = v_start if v_start is not None else self.cfg.start_speed_for(v)
        return ScenarioSpec(label, v, starts, float(t_end), self.cfg.settle if settle is None else float(settle),
                            rough_seed, self.cfg.terrain.rough_start if rough_start is None else float(rough_start),
                            v_start=float(v0))

    def params(self, spec: ScenarioSpec, search: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(w (n_seg, 64), dc (5,) SI) the stored best of `search` runs with on `spec`."""
        pm = maps.unstack(self.pmap, search)
        w, dc = pm.apply(jnp.zeros(pm.n_z, jnp.float32), jnp.asarray(spec.v_tgt, jnp.float32))
        return np.asarray(w), np.asarray(dc)

    def record(self, spec: ScenarioSpec, stride: int = 10, search: int = 0) -> rollout.Trajectory:
        """Run the stored best of `search` on `spec` and keep every `stride`-th step (NumPy arrays,
        leading axis = sample; `envs.rollout.Trajectory` lists the fields and units)."""
        n_steps = round(spec.t_end / self.cfg.dt)
        n_steps -= n_steps % stride
        if n_steps <= 0:
            raise ValueError(f"t_end = {spec.t_end} s is shorter than one stride ({stride} steps of {self.cfg.dt} s)")
        w, dc = self.params(spec, search)
        ec = step.EnvConsts.build(**self.cfg.env_kwargs())
        traj, _ = rollout.record_columns(ec, jnp.asarray(w)[None], jnp.asarray(dc)[None], stack([spec]), n_steps,
                                         stride)
        return jax.tree.map(lambda x: np.asarray(x)[0], traj)


def load_result(folder: str | Path) -> Result:
    """The result in `folder` (a result folder of `neuromech run`, or a file in it); ValueError naming
    the folder or file when it is not one, and naming the file and the key when its stored config lacks a
    key of today's config (never filled with today's default: `experiments.store.provenance`)."""
    res = results.result_dir(folder)
    cfg = results.read_config(res)
    return Result(folder=res, cfg=cfg, pmap=runner.result_maps(cfg, res))
