"""The adapter between a config and the search: the scenario columns, the parameter maps, the Problem.

The files a run writes and reads are `experiments.store.results`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import jax.numpy as jnp
import numpy as np

from envs import rollout, step
from envs.scenario import ScenarioSpec
from experiments.store import pinning, results
from experiments.configs.config import Config
from experiments.store.results import load_w, read_json, read_sweep
from neuromech import wparams
from optim import costs, maps
from optim.search import Problem


# ---------------------------------------------------------------- the environment (envs)
def build_columns(cfg: Config, specs: Sequence[ScenarioSpec] | None = None) -> rollout.Columns:
    """The scenario columns of `cfg` (`envs.rollout.Columns`): column c = search * n_per + j as in
    `cfg.scenario_specs()` (or the given `specs`), started at each spec's v_start, n_steps long.

    One-segment scenarios run on w[:, :, 0] (64,) per rollout. Multi-segment ones (speed changes under
    the K policy, where w changes with v_tgt) pass w (n_seg, 64): `envs.step.step` uses the row of
    the active segment (`envs.step.SEGMENT_W`).
    """
    specs = [s for per in cfg.scenario_specs() for s in per] if specs is None else list(specs)
    ec = step.EnvConsts.build(**cfg.env_kwargs())
    return rollout.Columns.build(ec, specs, cfg.n_steps)


# ---------------------------------------------------------------- parameter maps
def w_table() -> tuple[maps.WSpace, tuple[str, ...]]:
    """The bounds of w and its names (`neuromech.wparams`)."""
    return maps.WSpace.from_wparams(), tuple(wparams.NAMES)


def default_w() -> np.ndarray:
    return np.asarray(wparams.defaults(), np.float32)


def base_policy(cfg: Config, space: maps.WSpace, names) -> maps.KPolicy:
    """The starting K policy of a K search, or the fixed one of a dc search."""
    if cfg.init.K is not None:
        return maps.k_from_dict(read_json(cfg.init.K, "a K policy file"), space, names)
    if cfg.init.w_sweep is not None:
        rows = read_sweep(cfg.init.w_sweep)
        return maps.k_from_w(space, [r[0] for r in rows], [r[1] for r in rows], cfg.v_ref)  # least squares
    w0 = load_w(cfg.init.w) if cfg.init.w is not None else default_w()
    return maps.k_from_w(space, [cfg.v_ref], [w0], cfg.v_ref)


def build_maps(cfg: Config):
    """The stacked parameter map (leading axis n_search) of `cfg`, starting where `cfg.init` says."""
    space, names = w_table()
    if cfg.search == "w":
        if cfg.init.w_sweep is not None:
            rows = read_sweep(cfg.init.w_sweep, steady_only=False)
            near = lambda v: min(rows, key=lambda r: (r[3] > costs.STEADY, abs(r[0] - v)))[1]
            return maps.stack([maps.WMap.centred(space, near(v)) for v in cfg.speeds])
        w0 = load_w(cfg.init.w) if cfg.init.w is not None else default_w()
        return maps.stack([maps.WMap.centred(space, w0)] * cfg.n_search)
    policy = base_policy(cfg, space, names)
    if cfg.search == "K":
        return maps.stack([maps.KMap.around(policy)])
    dc0 = (maps.dc_from_dict(read_json(cfg.init.dc, "a dc file")) if cfg.init.dc is not None
           else maps.dc_from_io(cfg.dc.init))
    return maps.stack([maps.DcMap.build(policy, strat, dc0) for strat, _ in cfg.dc_groups()])


def build_problem(cfg: Config, pmap) -> Problem:
    """The Problem of `cfg` with the stacked parameter map `pmap`."""
    return Problem(pmap=pmap, weight=jnp.asarray(cfg.cost_weights(), jnp.float32), kind=cfg.cost_kind,
                   th=cfg.thresholds(), n_members=cfg.n_members).check()


def build(cfg: Config) -> tuple[Problem, rollout.Columns]:
    """(Problem, Columns) ready for `optim.search.Search`."""
    cols = build_columns(cfg)
    return build_problem(cfg, build_maps(cfg)).check(cols), cols


def labels(cfg: Config) -> list[list[str]]:
    """(n_search, n_per) scenario labels."""
    return [[s.label for s in per] for per in cfg.scenario_specs()]


def result_maps(cfg: Config, out: Path):
    """The stacked map whose z = 0 is the stored best of result folder `out` (for replay)."""
    out = Path(out)
    space, names = w_table()
    if cfg.search == "w":
        return maps.stack([maps.WMap.centred(space, load_w(out / results.w_file(cfg, i))) for i in range(cfg.n_search)])
    if cfg.search == "K":
        pol = maps.k_from_dict(read_json(out / results.K_FILE, "a K policy file"), space, names)
        return maps.stack([maps.KMap.around(pol)])
    pol = base_policy(pinning.pinned(cfg, out), space, names)  # the K this run started from
    return maps.stack([maps.DcMap.build(pol, strat, maps.dc_from_dict(read_json(out / results.dc_file(cfg, i), "a dc file")))
                       for i, (strat, _) in enumerate(cfg.dc_groups())])
