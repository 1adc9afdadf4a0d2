#!/usr/bin/env python
"""The fused CPU kernel against the JAX step, interleaved: A B A B ... in one process, so that the load
of a shared machine falls on both alike. Inputs and timing as `bench_step.py` (its `Env.inputs`, each
call continuing from the last state); medians of --pairs interleaved calls of --steps steps, in wall time
and in CPU time of the process (the CPU time moves less with the load of a shared machine).

    python benchmarks/fused_ab.py --batches 64,192 --steps 500 --pairs 7 --w results/paper/runner_3ms/best_w.json

With --kernels A,B the kernels of two source trees (a checkout of each commit, e.g. `git archive C | tar
-x -C DIR`; "." the working tree) run against each other instead, each in its own worker process started
in its tree (its own `envs.fused`, compiled or loaded from the numba cache of its sources), the calls
interleaved A B B A ... so that the load and its drift fall on both alike; each worker's CPU time per
call, the ratio B / A per pair and its median:

    python benchmarks/fused_ab.py --kernels /tmp/before,. --labels "abc1234,abc1234 + change" --batches 64,192 --steps 500 --pairs 9 --w results/paper/runner_3ms/best_w.json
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


# one kernel tree's worker (`--kernels`): started with its tree as the working directory (first on
# sys.path), it builds the inputs as `main` does, then runs one call of n steps per line "run" on stdin
# and answers with its CPU and wall seconds; "end" answers the fraction of members fallen.
WORKER = r"""
import json, os, sys, time
sys.path.insert(0, os.getcwd()); sys.path.insert(0, os.path.join(os.getcwd(), "benchmarks"))
import numpy as np, numba
import bench_step as B
import envs
from envs import fused
from envs.fused import compile as fc, host
a = json.loads(sys.argv[1])
assert os.path.dirname(os.path.dirname(os.path.abspath(envs.__file__))) == os.getcwd(), envs.__file__
env = B.Env(5e-4, "planar", a["w"])
run = fc.cpu()
cf, ci = host.consts(env.ec)
cols = fused._columns(env.cols.scen)
w, dc, s = env.inputs(a["batch"])
rows = host.pack_state(s)
W = np.array(np.asarray(w, np.float32)[:, None, :], order="C")
DC = np.array(dc, np.float32, order="C")
col = np.zeros(a["batch"], np.int64)
run(cf, ci, W, DC, col, *cols, *rows, a["steps"])
print(json.dumps({"ready": numba.get_num_threads()}), flush=True)
for line in sys.stdin:
    if line.strip() == "end":
        print(json.dumps({"frac_done": float(np.mean(rows[1][:, -1] != 0))}), flush=True)
        break
    t0, c0 = time.perf_counter(), time.process_time()
    run(cf, ci, W, DC, col, *cols, *rows, a["steps"])
    print(json.dumps({"cpu_s": time.process_time() - c0, "wall_s": time.perf_counter() - t0}), flush=True)
"""


def _tree_source(path: str) -> str:
    """The commit of a source tree: its git HEAD (and whether envs/fused is changed there), or the
    KERNEL_SOURCE file a snapshot was given, or "unknown"."""
    import subprocess
    p = pathlib.Path(path).resolve()
    if (p / "KERNEL_SOURCE").exists():
        return (p / "KERNEL_SOURCE").read_text().strip()
    if (p / ".git").exists():
        cwd = os.getcwd()
        try:
            os.chdir(p)
            return git_head()
        finally:
            os.chdir(cwd)
    return "unknown"


def kernels_ab(a) -> dict:
    """Two kernel trees against each other (`--kernels`): interleaved calls A B B A ..., CPU time."""
    import datetime
    import subprocess
    import bench_step as B
    trees = [str(pathlib.Path(t).resolve()) for t in a.kernels.split(",")]
    if len(trees) != 2:
        raise SystemExit("--kernels wants two source trees: A,B")
    labels = a.labels.split(",") if a.labels else [_tree_source(t) for t in trees]
    w = str(pathlib.Path(a.w).resolve()) if a.w else None
    out = {"meta": {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                    "cpu_model": B._cpu_model(), "cpu_count": os.cpu_count(),
                    "kernel_a": labels[0], "kernel_b": labels[1], "loadavg_at_start": B._loadavg(),
                    "steps": a.steps, "pairs": a.pairs, "order": "A B B A per two pairs",
                    "command": "python benchmarks/fused_ab.py " + " ".join(a.argv)},
           "rows": []}
    for batch in [int(x) for x in a.batches.split(",")]:
        arg = json.dumps({"batch": batch, "steps": a.steps, "w": w})
        procs = [subprocess.Popen([sys.executable, "-c", WORKER, arg], cwd=t, stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, text=True) for t in trees]
        for p in procs:
            ready = json.loads(p.stdout.readline())
            out["meta"]["numba_threads"] = ready["ready"]
        cpu = [[], []]
        wall = [[], []]
        for i in range(a.pairs):
            for k in ((0, 1) if i % 2 == 0 else (1, 0)):
                procs[k].stdin.write("run\n")
                procs[k].stdin.flush()
                r = json.loads(procs[k].stdout.readline())
                cpu[k].append(r["cpu_s"])
                wall[k].append(r["wall_s"])
        done = []
        for p in procs:
            p.stdin.write("end\n")
            p.stdin.flush()
            done.append(json.loads(p.stdout.readline())["frac_done"])
            p.wait()
        n = batch * a.steps
        r = {"batch": batch, "a_cpu_us_per_env_step": statistics.median(cpu[0]) / n * 1e6,
             "b_cpu_us_per_env_step": statistics.median(cpu[1]) / n * 1e6,
             "b_over_a_cpu_median_of_pairs": statistics.median(y / x for x, y in zip(*cpu)),
             "a_cpu_s_all": cpu[0], "b_cpu_s_all": cpu[1], "a_wall_s_all": wall[0], "b_wall_s_all": wall[1],
             "a_frac_done": done[0], "b_frac_done": done[1]}
        out["rows"].append(r)
        print(f"batch {batch}: A {r['a_cpu_us_per_env_step']:.2f}, B {r['b_cpu_us_per_env_step']:.2f} CPU us/env-step, "
              f"B/A per pair {r['b_over_a_cpu_median_of_pairs']:.3f}; fallen {done[0]:.2f} / {done[1]:.2f}", flush=True)
    out["meta"]["loadavg_at_end"] = B._loadavg()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batches", default="64,192")
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--pairs", type=int, default=7)
    ap.add_argument("--w", default=None)
    ap.add_argument("--out", default=None)
    ap.add_argument("--kernels", default=None, help="A,B: two source trees' kernels against each other")
    ap.add_argument("--labels", default=None, help="A,B: what each tree is (default: its commit)")
    a = ap.parse_args(argv)
    a.argv = argv if argv is not None else sys.argv[1:]
    if a.kernels:
        out = kernels_ab(a)
        if a.out:
            pathlib.Path(a.out).write_text(json.dumps(out, indent=1) + "\n")
        return 0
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
