"""The search's own batched rollout against the bare step benchmark, at the same batch.

`bench_step.py` times `envs.rollout.rollout` vmapped over members with ONE scenario closed over (flat,
one segment). A search evaluates `experiments.runs.runner.build_columns(cfg).evaluate`: every column has its own
scenario (terrain, schedule, windows: batched inputs to the step), and K / dc searches carry w per
segment. This script times both at the same batch and number of steps, in one process, so the gap
between them (RESULTS.md: ~5 us per env-step in the bench, 12-15 us in the searches' wall times) is
attributed to what differs, not guessed.

    python benchmarks/bench_search.py --configs K_search,w_3ms_rough --population 32 --steps 1000
    python benchmarks/bench_search.py --configs K_search --population 32 --nested --no-bare --repeats 5

`--nested` also times, in the same process and on the same columns and w, the layout `evaluate` had
until 2026-12-17: a vmap over members of a vmap over the (shared) columns, where it now vmaps once over
the P x C (member, column) rows. Each row reports trace + lowering and compile apart (a fresh function
each, so nothing comes from the in-memory caches; pass JAX_COMPILATION_CACHE_DIR= for cold compiles).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _time(f, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        out.append(time.perf_counter() - t0)
    return out


def nested_evaluate(ec, w, dc, scen, s0, n_steps):
    """`envs.rollout.evaluate_fn` before 2026-12-17: members x (columns shared by every member)."""
    import jax
    from envs import rollout
    if w.ndim == 4 and w.shape[2] == 1:
        w = w[:, :, 0]
    one = lambda w1, dc1, sc1, s01: rollout.rollout(ec, w1, dc1, sc1, s01, n_steps)[0]
    return jax.vmap(jax.vmap(one), in_axes=(0, 0, None, None))(w, dc, scen, s0)


def bench_config(name: str, population: int, steps: int, repeats: int, flat: bool, layout: str = "rows") -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np
    from experiments.configs import config as config_mod
    from experiments.runs import runner

    cfg = config_mod.load(name)
    over = {"t_sim": steps * cfg.dt, "settle": 0.0}
    d = cfg.model_dump(mode="json")
    d.update(over)
    if cfg.schedule:  # switch inside the short rollout, as a speed change would
        d["schedule"] = [{**s, "t_switch": [0.5 * steps * cfg.dt] * len(s["t_switch"])} for s in d["schedule"]]
    if flat:
        d["terrain"] = {**d["terrain"], "kind": "flat"}
    cfg = config_mod.validate(d, f"<bench {name}>")
    cols = runner.build_columns(cfg)
    C = cols.n_sc
    n_seg = len(cfg.schedule[0].v_tgt) if cfg.schedule else 1
    rng = np.random.default_rng(0)
    w0 = runner.default_w()
    w = jnp.asarray(np.broadcast_to(w0, (population, C, n_seg, w0.size)) * (1 + 0.01 * rng.standard_normal(
        (population, C, n_seg, w0.size))), jnp.float32)
    dc = jnp.zeros((population, C, 5), jnp.float32)
    from envs import rollout
    ev = rollout.evaluate_fn if layout == "rows" else nested_evaluate
    f = jax.jit(lambda w, dc: ev(cols.ec, w, dc, cols.scen, cols.s0, cols.n_steps))  # a fresh function
    t0 = time.perf_counter()
    lowered = f.lower(w, dc)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    compile_s = time.perf_counter() - t1
    jax.block_until_ready(compiled(w, dc))  # warm-up
    ts = _time(lambda: jax.block_until_ready(compiled(w, dc)), repeats)
    t = statistics.median(ts)
    n = population * C * steps
    what = f"search evaluate {name}" + (" (flat)" if flat else "") + ("" if layout == "rows" else ", nested vmaps (before)")
    return {"what": what, "layout": layout, "batch": population * C, "population": population, "columns": C,
            "backend": cfg.backend, "dt": cfg.dt,
            "n_seg": n_seg, "terrain": cfg.terrain.kind, "steps": steps, "run_s": t, "run_s_all": ts,
            "trace_lower_s": t1 - t0, "compile_s": compile_s, "us_per_env_step": t / n * 1e6,
            "sim_s_per_wall_s": n * cfg.dt / t}


def bench_bare(batch: int, steps: int, repeats: int, backend: str, dt: float) -> dict:
    import jax
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import bench_step as bs

    env = bs.Env(dt, backend=backend)
    run = bs.make_rollout(env, steps, 1, donate=False)
    w, dc, s = env.inputs(batch)
    t0 = time.perf_counter()
    jax.block_until_ready(run(w, dc, s))
    compile_s = time.perf_counter() - t0
    ts = _time(lambda: jax.block_until_ready(run(w, dc, s)), repeats)
    t = statistics.median(ts)
    n = batch * steps
    return {"what": f"bare step (bench_step, {backend}, one flat scenario)", "batch": batch, "steps": steps,
            "run_s": t, "run_s_all": ts, "compile_s": compile_s, "us_per_env_step": t / n * 1e6,
            "sim_s_per_wall_s": n * dt / t}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--configs", default="K_search,w_3ms_rough")
    p.add_argument("--population", type=int, default=32)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--flat", action="store_true", help="also each config on flat ground")
    p.add_argument("--nested", action="store_true", help="also the nested-vmap layout of before 2026-12-17 (A/B/A/B)")
    p.add_argument("--no-bare", action="store_true", help="skip the bare-step rows")
    p.add_argument("--out", help="JSON file for the rows")
    a = p.parse_args(argv)
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(ROOT / ".jax_cache"))
    import jax
    rows = []
    for name in [c.strip() for c in a.configs.split(",") if c.strip()]:
        for flat in ((False, True) if a.flat else (False,)):
            for layout in (("nested", "rows") * 2 if a.nested else ("rows",)):
                r = bench_config(name, a.population, a.steps, a.repeats, flat, layout)
                rows.append(r)
                print(json.dumps(r), flush=True)
    for b, backend, dt in ([] if a.no_bare else sorted({(r["batch"], r["backend"], r["dt"]) for r in rows})):
        r = bench_bare(b, a.steps, a.repeats, backend, dt)
        rows.append(r)
        print(json.dumps(r), flush=True)
    print("\n| what | batch | µs per env-step | sim s / wall s | trace + lower s | compile s |\n|---|---|---|---|---|---|")
    for r in rows:
        tl = f"{r['trace_lower_s']:.1f}" if "trace_lower_s" in r else "–"
        print(f"| {r['what']} | {r['batch']} | {r['us_per_env_step']:.2f} | {r['sim_s_per_wall_s']:.1f} | {tl} | "
              f"{r['compile_s']:.1f} |")
    print(f"\n{jax.devices()[0].device_kind}, jax {jax.__version__}")
    if a.out:
        Path(a.out).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
