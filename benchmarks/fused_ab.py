#!/usr/bin/env python
"""The fused CPU kernel against the JAX step, interleaved: A B A B ... in one process, so that the load
of a shared machine falls on both alike. Inputs and timing as `bench_step.py` (its `Env.inputs`, each
call continuing from the last state); medians of --pairs interleaved calls of --steps steps, in wall time
and in CPU time of the process (the CPU time moves less with the load of a shared machine).

    python benchmarks/fused_ab.py --batches 64,192 --steps 500 --pairs 7 --w results/paper/runner_3ms/best_w.json
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))


def git_head() -> str:
    """The commit of the kernel's sources, and whether envs/fused has uncommitted changes."""
    import subprocess
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "envs/fused"], capture_output=True, text=True).stdout
        return (head or "unknown") + (" + uncommitted envs/fused changes" if dirty.strip() else "")
    except OSError:
        return "unknown"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batches", default="64,192")
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--pairs", type=int, default=7)
    ap.add_argument("--w", default=None)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    import jax
    import numba
    import numpy as np
    import bench_step as B
    from envs import fused
    from envs.fused import compile as fc, host

    jax.config.update("jax_compilation_cache_dir", str(B.ROOT / ".jax_cache"))
    env = B.Env(5e-4, "planar", a.w)
    out = {"meta": {"date": B.datetime.datetime.now(B.datetime.timezone.utc).isoformat(timespec="seconds"),
                    "cpu_model": B._cpu_model(), "cpu_count": os.cpu_count(), "jax": jax.__version__,
                    "numba": numba.__version__, "numba_threads": numba.get_num_threads(),
                    "kernel_source": git_head(),
                    "loadavg_at_start": B._loadavg(), "steps": a.steps, "pairs": a.pairs,
                    "command": "python benchmarks/fused_ab.py " + " ".join(argv if argv is not None else sys.argv[1:])},
           "rows": []}
    run = fc.cpu()
    cf, ci = host.consts(env.ec)
    cols = fused._columns(env.cols.scen)
    for batch in [int(x) for x in a.batches.split(",")]:
        w, dc, s = env.inputs(batch)
        jitted = B.make_rollout(env, a.steps, 1, False)
        box = {"s": s}
        rows = host.pack_state(s)
        W = np.array(np.asarray(w, np.float32)[:, None, :], order="C")
        DC = np.array(dc, np.float32, order="C")
        col = np.zeros(batch, np.int64)

        def jx():
            box["s"] = jitted(w, dc, box["s"])
            jax.block_until_ready(box["s"])

        def fz():
            run(cf, ci, W, DC, col, *cols, *rows, a.steps)
        jx()
        fz()
        tj, tf, cj, cf_ = [], [], [], []
        for _ in range(a.pairs):
            for fn, ts, cs in ((jx, tj, cj), (fz, tf, cf_)):
                t0, c0 = time.perf_counter(), time.process_time()
                fn()
                ts.append(time.perf_counter() - t0)
                cs.append(time.process_time() - c0)  # CPU time of all this process's threads
        n = batch * a.steps
        r = {"batch": batch, "jax_us_per_env_step": statistics.median(tj) / n * 1e6,
             "fused_us_per_env_step": statistics.median(tf) / n * 1e6, "jax_s_all": tj, "fused_s_all": tf,
             "jax_cpu_us_per_env_step": statistics.median(cj) / n * 1e6,
             "fused_cpu_us_per_env_step": statistics.median(cf_) / n * 1e6, "jax_cpu_s_all": cj, "fused_cpu_s_all": cf_,
             "jax_frac_done": float(np.mean(np.asarray(box["s"].done))), "fused_frac_done": float(np.mean(rows[1][:, -1] != 0))}
        r["speedup"] = r["jax_us_per_env_step"] / r["fused_us_per_env_step"]
        r["fused_sim_s_per_wall_s"] = 5e-4 / (r["fused_us_per_env_step"] * 1e-6)
        r["jax_sim_s_per_wall_s"] = 5e-4 / (r["jax_us_per_env_step"] * 1e-6)
        out["rows"].append(r)
        print(f"batch {batch}: JAX {r['jax_us_per_env_step']:.2f} us/env-step, fused {r['fused_us_per_env_step']:.2f} "
              f"(x{r['speedup']:.2f}); done {r['jax_frac_done']:.2f} / {r['fused_frac_done']:.2f}", flush=True)
    out["meta"]["loadavg_at_end"] = B._loadavg()
    if a.out:
        pathlib.Path(a.out).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
