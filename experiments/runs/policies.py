"""A stored result as the final controller, and the speed map run against the real environment.

`load_policy` turns a result folder of `neuromech run` into a `FinalPolicy` (w, K, or K + Δc, with
its speed map if one is stored); `constant_speed_rollouts` builds the batched constant-target
rollouts of the environment (through `experiments.runs.runner`); `env_speed_evaluator` is the
`evaluate_speeds` that `optim.speedmap.calibrate` needs; `refine` runs the joint K + f CMA-ES of
`optim.speedmap.KFMap` on the environment. These live here, not in `optim`, because they read
configs and build environments (dependencies point model <- env <- optim <- experiments).
"""
from __future__ import annotations

import dataclasses
import json
import re
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from experiments.configs import config as config_mod
from experiments.runs import runner
from experiments.store import pinning, provenance, results
from optim import checkpoint, costs, maps
from optim.search import Search
from optim.speedmap import ACCEPT, DEFAULT_TARGETS, ConstantW, MappedPolicy, PerSpeedW, SpeedMap, load, refine_problem, save, steady_speed


# ---------------------------------------------------------------- a stored result as a policy
@dataclasses.dataclass
class FinalPolicy:
    """What a result folder holds as the final controller (host side).

    kind: "w" (ConstantW; several speeds: PerSpeedW, each speed its own w), "K" or "dc" (K policy; dc: with the stored Δc);
    base: an object with `.w(v)`; dc_si (5,) SI; smap: a speed map or None; v_speeds: the speeds the
    result was made for (w: its v_tgt; K, dc: its schedules' targets); cfg: the result's Config.
    """

    kind: str
    base: Any
    dc_si: np.ndarray
    smap: SpeedMap | None
    v_speeds: tuple[float, ...]
    cfg: Any
    source: str

    @property
    def policy(self):
        """`.w(v)`: the controller's w at target speed v (at f(v) with a speed map)."""
        return self.base if self.smap is None else MappedPolicy(policy=self.base, smap=self.smap)

    def describe(self) -> dict:
            return {"result": self.source, "kind": self.kind, "speedmap": self.smap is not None,
                "dc": maps.dc_to_dict(self.dc_si, [])["dc"]}


def load_policy(result: str | Path, speedmap: str | Path | None | bool = None, dc: str | Path | None = None,
                use_dc: bool = True) -> FinalPolicy:
    """The final policy of a result folder of `neuromech run`.

    w result: best_w.json (several speeds: each speed's own w at its target, `PerSpeedW`); K result: best_K.json; dc result: the K of its init.K with
    best_dc.json. speedmap: a path, None (RESULT/speedmap.json if present) or False (none);
    dc: a best_dc.json to use instead (K results); use_dc=False drops Δc. ValueError for what
    cannot be a final policy (a missing file, a speed map on a w result).
    """

    res = results.result_dir(result)
    cfg = results.read_config(res)
    space, names = runner.w_table()
    dc_si = np.zeros(5, np.float32)
    if cfg.search == "w":
        if speedmap not in (None, False):
            raise ValueError("a speed map applies to a K policy, not to a w result")
        ws = [jnp.asarray(results.load_w(res / results.w_file(cfg, i))) for i in range(cfg.n_search)]
        base = (ConstantW(w0=ws[0]) if cfg.n_search == 1 else
                PerSpeedW(speeds=jnp.asarray(cfg.speeds, jnp.float32), ws=jnp.stack(ws)))
        speeds, smap = cfg.speeds, None
    else:
        kfile = res / "best_K.json" if cfg.search == "K" else Path(pinning.pinned(cfg, res).init.K)
        if not kfile.is_file():
            raise ValueError(f"{res}: the K policy file {kfile} is missing")
        base = maps.k_from_dict(json.loads(kfile.read_text()), space, names)
        speeds = tuple(sorted({v for s in cfg.schedule for v in s.v_tgt}))
        if dc is None and cfg.search == "dc" and cfg.n_search > 1 and use_dc:
            files = ", ".join(sorted(p.name for p in res.glob("best_dc_*.json")))
            raise ValueError(f"{res} holds {cfg.n_search} dc searches ([dc] separately: {files}); pick one with "
                             "--dc FILE, or leave Δc out (--no-dc)")
        dfile = Path(dc) if dc is not None else (res / results.dc_file(cfg, 0) if cfg.search == "dc" else None)
        if dfile is not None and use_dc:
            dc_si = maps.dc_from_dict(json.loads(dfile.read_text()))
        if speedmap is False:
            smap = None
        elif speedmap is None:
            smap = load(res / "speedmap.json") if (res / "speedmap.json").is_file() else None
        else:
            smap = load(speedmap)
    return FinalPolicy(kind=cfg.search, base=base, dc_si=np.asarray(dc_si, np.float32), smap=smap,
                       v_speeds=tuple(speeds), cfg=cfg, source=str(res))


