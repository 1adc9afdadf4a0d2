"""Beyond the paper: robustness of a final policy under test conditions it was not searched on.

Robustness (docs/beyond.md). The final policy of a result (a one-speed w, a K, or a dc result's K with
its Δc; with RESULT/speedmap.json, if present, w = K(f(v_tgt))) runs one constant-target rollout per
commanded speed under each condition:
  unseen_rough  rough courses (+-2 cm) from terrain seeds never used in a search (default 1000..1009;
                refused if the result's own config used any of them)
  unseen_rough_3cm  the same courses at +-3 cm
  flat          flat ground
  half_dt       flat ground with the step size halved (dt / 2, n_steps doubled)
  half_dt_rough the unseen +-2 cm courses at dt / 2
  noisy_rough   the unseen +-2 cm courses with white sensor noise (NOISE: std in units of
                `neuromech.sensors.noise_scale`, 1 % of F_max, 0.57 deg, 1 cm ...), one stream per course
With --isas SSE4_2,AVX,AVX2 every condition runs again in a child process per XLA:CPU vector ISA
(XLA_FLAGS=--xla_cpu_max_isa=...), reported per ISA (robustness_isa.json / .md).
For each speed and condition: the fraction of runs that keep running (Eq. (2) branch success or
steady: not fallen, steady, no double stance), the fraction within v_tol of the target, and the speed
error v_avg - v_tgt of the running ones (mean, mean |.|, max |.|). Written to RESULT/robustness.json and
RESULT/robustness.md (atomic). The rollouts are injected (`rollouts(condition, speeds) -> run(w, dc)`):
the real one is `experiments.runs.policies.constant_speed_rollouts`, the tests use stand-ins.

The written report and the Table I read-out are in `experiments.robustness.report`, the `neuromech
robustness | speedmap | accel` commands in `experiments.robustness.cli`.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from experiments.robustness.report import CONDITIONS, SETTLE, T_SIM, thresholds_json, markdown

DEFAULT_SEEDS = tuple(range(1000, 1010))  # terrain seeds no packaged search uses (they use 0)
K_SPEEDS = (2.4, 2.7, 3.0, 3.3, 3.6, 3.9)  # m/s, default commanded speeds of a K or dc result
SWITCH_JITTER = 0.4  # s, the switch_phase conditions (speed changes only): about one stride at 2.4 m/s
CHANGE_ONLY = ("switch_phase", "half_dt_switch_phase")
NOISE = 0.01  # the noisy_rough condition's sensor noise (units of neuromech.sensors.noise_scale)


@dataclasses.dataclass(frozen=True)
class Condition:
    """One test condition: every commanded speed runs once per seed (flat ground: one run)."""

    name: str
    label: str
    dt: float  # s
    t_sim: float  # s
    settle: float  # s
    terrain: str  # "flat" or "rough"
    seeds: tuple[int, ...]
    rough_start: float = 10.0  # m
    backend: str | None = None  # physics backend of the config (None: its default); run_result: the result's
    start_speed: float | str | None = None  # Config.start_speed (None: 3.0 m/s); run_result: the result's
    rough_amp: float = 0.02  # m, height bound of the rough courses
    sensor_noise: float = 0.0  # std of the white sensor noise (units of neuromech.sensors.noise_scale)
    switch_jitter_s: float = 0.0  # s, speed changes only: each run's target switches moved by up to this
    plant: tuple = ()  # the result's Config.plant_keys() as (key, value) pairs (empty: the defaults' plant)

    @property
    def n_steps(self) -> int:
        return round(self.t_sim / self.dt)

    @property
    def n_runs(self) -> int:
        return len(self.seeds) if self.terrain == "rough" or self.switch_jitter_s > 0 else 1

    def halved(self, name: str = "half_dt") -> "Condition":
        """The same condition with dt halved (n_steps doubled)."""
        return dataclasses.replace(self, name=name, label=f"{self.label}, dt/2 = {self.dt / 2:g} s", dt=self.dt / 2)

    @property
    def step(self) -> str:
        """The implementation of the step this condition runs on: "fused" or "jax"."""
        return "fused" if self.backend == "fused" else "jax"

    def on_step(self, step: str, substeps: int = 1) -> "Condition":
        """This condition on the implementation `step` where the fused kernel runs its plant (planar, one
        plant step per dt, no sensor noise: `experiments.configs.config.on_step`), else as it is."""
        from experiments.configs import config as config_mod
        d = config_mod.on_step({"backend": self.backend or "mjx", "substeps": substeps,
                                "robust": {"sensor_noise": self.sensor_noise}}, step)
        return self if d["backend"] == (self.backend or "mjx") else dataclasses.replace(self, backend=d["backend"])

    def as_dict(self) -> dict:
        return {**dataclasses.asdict(self), "seeds": list(self.seeds), "plant": dict(self.plant),
                "n_steps": self.n_steps, "n_runs": self.n_runs, "step": self.step}


def default_conditions(dt: float = 5e-4, t_sim: float = T_SIM, settle: float = SETTLE,
                       seeds: Sequence[int] = DEFAULT_SEEDS, rough_start: float = 10.0,
                       names: Sequence[str] = CONDITIONS, backend: str | None = None,
                       start_speed: float | str | None = None, step: str | None = None,
                       substeps: int = 1, plant: dict | None = None) -> tuple[Condition, ...]:
    """unseen_rough (rough courses of `seeds`), flat, half_dt (flat at dt / 2); in `names` order. step:
    "fused" runs each condition whose plant the kernel implements on it, "jax" on the JAX step (None:
    `backend` as given)."""
    s = tuple(int(x) for x in seeds)
    flat = Condition("flat", "flat ground", dt, t_sim, settle, "flat", (0,), rough_start, backend, start_speed,
                     plant=tuple(sorted((plant or {}).items())))
    lo, hi = (min(s), max(s)) if s else (0, 0)
    rough = Condition("unseen_rough", f"rough +-2 cm, unseen seeds {lo}..{hi}", dt, t_sim, settle, "rough",
                      s, rough_start, backend, start_speed, plant=flat.plant)
    allc = {"unseen_rough": rough,
            "unseen_rough_3cm": dataclasses.replace(rough, name="unseen_rough_3cm", rough_amp=0.03,
                                                    label=f"rough +-3 cm, unseen seeds {lo}..{hi}"),
            "flat": flat, "half_dt": flat.halved(), "half_dt_rough": rough.halved("half_dt_rough"),
            "noisy_rough": dataclasses.replace(rough, name="noisy_rough", sensor_noise=NOISE,
                                               label=f"rough +-2 cm, unseen seeds {lo}..{hi}, sensor noise {NOISE:g}")}
    phase = dataclasses.replace(flat, name="switch_phase", seeds=s, switch_jitter_s=SWITCH_JITTER,
                                label=f"flat ground, switches moved by up to +-{SWITCH_JITTER:g} s ({len(s)} runs)")
    allc |= {"switch_phase": phase, "half_dt_switch_phase": phase.halved("half_dt_switch_phase")}
    bad = [n for n in names if n not in allc]
    if bad:
        raise ValueError(f"unknown conditions {bad}; allowed: {', '.join(CONDITIONS + CHANGE_ONLY)}")
    out = tuple(allc[n] for n in names)
    if step is None and backend == "fused":  # a fused result's own step, but the JAX step under sensor noise
        step = "fused"
    return out if step is None else tuple(c.on_step(step, substeps) for c in out)


# ---------------------------------------------------------------- summaries (pure)
def _num(x: float):
    return float(x) if x is not None and math.isfinite(x) else None


def summarise(v_tgt: Sequence[float], branch, v_avg, v_tol: float = 0.05) -> list[dict]:
    """Per commanded speed: runs, running fraction (branch success/steady), on-speed fraction
    (running and |v_avg - v_tgt| < v_tol), and the speed error of the running runs.

    v_tgt (S,) m/s; branch (S, n) int (`optim.costs` codes); v_avg (S, n) m/s."""
    from optim import costs
    v = np.asarray(v_tgt, np.float64).reshape(-1)
    b, va = np.asarray(branch).reshape(v.size, -1), np.asarray(v_avg, np.float64).reshape(v.size, -1)
    rows = []
    for i, vt in enumerate(v):
        run = b[i] <= costs.STEADY
        err = va[i] - vt
        e = err[run]
        on = run & (np.abs(err) < v_tol)
        rows.append({"v_tgt": float(vt), "n_runs": int(b[i].size), "n_running": int(run.sum()),
                     "frac_running": float(run.mean()), "n_on_speed": int(on.sum()), "frac_on_speed": float(on.mean()),
                     "err_mean": _num(float(e.mean())) if e.size else None,
                     "err_abs_mean": _num(float(np.abs(e).mean())) if e.size else None,
                     "err_abs_max": _num(float(np.abs(e).max())) if e.size else None,
                     "branches": {n: int(np.sum(b[i] == k)) for k, n in enumerate(costs.BRANCH_NAMES)}})
    return rows


def evaluate(policy, dc_si, speeds: Sequence[float], conditions: Sequence[Condition], rollouts: Callable,
             th=None, log: Callable[[str], None] | None = None) -> list[dict]:
    """Each condition's per-speed summary. policy.w(v) -> w (64,); rollouts(condition, speeds) ->
    run(w (S, 64), dc (S, 5)) -> Measures (S, n_runs)."""
    import jax
    import jax.numpy as jnp

    from optim import costs
    th = th or costs.Thresholds()
    v = np.asarray(speeds, np.float32).reshape(-1)
    w = np.asarray(jax.vmap(policy.w)(jnp.asarray(v)))
    dc = np.broadcast_to(np.asarray(dc_si, np.float32).reshape(1, 5), (v.size, 5))
    out = []
    for cond in conditions:
        if log is not None:
            log(f"[robustness] {cond.name}: {v.size} speeds x {cond.n_runs} runs, dt {cond.dt:g} s, "
                f"{cond.n_steps} steps")
        m = rollouts(cond, v.tolist())(w, dc)
        branch = np.asarray(jax.vmap(jax.vmap(lambda mm: costs.branch_w(mm, th)))(m))
        v_avg = np.asarray(m.v_avg)[..., 0]
        rows = summarise(v, branch, v_avg, th.v_tol)
        n = sum(r["n_runs"] for r in rows)
        out.append({**cond.as_dict(), "frac_running": sum(r["n_running"] for r in rows) / n,
                    "frac_on_speed": sum(r["n_on_speed"] for r in rows) / n, "per_speed": rows})
    return out


def env_rollouts(cond: Condition, speeds: Sequence[float]):
    """The real environment's constant-speed rollouts of one condition (compiled once per condition)."""
    from experiments.runs import policies
    run, _ = policies.constant_speed_rollouts(speeds, dt=cond.dt, t_sim=cond.t_sim, settle=cond.settle,
                                              terrain=cond.terrain, seeds=cond.seeds, rough_start=cond.rough_start,
                                              name=f"robust_{cond.name}", backend=cond.backend,
                                              start_speed=cond.start_speed, rough_amp=cond.rough_amp,
                                              sensor_noise=cond.sensor_noise, plant=dict(cond.plant))
    return run


