#!/usr/bin/env python
"""Where the fused CPU kernel's time goes: each part of the step timed by running it extra times.

A benchmark-only build of the kernel (`envs.fused.compile`'s namespace, not cached) wraps each part of
`envs.fused.loop.step` so that it runs 1 + R times per step, R read at run time from extra slots after
the constants (one compile for every variant). A part that changes its inputs (the controller's latches,
the muscle state) is handed its inputs back before each extra run, so the trajectory is the plain
kernel's whatever R is; the cost of a part is (t(R) - t(0)) / R. Variants are interleaved in rounds, the
median taken per variant (a shared machine's load falls on all alike). What is not wrapped (the delay
rings, sensor sample, state stores, measures, the driver) is the rest: t(0) less the parts' sum.

Inputs as `fused_ab.py` (`bench_step.Env.inputs`, the committed runner's w perturbed per member), each
call continuing from the last state.

    python benchmarks/fused_profile.py --batch 64 --steps 500 --rounds 5 --repeat 2 --w results/paper/runner_3ms/best_w.json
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

# part -> (function names in the step's namespace, how its inputs are restored before an extra run)
PARTS = {
    "segment angles (chain_angles: 7 cos, sin)": (("chain_angles",), None),
    "kinematics (points, inner angles)": (("points", "inner"), None),
    "contact law": (("contact_law",), None),
    "muscle geometry (l_MTU, rates)": (("mtu_geometry",), None),
    "muscle observe at sensing (observe_state)": (("observe_state",), None),
    "reflex controller": (("control",), "si"),
    "muscles: the substeps (8 in the default plant)": (("advance_muscles",), "mus"),
    "muscle joint torques": (("joint_torques",), None),
    "mass matrix and bias": (("mass_bias",), None),
    "stop law, row jacobians": (("limit_law", "build_rows"), None),
    "implicit active-set solve (up to 4 rounds + final)": (("implicit_step",), None),
    "metabolic power": (("met_power",), None),
}


def _wrapper(name: str, orig, i: int, restore, args: list[str], ns: dict):
    """A numba function of orig's signature that runs orig 1 + n times, n = wk[CNT + i]; `points`, the
    first part of the step that reads cf, first copies the counts from cf[N_CF:] into wk[CNT:] (wk lives
    over a call's steps: `chain_angles`, before it, reads the counts its step's `points` copied, the
    first step of a call excepted)."""
    import numba
    a = ", ".join(args)
    body = [f"def w_{name}({a}):"]
    if name == "points":
        body += ["    for j in range(N_PARTS):", "        wk[CNT + j] = cf[N_CF + j]"]
    body += [f"    n = int(wk[CNT + {i}])"]
    if restore == "mus":
        body += ["    for k in range(18):", "        wk[SPARE + k] = wk[LCE + k]", "        wk[SPARE + 18 + k] = wk[ACT + k]",
                 "    for r in range(n):", f"        orig({a})", "        for k in range(18):",
                 "            wk[LCE + k] = wk[SPARE + k]", "            wk[ACT + k] = wk[SPARE + 18 + k]"]
    elif restore == "si":
        body += ["    for k in range(N_SI):", "        wi[SPARE_I + k] = si[k]", "    for r in range(n):",
                 f"        orig({a})", "        for k in range(N_SI):", "            si[k] = wi[SPARE_I + k]"]
    else:
        body += ["    for r in range(n):", f"        orig({a})"]
    body += [f"    return orig({a})"]
    g = dict(ns)
    g["orig"] = orig
    exec("\n".join(body), g)
    from envs.fused import compile as fc
    return numba.njit(g[f"w_{name}"], **fc.device_options(f"w_{name}"))


def build():
    """The profiling kernel: run_cpu over a namespace whose parts are wrapped (`_wrapper`); the repeat
    count of part i at cf[N_CF + i]."""
    import importlib
    import inspect
    import types
    import numba
    import numpy as np
    from envs.fused import compile as fc, layout as L, loop

    jit = lambda f: numba.njit(f, **fc.device_options(f.__name__))  # noqa: E731  (as compile.cpu, uncached)
    py = {}
    for m in fc.MODULES:
        mod = importlib.import_module(m)
        py.update({k: v for k, v in vars(mod).items()
                   if isinstance(v, types.FunctionType) and v.__module__ == mod.__name__})
    ns = fc.namespace(jit)
    ns.update(SPARE=loop.N_WK, CNT=loop.N_WK + 40, SPARE_I=loop.N_WI, N_WK=loop.N_WK + 64,
              N_WI=loop.N_WI + 64, N_SI=L.N_SI, N_CF=L.N_CF, N_PARTS=len(PARTS))
    for i, (names, restore) in enumerate(PARTS.values()):
        for name in names:
            ns[name] = _wrapper(name, ns[name], i, restore, list(inspect.signature(py[name]).parameters), ns)
    ns.update(np=np, prange=numba.prange)
    f = types.FunctionType(fc.run_cpu.__code__, ns, "run_cpu")
    return numba.njit(f, parallel=True, error_model="numpy", fastmath=fc.fastmath_cpu())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--w", default=None)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    import datetime
    import numba
    import numpy as np
    import bench_step as B
    from fused_ab import git_head
    from envs import fused
    from envs.fused import host, layout as L

    load0 = B._loadavg()
    env = B.Env(5e-4, "planar", a.w)
    t0 = time.perf_counter()
    run = build()
    n_parts = len(PARTS)
    cf, ci = host.consts(env.ec)
    cols = fused._columns(env.cols.scen)
    w, dc, s = env.inputs(a.batch)
    rows = host.pack_state(s)
    W = np.array(np.asarray(w, np.float32)[:, None, :], order="C")
    DC = np.array(dc, np.float32, order="C")
    col = np.zeros(a.batch, np.int64)

    def cf_for(part: int | None):
        c = np.zeros(L.N_CF + n_parts)
        c[:L.N_CF] = cf
        if part is not None:
            c[L.N_CF + part] = a.repeat
        return c

    variants = [None] + list(range(n_parts))
    cfs = {v: cf_for(v) for v in variants}
    run(cfs[None], ci, W, DC, col, *cols, *rows, 2)  # compile
    compile_s = time.perf_counter() - t0
    times = {v: [] for v in variants}
    for _ in range(a.rounds):
        for v in variants:
            t1 = time.process_time()  # CPU time of the process: a shared machine's load moves it less than wall time
            run(cfs[v], ci, W, DC, col, *cols, *rows, a.steps)
            times[v].append(time.process_time() - t1)
    n = a.batch * a.steps
    base = statistics.median(times[None]) / n * 1e6
    out_rows = []
    for i, part in enumerate(PARTS):
        cost = (statistics.median(times[i]) / n * 1e6 - base) / a.repeat
        out_rows.append({"part": part, "us_per_env_step": cost, "frac": cost / base})
    rest = base - sum(r["us_per_env_step"] for r in out_rows)
    out_rows.append({"part": "rest (rings, sensor sample, stores, measures, driver)", "us_per_env_step": rest,
                     "frac": rest / base})
    doc = {"meta": {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                    "cpu_model": B._cpu_model(), "cpu_count": os.cpu_count(), "numba": numba.__version__,
                    "numba_threads": numba.get_num_threads(), "loadavg_at_start": load0,
                    "batch": a.batch, "steps": a.steps, "rounds": a.rounds, "repeat": a.repeat,
                    "compile_s": compile_s, "frac_done": float(np.mean(rows[1][:, -1] != 0)),
                    "kernel_source": git_head(),
                    "command": "python benchmarks/fused_profile.py " + " ".join(argv if argv is not None else sys.argv[1:])},
           "total_us_per_env_step": base, "rows": out_rows,
           "times_s": {str(k): v for k, v in times.items()}}
    doc["meta"]["loadavg_at_end"] = B._loadavg()
    print(f"profiling build, all parts once: {base:.2f} us of CPU per env-step (batch {a.batch}, "
          f"{numba.get_num_threads()} threads)")
    print("| part | µs per env-step | share |")
    print("|---|---|---|")
    for r in out_rows:
        print(f"| {r['part']} | {r['us_per_env_step']:.2f} | {100 * r['frac']:.0f} % |")
    if a.out:
        pathlib.Path(a.out).write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