# ---------------------------------------------------------------- the real environment
def constant_speed_rollouts(targets: Sequence[float], *, dt: float = 5e-4, t_sim: float = 10.0,
                            settle: float = 4.0, terrain: str = "flat", seeds: Sequence[int] = (0,),
                            rough_start: float = 10.0, name: str = "speeds", backend: str | None = None,
                            start_speed: float | str | None = None, rough_amp: float = 0.02,
                            sensor_noise: float = 0.0, plant: dict | None = None):
    """(run, cfg): run(w (S, 64), dc (S, 5)) -> Measures (S, n_seeds), jitted, compiled once.

    One constant-target rollout per target speed and terrain seed (`experiments.runs.runner.build_columns`
    of a one-segment config with these targets); scenario S has v_tgt = targets[S] (what Δc and the
    measures compare with); the w rows are the caller's (e.g. the K policy at f(v)). backend: the
    config's physics backend (None: the config default; pass the result's own); start_speed: the
    config key of that name (None: 3.0 m/s; "v_tgt": each rollout starts at its target; pass the result's own);
    sensor_noise > 0: each seed's run is an ensemble member (`[robust]`) with its own sensor noise stream;
    plant: the result's `Config.plant_keys()` (None: the defaults' plant; pass the result's own).
    """

    data = {"name": name, "search": "w", "generations": 0, "v_tgt": [float(v) for v in targets], "dt": dt,
            "t_sim": t_sim, "settle": settle,
            "terrain": {"kind": terrain, "seeds": [int(s) for s in seeds], "rough_start": rough_start,
                        "amp": float(rough_amp)}}
    if sensor_noise > 0:  # the seeds become members: one noise stream each, the same courses
        data["terrain"]["seeds"] = [int(seeds[0])]
        data["robust"] = {"seeds": [int(s) for s in seeds], "sensor_noise": float(sensor_noise),
                          **({"roughness": 0.0} if terrain == "flat" else {})}
    if backend is not None:
        data["backend"] = backend
    if start_speed is not None:
        data["start_speed"] = start_speed
    data.update(plant or {})
    cfg = config_mod.validate(data, f"<{name}>")
    cols = runner.build_columns(cfg)
    S = len(cfg.speeds)
    n_per = cols.n_sc // S

    @jax.jit
    def run(w, dc):
        wc = jnp.repeat(jnp.asarray(w, jnp.float32), n_per, axis=0)[None, :, None, :]
        dcc = jnp.repeat(jnp.asarray(dc, jnp.float32), n_per, axis=0)[None]
        m = cols.evaluate(wc, dcc)
        return jax.tree.map(lambda x: x[0].reshape((S, n_per) + x.shape[2:]), m)

    return run, cfg


def env_speed_evaluator(result: str | Path, targets: Sequence[float] = DEFAULT_TARGETS, *, t_sim: float = 10.0,
                        settle: float = 4.0, terrain: str = "flat", seeds: Sequence[int] = (0,),
                        use_dc: bool = False, accept: str = "steady", log: Callable[[str], None] | None = None,
                        step: str | None = None):
    """(evaluate_speeds, FinalPolicy) for `calibrate` from a stored K (or dc) result.

    evaluate_speeds(v_cmd (n,)) runs w = K(v_cmd[j]) (the stored policy WITHOUT its speed map) on a
    constant-target rollout per targets[j] and seed, returns the steady speed (NaN: no steady run on
    some seed; `accept` as `optim.speedmap.steady_speed`). step: "fused" or "jax", the implementation of
    the step where the result's plant allows it (`experiments.configs.config.on_step`; None: its own).
    CHOICE: Δc is left out by default (use_dc=False): the map corrects the policy's
    steady speeds, which is what Fig. 4a shows; with Δc the strategies also act on v_tgt - v_step.
    """
    if accept not in ACCEPT:
        raise ValueError(f"accept must be one of {ACCEPT}, got {accept!r}")
    fp = load_policy(result, speedmap=False, use_dc=use_dc)
    if fp.kind == "w":
        raise ValueError("a speed map needs a K policy (a K or dc result), not a one-speed w result")
    cfg = fp.cfg
    th = cfg.thresholds()
    backend = cfg.backend if step is None else \
        config_mod.on_step({"backend": cfg.backend, "substeps": cfg.substeps}, step)["backend"]
    run, _ = constant_speed_rollouts(targets, dt=cfg.dt, t_sim=t_sim, settle=settle, terrain=terrain, seeds=seeds,
                                     rough_start=cfg.terrain.rough_start, name="speedmap",
                                     backend=backend, start_speed=cfg.start_speed, plant=cfg.plant_keys())
    wv = jax.jit(jax.vmap(fp.base.w))
    n = len(targets)
    dc = np.broadcast_to(fp.dc_si, (n, 5))

    def evaluate_speeds(v_cmd):
        c = np.asarray(v_cmd, np.float32).reshape(-1)
        if c.size != n:
            raise ValueError(f"this evaluator runs {n} speeds, got {c.size} commands")
        return steady_speed(run(wv(jnp.asarray(c)), dc), th, accept)

    return evaluate_speeds, fp