def run_result(result: str | Path, *, speeds: Sequence[float] | None = None, conditions: Sequence[Condition] | None = None,
               seeds: Sequence[int] = DEFAULT_SEEDS, t_sim: float = T_SIM, settle: float = SETTLE,
               condition_names: Sequence[str] = CONDITIONS, speedmap: str | Path | None | bool = None,
               dc: str | Path | None = None, use_dc: bool = True, rollouts: Callable = env_rollouts,
               out: str | Path | None = None, log: Callable[[str], None] | None = None,
               step: str | None = None) -> tuple[dict, list[Path]]:
    """Evaluate the final policy of `result` under the conditions; write robustness.json and .md
    (into `out`, default the result folder). step: "fused" or "jax", the implementation of the step
    (None: the result's own backend); each condition records the one it ran on. Returns (report, files)."""
    from experiments.runs import policies
    from optim import checkpoint, costs

    fp = policies.load_policy(result, speedmap=speedmap, dc=dc, use_dc=use_dc)
    cfg = fp.cfg
    if conditions is None:
        conditions = default_conditions(cfg.dt, t_sim, settle, seeds, cfg.terrain.rough_start, condition_names,
                                        getattr(cfg, "backend", None), cfg.start_speed, step, cfg.substeps,
                                        plant=cfg.plant_keys())
    used = set(cfg.terrain.seeds) if cfg.terrain.kind == "rough" else set()
    for c in conditions:
        if c.switch_jitter_s > 0:
            raise ValueError(f"{c.name}: moves target switches, which constant-speed runs do not have "
                             "(neuromech robustness --change)")
        if c.terrain == "rough" and used & set(c.seeds):
            raise ValueError(f"{c.name}: seeds {sorted(used & set(c.seeds))} were used by the search of {fp.source} "
                             "(its config's terrain.seeds); robustness needs seeds never searched on")
    speeds = tuple(float(v) for v in (speeds if speeds is not None else (fp.v_speeds if fp.kind == "w" else K_SPEEDS)))
    if not speeds:
        raise ValueError("no speeds to evaluate")
    th = cfg.thresholds()
    rows = evaluate(fp.policy, fp.dc_si, speeds, conditions, rollouts, th, log)
    report = {"policy": fp.describe(), "speeds": list(speeds), "thresholds": thresholds_json(th),
              "conditions": rows}
    dest = Path(out) if out is not None else Path(fp.source)
    checkpoint.write_json(dest / "robustness.json", report)
    checkpoint.write_atomic(dest / "robustness.md", markdown(report) + "\n")
    return report, [dest / "robustness.json", dest / "robustness.md"]