HOLD_SPEEDS = (2.4, 2.7, 3.0, 3.3, 3.6, 3.9)  # m/s, default constant schedules of the K + f refinement


def refine_config(cfg, hold_speeds: Sequence[float] = HOLD_SPEEDS, name: str | None = None,
                  population: int | None = None, generations: int | None = None):
    """A K-search config: `cfg`'s schedules (acc, dec) plus one constant "hold" schedule [v, v] per
    hold speed (same switch time), so Eq. (3) also scores the steady speed at each of them. population,
    generations: the refinement's (so a replay of the refined folder uses its batch layout). The holds of
    an earlier refinement (labels "hold2.40", …) are replaced, not stacked, so a refined result can be refined
    again over other speeds at the cost of its own schedules only."""
    if cfg.search == "w" or not cfg.schedule:
        raise ValueError("refinement needs a K or dc result (its schedules)")
    n_seg = len(cfg.schedule[0].v_tgt)
    t_sw = list(cfg.schedule[0].t_switch)
    holds = [{"label": f"hold{v:.2f}", "v_tgt": [float(v)] * n_seg, "t_switch": t_sw} for v in hold_speeds]
    d = cfg.model_dump(mode="json")
    own = [s for s in d["schedule"] if not re.fullmatch(r"hold\d+\.\d\d", str(s.get("label") or ""))]
    base = cfg.name if cfg.name.endswith("_Kf") else f"{cfg.name}_Kf"
    d.update(name=name or base, search="K", dc=None, init={**d["init"], "dc": None}, schedule=own + holds)
    d.update({k: v for k, v in (("population", population), ("generations", generations)) if v is not None})
    return config_mod.validate(d, "<refine>")


def refine(result: str | Path, out: str | Path, *, generations: int, speedmap: str | Path | None | bool = None,
           population: int = 16, sigma0: float = 0.01,
           seed: int = 0, hold_speeds: Sequence[float] = HOLD_SPEEDS,
           log: Callable[[str], None] | None = None) -> dict:
    """CMA-ES over K and f together (real environment); writes out/best_K.json, out/speedmap.json."""

    fp = load_policy(result, speedmap=speedmap)
    if fp.kind == "w":
        raise ValueError("refinement needs a K or dc result")
    cfg = refine_config(fp.cfg, hold_speeds, population=population, generations=generations)
    cols = runner.build_columns(cfg)
    problem = refine_problem(fp.base, fp.smap, fp.dc_si, cfg.cost_weights(), cfg.thresholds(),
                             cfg.n_members).check(cols)
    search = Search(problem, cols, population=population, sigma0=sigma0, seed=seed, algorithm="Sep_CMA_ES")

    def on_gen(g, st, lg, s):
        if log is not None:
            log(f"[refine] gen {g + 1}/{generations} best {float(lg.best[0]):.4g} "
                f"best-so-far {float(lg.best_so_far[0]):.4g} ({s:.0f}s)")

    t0 = time.perf_counter()
    st = jax.device_get(search.run(search.init(), 0, generations, on_gen))
    wall = time.perf_counter() - t0
    km = maps.unstack(problem.pmap, 0)
    z = jnp.asarray(st.best_z[0])
    _, names = runner.w_table()
    meta = {"refined_from": fp.source, "generations": generations, "best_J": float(st.best_J[0]),
            "branch": costs.BRANCH_NAMES[int(st.best_branch[0])]}
    out = Path(out)
    checkpoint.write_atomic(out / results.CONFIG_FILE, results.config_text(cfg))  # repo-relative paths
    pinning.pin(cfg, out)  # its [init] (the w rows Fig. 4 shows beside it), as every result keeps it
    checkpoint.write_json(out / "best_K.json", {**maps.k_to_dict(km.policy(z), names), "meta": meta})
    save(out / "speedmap.json", km.speedmap(z), meta)
    checkpoint.write_atomic(out / provenance.PROVENANCE_FILE, provenance.text(provenance.record(  # as every result
        out, cfg, generations=generations, wall_s=wall, process_s=wall, first_generation=0)))
    return meta
