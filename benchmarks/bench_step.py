#!/usr/bin/env python
"""Throughput of the closed-loop env step (skeleton, muscles, contact, controller, measures).

One run, one machine. For every (batch, unroll) it times the batched rollout the search uses
(`vmap` over members of `envs.rollout.rollout`, i.e. `lax.scan` of `envs.step.step`, carry = the
EnvState only, no trajectory) and reports compile time (lower and compile timed apart from the
run), µs per batched step, env-steps/s, simulated s per wall s and device memory. Beside it, C
MuJoCo's skeleton-only step with the same MJCF: single-threaded (`mj_step` from Python, `mj_step`
with nstep, `mujoco.rollout` on 1 thread) and on all cores (`mujoco.rollout`, nthread =
os.cpu_count(); `mujoco.batch.Batch` where the installed mujoco has it): the floor any CPU
implementation must pay for the skeleton alone.

    python benchmarks/bench_step.py                      # full: batches 1,64,1088,4096,16384, 2000 steps
    python benchmarks/bench_step.py --quick              # CPU smoke run, < 1 min with a warm .jax_cache
    python benchmarks/bench_step.py --batches 64,1088 --unroll 1,4 --out results.json --label h100
    python benchmarks/bench_step.py --profile-stages     # physics / skeleton / delays / controller / full
    python benchmarks/bench_step.py --count-kernels      # kernels per scan step from the compiled HLO
    python benchmarks/bench_step.py --backend fused --batches 64,192 --w results/paper/runner_3ms/best_w.json
                                                         # the fused kernel (envs/fused) and, same run,
                                                         # the JAX planar step on the same inputs

Timing: one warm-up call, then the median of --repeats (>= 3) calls, each ended by
`block_until_ready`. Each call continues from the state the previous one returned (the carry is
donated off CPU), so nothing is constant-folded: every member has its own w (the default w
perturbed by 1 %), its own Δc and its own initial velocity. A member that falls is frozen by
`jnp.where`, which costs the same as stepping it, so the cost does not depend on the gait.
Memory: `jax.devices()[0].memory_stats()['peak_bytes_in_use']` (process peak so far; batches run in
increasing order, so it is the peak of the largest batch so far) where the backend reports it, else
None; plus XLA's own `memory_analysis()` of each executable (arguments, outputs, temporaries).
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import platform
import re
import shlex
import statistics
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bench_report import print_tables  # noqa: E402  (the printing, apart from the timing)

FULL_BATCHES = (1, 64, 1088, 4096, 16384)
QUICK_BATCHES = (1, 64)
QUICK_STEPS = 500


def _ints(text: str) -> list[int]:
    try:
        vals = [int(x) for x in text.replace(" ", "").split(",") if x]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}")
    if not vals or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return vals


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help=f"smoke run: CPU (unless --platform), batches {QUICK_BATCHES}, {QUICK_STEPS} steps, "
                        "3 repeats, short C MuJoCo runs")
    p.add_argument("--batches", type=_ints, default=None, help=f"comma list (default {FULL_BATCHES})")
    p.add_argument("--steps", type=int, default=None, help="scan length per timed call (default 2000 = 1 s at dt 0.5 ms)")
    p.add_argument("--unroll", type=_ints, default=[1], help="scan unroll, or a comma list to sweep (default 1)")
    p.add_argument("--repeats", type=int, default=None, help="timed calls per row, median reported (default 5; quick 3)")
    p.add_argument("--dt", type=float, default=5e-4)
    p.add_argument("--backend", choices=("mjx", "planar", "fused"), default="mjx",
                   help="skeleton dynamics backend; fused: the numba kernel of envs/fused beside the JAX planar step")
    p.add_argument("--fused-target", choices=("cpu", "gpu"), default="cpu",
                   help="with --backend fused: the numba CPU kernel or the numba-cuda GPU kernel (state kept on the GPU)")
    p.add_argument("--fused-threads", type=int, default=64, help="threads per block of the fused GPU kernel")
    p.add_argument("--w", type=str, default=None,
                   help="a w file (wparams.save) to perturb per member instead of the default w (a gait that runs)")
    p.add_argument("--out", type=str, default=None, help="write all results as JSON here")
    p.add_argument("--label", type=str, default="", help="free text stored with the results")
    p.add_argument("--platform", type=str, default=None,
                   help="sets JAX_PLATFORMS (e.g. cpu, cuda); --quick implies cpu unless given")
    p.add_argument("--cache-dir", type=str, default=str(ROOT / ".jax_cache"),
                   help="persistent XLA compile cache (default <repo>/.jax_cache)")
    p.add_argument("--no-cache", action="store_true", help="no persistent compile cache (true cold compile times)")
    p.add_argument("--no-donate", action="store_true", help="do not donate the carry")
    p.add_argument("--no-mujoco", action="store_true", help="skip the C MuJoCo baseline")
    p.add_argument("--mujoco-only", action="store_true", help="only the C MuJoCo baseline")
    p.add_argument("--no-rollout", action="store_true", help="skip the batched rollout rows")
    p.add_argument("--profile-stages", action="store_true",
                   help="also time skeleton / physics / delays / controller / full step separately")
    p.add_argument("--profile-batch", type=int, default=64, help="batch of --profile-stages and --count-kernels")
    p.add_argument("--count-kernels", action="store_true",
                   help="count kernels per scan step in the compiled HLO (full step and stages) and "
                        "XLA's cost analysis of one step; no timing unless other modes are asked for")
    p.add_argument("--dump-hlo", type=str, default=None, help="directory to write the compiled HLO texts into")
    a = p.parse_args(argv)
    if a.batches is None:
        a.batches = list(QUICK_BATCHES if a.quick else FULL_BATCHES)
    if a.steps is None:
        a.steps = QUICK_STEPS if a.quick else 2000
    if a.repeats is None:
        a.repeats = 3 if a.quick else 5
    if a.repeats < 3:
        p.error("--repeats must be >= 3 (the median of at least 3 timed calls)")
    if a.steps < 1:
        p.error("--steps must be >= 1")
    a.batches = sorted(set(a.batches))  # increasing: the process-wide peak memory is then the current batch's
    if a.count_kernels and not (a.profile_stages or a.mujoco_only) and "--batches" not in " ".join(argv or sys.argv):
        a.no_rollout = True  # plain --count-kernels: compile only
        a.no_mujoco = True
    if a.mujoco_only:
        a.no_rollout = True
    return a


# ---------------------------------------------------------------------------------------- timing
def _median_time(fn, repeats: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


# --------------------------------------------------------------------------------- HLO inspection
_FREE_OPS = {"parameter", "get-tuple-element", "tuple", "constant", "bitcast", "after-all",
             "add-dependency", "opt-barrier", "partition-id", "replica-id"}
_COMP_START = re.compile(r"^(ENTRY\s+)?%?([\w.\-]+)\s.*\{\s*$")
_OPCODE = re.compile(r"\s([a-z][a-z0-9\-]*)\(")


def _parse_hlo(text: str) -> tuple[dict[str, list[str]], str | None]:
    """Computations of an HLO module text: name -> instruction lines; also the ENTRY name."""
    comps, entry, cur = {}, None, None
    for line in text.splitlines():
        s = line.strip()
        if cur is None:
            m = _COMP_START.match(s)
            if m and not s.startswith("HloModule"):
                cur = m.group(2)
                comps[cur] = []
                if m.group(1):
                    entry = cur
        elif s == "}":
            cur = None
        elif s and "=" in s:
            comps[cur].append(s)
    return comps, entry


def _opcode(instr: str) -> str:
    rhs = instr.split("=", 1)[1]
    m = _OPCODE.search(" " + rhs)
    return m.group(1) if m else "?"


def _attr(instr: str, key: str) -> str | None:
    m = re.search(key + r"=%?([\w.\-]+)", instr)
    return m.group(1) if m else None


def _trip_count(instr: str) -> int | None:
    m = re.search(r'"known_trip_count":\{"n":"(\d+)"', instr)
    return int(m.group(1)) if m else None


_DT_BYTES = {"pred": 1, "s8": 1, "u8": 1, "s16": 2, "u16": 2, "f16": 2, "bf16": 2, "s32": 4, "u32": 4,
             "f32": 4, "s64": 8, "u64": 8, "f64": 8}


def _out_bytes(instr: str, op: str) -> int:
    """Bytes of an instruction's result (all tuple elements)."""
    ty = instr.split("=", 1)[1].split(f" {op}(", 1)[0]
    n = 0
    for dt, dims in re.findall(r"\b(pred|[subf]\d+|bf16)\[([\d,]*)\]", ty):
        k = 1
        for d in dims.split(","):
            if d:
                k *= int(d)
        n += k * _DT_BYTES.get(dt, 4)
    return n


def _count_computation(comps, name, depth=0) -> dict:
    """Kernel-like instructions of one computation (nested loops multiplied by their trip count)."""
    by_op: dict[str, int] = {}
    targets: dict[str, int] = {}
    nested = []
    total = 0
    out_bytes = 0
    biggest = []
    for ins in comps.get(name, []):
        op = _opcode(ins)
        if op in _FREE_OPS:
            continue
        if op not in ("while", "call"):
            nb = _out_bytes(ins, op)
            out_bytes += nb
            biggest.append((nb, op, ins.split("=", 1)[1].split(f" {op}(", 1)[0].strip()[:80]))
        if op == "while" and depth < 4:
            body = _attr(ins, "body")
            n = _trip_count(ins)
            sub = _count_computation(comps, body, depth + 1)
            nested.append({"body": body, "trip_count": n, "kernels_per_iter": sub["kernels"]})
            total += 1 + sub["kernels"] * (n or 1)  # +1: the condition (a host round trip on GPU)
            by_op["while"] = by_op.get("while", 0) + 1
            continue
        if op in ("call", "conditional", "async-start") and depth < 4:
            called = _attr(ins, "to_apply") or _attr(ins, "calls")
            if called in comps and op == "call":  # e.g. a GPU command buffer (CUDA graph) of kernels
                sub = _count_computation(comps, called, depth + 1)
                total += sub["kernels"]
                out_bytes += sub["out_bytes"]
                for k, v in sub["by_op"].items():
                    by_op[k] = by_op.get(k, 0) + v
                key = "calls (command buffers)" if "command_buffer" in called else "calls"
                by_op[key] = by_op.get(key, 0) + 1
                continue
        if op == "custom-call":
            t = re.search(r'custom_call_target="([^"]+)"', ins)
            t = t.group(1) if t else "?"
            targets[t] = targets.get(t, 0) + 1
        by_op[op] = by_op.get(op, 0) + 1
        total += 1
    biggest.sort(reverse=True)
    return {"kernels": total, "by_op": dict(sorted(by_op.items(), key=lambda kv: -kv[1])),
            "custom_call_targets": targets, "nested_loops": nested, "out_bytes": out_bytes,
            "largest_outputs": [{"bytes": b, "op": o, "shape": t} for b, o, t in biggest[:8]]}


def count_kernels(hlo_text: str, unroll: int = 1) -> dict:
    """Kernel-like instructions inside the body of the largest top-level while loop (the time scan).

    On GPU every fusion, custom call (cuSOLVER/cuBLAS: one or more kernels each), copy, unfused
    dot/reduce/scatter/gather/dynamic-update-slice is at least one launch, and the loop condition is
    a device-to-host round trip. On CPU the fusion decisions differ: there the count is an estimate.
    """
    comps, entry = _parse_hlo(hlo_text)
    loops = []  # the time scan: prefer the entry's while loops, else any (e.g. wrapped in a call)
    for cname in [entry] + [c for c in comps if c != entry]:
        for ins in comps.get(cname, []):
            if _opcode(ins) == "while":
                body = _attr(ins, "body")
                loops.append((cname == entry, _trip_count(ins) or 0, len(comps.get(body, [])), body, ins))
        if loops and cname == entry:
            break
    if not loops:
        return {"error": "no while loop in the compiled HLO"}
    *_, body, ins = max(loops)
    res = _count_computation(comps, body)
    res.update(scan_body=body, trip_count=_trip_count(ins), unroll=unroll,
               kernels_per_step=res["kernels"] / max(unroll, 1),
               out_bytes_per_step=res["out_bytes"] / max(unroll, 1),
               entry_kernels_outside_loop=sum(1 for i in comps[entry] if _opcode(i) not in _FREE_OPS) - len(loops),
               n_instructions_in_body=len(comps.get(body, [])))
    return res


def _cost(compiled) -> dict | None:
    try:
        c = compiled.cost_analysis()
    except Exception as e:  # noqa: BLE001 -- not every backend implements it
        return {"error": repr(e)}
    if isinstance(c, (list, tuple)):
        c = c[0] if c else None
    if not c:
        return None
    keep = ("flops", "transcendentals", "bytes accessed", "optimal_seconds")
    return {k: float(c[k]) for k in keep if k in c}


def _mem_analysis(compiled) -> dict | None:
    try:
        m = compiled.memory_analysis()
    except Exception as e:  # noqa: BLE001
        return {"error": repr(e)}
    if m is None:
        return None
    out = {}
    for k in ("argument_size_in_bytes", "output_size_in_bytes", "alias_size_in_bytes",
              "temp_size_in_bytes", "generated_code_size_in_bytes"):
        v = getattr(m, k, None)
        if v is not None:
            out[k] = int(v)
    return out


# ------------------------------------------------------------------------------------ the model
class Env:
    """The environment's scenario columns (`envs.rollout.Columns`, one column) and per-member inputs."""

    def __init__(self, dt: float, backend: str = "mjx", w_path: str | None = None):
        import jax
        import jax.numpy as jnp
        import numpy as np
        from envs import rollout, scenario, step as st
        from neuromech import wparams

        self.dt = dt
        # t_end past any timed run: the averaging windows stay open, so measures keep accumulating
        spec = scenario.ScenarioSpec("bench", (3.0,), (0.0,), t_end=1000.0, settle=4.0, rough_seed=None,
                                     rough_start=10.0)
        self.cols = rollout.Columns.build(st.EnvConsts.build(dt=dt, backend=backend), [spec], n_steps=0)
        self.ec = self.cols.ec
        self.sc = jax.tree_util.tree_map(lambda x: x[0], self.cols.scen)
        self.s0 = jax.tree_util.tree_map(lambda x: x[0], self.cols.s0)
        self.w0 = np.asarray(wparams.load(w_path) if w_path else wparams.defaults(), np.float64)
        self.lo, self.hi = wparams.lower(), wparams.upper()
        self.jnp, self.np = jnp, np

    def inputs(self, batch: int, seed: int = 0):
        """w (batch, 64), dc (batch, 5), s (batch,) EnvState: distinct per member, none zero."""
        import jax
        np, jnp = self.np, self.jnp
        rng = np.random.default_rng(seed + batch)
        w = np.clip(self.w0 * (1.0 + 0.01 * rng.standard_normal((batch, self.w0.size))), self.lo, self.hi)
        dc = 0.01 * rng.standard_normal((batch, 5))
        dtype = self.s0.phys.qpos.dtype
        dq = jnp.asarray(1e-3 * rng.standard_normal((batch, 9)), dtype)

        @jax.jit
        def tile(s0, dq):  # one dispatch, and fresh (donatable) buffers
            s = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (dq.shape[0],) + x.shape), s0)
            return s.replace(phys=s.phys.replace(qvel=s.phys.qvel + dq))
        return jnp.asarray(w, dtype), jnp.asarray(dc, dtype), tile(self.s0, dq)

    def state_bytes(self) -> int:
        import jax
        return int(sum(x.size * x.dtype.itemsize for x in jax.tree_util.tree_leaves(self.s0)))

    def state_breakdown(self) -> dict:
        import jax
        out = {}
        for path, x in jax.tree_util.tree_leaves_with_path(self.s0):
            top = jax.tree_util.keystr(path[:1])
            out[top] = out.get(top, 0) + int(x.size * x.dtype.itemsize)
        return out


def make_rollout(env: Env, n_steps: int, unroll: int, donate: bool):
    """jit(vmap over members of rollout.rollout); returns the final EnvState (the carry only)."""
    import jax
    from envs import rollout

    ec, sc = env.ec, env.sc

    def run(w, dc, s):
        def one(w1, dc1, s1):
            return rollout.rollout(ec, w1, dc1, sc, s1, n_steps, unroll)[1]
        return jax.vmap(one)(w, dc, s)

    return jax.jit(run, donate_argnums=(2,) if donate else ())


def _cache_listener():
    """Counts persistent-cache hits/misses through jax.monitoring (if this jax exposes the events)."""
    counts = {"hits": 0, "misses": 0}
    try:
        import jax.monitoring as mon

        def on_event(name, **kw):
            if name.endswith("compilation_cache/cache_hits"):
                counts["hits"] += 1
            elif name.endswith("compilation_cache/cache_misses"):
                counts["misses"] += 1
        mon.register_event_listener(on_event)
    except Exception:  # noqa: BLE001
        counts["hits"] = counts["misses"] = None
    return counts


def _compile(jitted, args, cache_counts):
    h0, m0 = cache_counts["hits"], cache_counts["misses"]
    t0 = time.perf_counter()
    lowered = jitted.lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    hit = None if h0 is None else (cache_counts["hits"] > h0)
    return compiled, t1 - t0, t2 - t1, hit


def _peak_mem():
    import jax
    try:
        st = jax.devices()[0].memory_stats()
    except Exception:  # noqa: BLE001
        return None, None
    if not st:
        return None, None
    return st.get("peak_bytes_in_use"), st.get("bytes_in_use")


def bench_rollout(env: Env, batch: int, unroll: int, args, cache_counts) -> dict:
    import jax
    import numpy as np

    donate = (not args.no_donate) and jax.default_backend() != "cpu"  # CPU cannot donate
    jitted = make_rollout(env, args.steps, unroll, donate)
    w, dc, s = env.inputs(batch)
    compiled, lower_s, compile_s, hit = _compile(jitted, (w, dc, s), cache_counts)
    hlo = compiled.as_text()
    if args.dump_hlo:
        pathlib.Path(args.dump_hlo).mkdir(parents=True, exist_ok=True)
        (pathlib.Path(args.dump_hlo) / f"rollout_b{batch}_u{unroll}.hlo.txt").write_text(hlo)
    kern = count_kernels(hlo, unroll)

    state = {"s": s}

    def call():
        state["s"] = compiled(w, dc, state["s"])
        jax.block_until_ready(state["s"])

    t0 = time.perf_counter()
    call()  # warm-up
    warm_s = time.perf_counter() - t0
    run_s, times = _median_time(call, args.repeats)
    peak, in_use = _peak_mem()
    s_end = state["s"]
    done = float(np.mean(np.asarray(s_end.done)))
    finite = bool(np.all(np.isfinite(np.asarray(s_end.phys.qpos))))
    n = batch * args.steps
    row = {
        "kind": "rollout", "batch": batch, "unroll": unroll, "steps": args.steps, "dt": env.dt,
        "lower_s": lower_s, "compile_s": compile_s, "cache_hit": hit, "warmup_s": warm_s,
        "run_s": run_s, "run_s_all": times, "run_s_min": min(times),
        "us_per_batched_step": run_s / args.steps * 1e6,
        "us_per_env_step": run_s / n * 1e6,
        "env_steps_per_s": n / run_s,
        "sim_s_per_wall_s": n * env.dt / run_s,
        "peak_mem_bytes": peak, "bytes_in_use": in_use,
        "xla_memory": _mem_analysis(compiled),
        "kernels_per_step": kern.get("kernels_per_step"),
        "kernel_out_bytes_per_env_step": (kern["out_bytes_per_step"] / batch) if "out_bytes_per_step" in kern else None,
        "donated": donate, "frac_done": done, "all_finite": finite,
        "t_end_s": float(np.asarray(s_end.t).max()) * env.dt,
    }
    del state, s_end, compiled
    return row


def bench_fused(env: Env, batch: int, args) -> dict:
    """The fused kernel (`envs.fused`, numba on the CPU) on the inputs `bench_rollout` uses at this batch:
    each timed call advances the members args.steps steps from where the last call left them."""
    import numpy as np
    from envs import fused
    from envs.fused import compile as fc, host

    w, dc, s = env.inputs(batch)
    cf, ci = host.consts(env.ec)
    rows = host.pack_state(s)
    W = np.array(np.asarray(w, np.float32)[:, None, :], order="C")
    DC = np.array(dc, np.float32, order="C")
    col = np.zeros(batch, np.int64)
    cols = fused._columns(env.cols.scen)
    t0 = time.perf_counter()
    if args.fused_target == "gpu":
        from numba import cuda
        kernel = fc.gpu()
        one = [cuda.to_device(np.ascontiguousarray(a)) for a in (cf, ci, W[:1], DC[:1], col[:1], *cols,
                                                                  *(r[:1] for r in rows))]
        kernel[1, 1](*one, 1)
        cuda.synchronize()
        d = [cuda.to_device(a) for a in (cf, ci, W, DC, col, *cols, *rows)]
        threads = args.fused_threads
        blocks = (batch + threads - 1) // threads

        def call():
            kernel[blocks, threads](*d, args.steps)
            cuda.synchronize()
    else:
        run = fc.cpu()
        run(cf, ci, W[:1], DC[:1], col[:1], *cols, *(a[:1].copy() for a in rows), 1)

        def call():
            run(cf, ci, W, DC, col, *cols, *rows, args.steps)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    call()
    warm_s = time.perf_counter() - t0
    run_s, times = _median_time(call, args.repeats)
    if args.fused_target == "gpu":
        for a, da in zip(rows, d[13:]):
            da.copy_to_host(a)
    import numba
    n = batch * args.steps
    return {"kind": "rollout", "implementation": f"fused (numba {args.fused_target.upper()})", "batch": batch, "unroll": 1,
            "threads_per_block": args.fused_threads if args.fused_target == "gpu" else None,
            "steps": args.steps, "dt": env.dt, "lower_s": 0.0, "compile_s": compile_s, "cache_hit": None,
            "warmup_s": warm_s, "run_s": run_s, "run_s_all": times, "run_s_min": min(times),
            "us_per_batched_step": run_s / args.steps * 1e6, "us_per_env_step": run_s / n * 1e6,
            "env_steps_per_s": n / run_s, "sim_s_per_wall_s": n * env.dt / run_s, "peak_mem_bytes": None,
            "bytes_in_use": None, "kernels_per_step": None, "numba": numba.__version__,
            "numba_threads": numba.get_num_threads(), "frac_done": float(np.mean(rows[1][:, -1] != 0)),
            "all_finite": bool(np.all(np.isfinite(rows[0]))), "t_end_s": float(rows[1][:, -2].max()) * env.dt}


# ------------------------------------------------------------------------------- stage profiling
def stage_fns(env: Env):
    """Per-member (init carry, step) of each stage; every stage's carry feeds its next step, so XLA
    cannot hoist the work out of the loop."""
    import jax
    import jax.numpy as jnp
    from envs import physics, step as st
    from neuromech import delay, reflex, sensors, skeleton

    ec, sc = env.ec, env.sc
    pc = ec.phys
    s0 = env.s0
    dtype = s0.phys.qpos.dtype

    def skel_init(w, dc, s):
        return (s.phys.qpos, s.phys.qvel, w[:9] * 1e-3)

    def skel_step(c):  # MJX M + bias, D-augmented 9x9 Cholesky solve, Euler: C MuJoCo's share
        q, v, tau = c
        d = 10.0 * jnp.eye(9, dtype=dtype)
        q2, v2 = skeleton.advance(pc.model, pc.data0, q, v, tau - 1.0 * v, d, pc.dt)
        return (q2, v2, tau)

    def phys_init(w, dc, s):
        return s.phys

    def phys_step(ps):  # kinematics, contact, limits, muscles (stim floor), skeleton
        return physics.passive_step(pc, ps, sc.terrain)[0]

    def delay_init(w, dc, s):
        x = sensors.pack(st._sensor_sample(ec, s.phys, physics.sense(pc, s.phys, sc.terrain)[0]))
        return (s.ring_aff, s.ring_eff, s.t, x, w[:18])

    def delay_step(c):  # afferent ring write + per-signal read, efferent ring write + read
        ra, re_, t, x, u = c
        ra = delay.write(ra, t, x)
        y = delay.read(ra, t, ec.aff_steps)
        re_ = delay.write(re_, t, u)
        u2 = delay.read(re_, t, ec.eff_steps)
        return (ra, re_, t + 1, x + 1e-6 * y, u2 * (1.0 - 1e-6))

    def ctrl_init(w, dc, s):
        sd = physics.sense(pc, s.phys, sc.terrain)[0]
        x = sensors.pack(st._sensor_sample(ec, s.phys, sd))
        return (w, x, s.ctrl, jnp.zeros((), dtype))

    def ctrl_step(c):  # reflex.control on fixed sensors, nudged by the last output (no hoisting)
        w, x, cs, u = c
        sens = sensors.unpack(x + u)
        mod = reflex.Modulation(d_alpha_tgt=1e-3 * u, d_theta_tgt=-1e-3 * u)
        stim, cs, _ = reflex.control(ec.ctrl, w, sens, cs, mod)
        return (w, x, cs, 1e-6 * jnp.sum(stim))

    def full_init(w, dc, s):
        return (w, dc, s)

    def full_step(c):
        w, dc, s = c
        return (w, dc, st.step(ec, w, dc, sc, s))

    return {
        "skeleton (MJX M+bias, 9x9 chol, Euler)": (skel_init, skel_step),
        "physics (passive_step)": (phys_init, phys_step),
        "delays (ring write+read)": (delay_init, delay_step),
        "controller (reflex.control)": (ctrl_init, ctrl_step),
        "full step": (full_init, full_step),
    }


def make_stage(init, stepf, n_steps: int, unroll: int, donate: bool):
    import jax

    def run(c):
        def one(c1):
            return jax.lax.scan(lambda x, _: (stepf(x), None), c1, None, length=n_steps, unroll=unroll)[0]
        return jax.vmap(one)(c)

    return jax.jit(run, donate_argnums=(0,) if donate else ())


def bench_stages(env: Env, args, cache_counts, time_them: bool, out_kernels: dict) -> list[dict]:
    import jax

    batch = args.profile_batch
    w, dc, s = env.inputs(batch, seed=1)
    rows = []
    donate = (not args.no_donate) and jax.default_backend() != "cpu"
    for name, (init, stepf) in stage_fns(env).items():
        c0 = jax.jit(jax.vmap(init))(w, dc, s)
        c0 = jax.tree_util.tree_map(lambda x: jax.numpy.array(x, copy=True), c0)
        jitted = make_stage(init, stepf, args.steps, 1, donate)
        compiled, lower_s, compile_s, hit = _compile(jitted, (c0,), cache_counts)
        hlo = compiled.as_text()
        if args.dump_hlo:
            pathlib.Path(args.dump_hlo).mkdir(parents=True, exist_ok=True)
            safe = re.sub(r"\W+", "_", name).strip("_")
            (pathlib.Path(args.dump_hlo) / f"stage_{safe}_b{batch}.hlo.txt").write_text(hlo)
        kern = count_kernels(hlo, 1)
        out_kernels[f"stage: {name} (batch {batch})"] = kern
        row = {"kind": "stage", "stage": name, "batch": batch, "unroll": 1, "steps": args.steps,
               "lower_s": lower_s, "compile_s": compile_s, "cache_hit": hit,
               "kernels_per_step": kern.get("kernels_per_step")}
        if time_them:
            box = {"c": c0}

            def call():
                box["c"] = compiled(box["c"])
                jax.block_until_ready(box["c"])
            call()
            run_s, times = _median_time(call, args.repeats)
            n = batch * args.steps
            row.update(run_s=run_s, run_s_all=times, us_per_batched_step=run_s / args.steps * 1e6,
                       us_per_env_step=run_s / n * 1e6, env_steps_per_s=n / run_s)
            del box
        rows.append(row)
        del compiled, c0
    full = next((r for r in rows if r["stage"] == "full step"), None)
    if full and "us_per_batched_step" in full:
        for r in rows:
            r["share_of_full"] = r["us_per_batched_step"] / full["us_per_batched_step"]
    return rows


def one_step_cost(env: Env) -> dict:
    """XLA's cost analysis of ONE unbatched step (flops, transcendentals, bytes accessed)."""
    import jax
    from envs import step as st
    w, dc, s = env.inputs(1, seed=2)
    w1, dc1 = w[0], dc[0]
    s1 = jax.tree_util.tree_map(lambda x: x[0], s)
    compiled = jax.jit(lambda w, dc, s: st.step(env.ec, w, dc, env.sc, s)).lower(w1, dc1, s1).compile()
    return {"cost": _cost(compiled), "xla_memory": _mem_analysis(compiled)}


# ----------------------------------------------------------------------------------- C MuJoCo
def bench_mujoco(env: Env, args) -> list[dict]:
    """C MuJoCo's skeleton-only step (same MJCF, Euler, constraints off), single- and all-core."""
    import mujoco
    import numpy as np
    from envs.step import Pose
    from mujoco import rollout as mjr
    from neuromech import skeleton

    m = skeleton.mj_model(env.ec.body, env.dt)
    q0, v0 = Pose().qpos_qvel(env.ec.body.seg)
    rng = np.random.default_rng(3)
    ncpu = os.cpu_count() or 1
    rows = []
    n_py = min(args.steps, 2000)
    n_c = args.steps

    def fresh(d, k=0):
        mujoco.mj_resetData(m, d)
        d.qpos[:] = q0
        d.qvel[:] = v0 + 1e-3 * rng.standard_normal(9)
        d.qfrc_applied[:] = 1e-3 * rng.standard_normal(9)
        mujoco.mj_forward(m, d)

    def add(kind, nthread, nbatch, nstep, run_s, times, note):
        n = nbatch * nstep
        rows.append({"kind": "mujoco_c", "method": kind, "nthread": nthread, "nbatch": nbatch, "nstep": nstep,
                     "run_s": run_s, "run_s_all": times, "us_per_env_step": run_s / n * 1e6,
                     "env_steps_per_s": n / run_s, "sim_s_per_wall_s": n * env.dt / run_s, "note": note})

    d = mujoco.MjData(m)

    # 1. a plain Python loop over mj_step (Python call overhead included)
    def py_loop():
        fresh(d)
        for _ in range(n_py):
            mujoco.mj_step(m, d)
    py_loop()
    t, ts = _median_time(py_loop, args.repeats)
    add("mj_step python loop", 1, 1, n_py, t, ts, "includes ~1 us of Python call overhead per step (and a reset)")

    # 2. mj_step(m, d, nstep): the loop in C
    def c_loop():
        fresh(d)
        mujoco.mj_step(m, d, nstep=n_c)
    c_loop()
    t, ts = _median_time(c_loop, args.repeats)
    add("mj_step(nstep) C loop", 1, 1, n_c, t, ts, "one MjData, loop inside C")
    if not np.all(np.isfinite(d.qpos)):
        rows[-1]["note"] += "; WARNING: state non-finite"

    # 3./4. mujoco.rollout: 1 thread, then all cores, many initial states
    nstate = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    spec = mujoco.mjtState.mjSTATE_QFRC_APPLIED
    nctrl = mujoco.mj_stateSize(m, spec)

    def init_states(nb):
        out = np.empty((nb, nstate))
        for i in range(nb):
            fresh(d)
            mujoco.mj_getState(m, d, out[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        return out

    def do_rollout(nthread, nbatch, nstep, note):
        datas = [mujoco.MjData(m) for _ in range(nthread)]
        x0 = init_states(nbatch)
        ctrl = 1e-3 * rng.standard_normal((nbatch, 1, nctrl))  # tiled over time
        ctrl = np.repeat(ctrl, nstep, axis=1)
        state_out = np.empty((nbatch, nstep, nstate))
        sens_out = np.empty((nbatch, nstep, 0))

        def go():
            mjr.rollout(m, datas, x0, ctrl, control_spec=spec, state=state_out, sensordata=sens_out,
                        persistent_pool=nthread > 1)
        go()
        t, ts = _median_time(go, args.repeats)
        add("mujoco.rollout", nthread, nbatch, nstep, t, ts, note)
        if not np.all(np.isfinite(state_out[:, -1])):
            rows[-1]["note"] += "; WARNING: state non-finite"

    nstep_r = min(n_c, 1000)
    do_rollout(1, 4 if args.quick else 16, nstep_r,
               "1 thread; records the full state each step (nstate = %d doubles)" % nstate)
    nb_all = max(8 * ncpu, 64) if not args.quick else max(4 * ncpu, 16)
    do_rollout(ncpu, nb_all, nstep_r, f"nthread = os.cpu_count() = {ncpu}; persistent pool")
    try:
        mjr.shutdown_persistent_pool()
    except Exception:  # noqa: BLE001
        pass

    # 5. mujoco.batch.Batch (GIL-free pool, no recording), where this mujoco has it
    try:
        import mujoco.batch as mjb
    except ImportError:
        mjb = None
    if mjb is not None and hasattr(mjb, "Batch"):
        for nthread, nsim in ((1, 1), (1, 16), (0, nb_all)):
            try:
                b = mjb.Batch(m, nsim, nthread=nthread)
                qpos, qvel = b.bind("qpos"), b.bind("qvel")
                qfrc = b.bind("qfrc_applied")

                def go():
                    qpos[:] = q0
                    qvel[:] = v0 + 1e-3 * rng.standard_normal((nsim, 9))
                    qfrc[:] = 1e-3 * rng.standard_normal((nsim, 9))
                    b.step(nstep=nstep_r)
                go()
                t, ts = _median_time(go, args.repeats)
                add("mujoco.batch.Batch.step", b.nthread, nsim, nstep_r, t, ts,
                    "no recording" + ("" if nthread else f"; nthread 0 = all {ncpu} CPUs"))
                if not np.all(np.isfinite(np.asarray(qpos))):
                    rows[-1]["note"] += "; WARNING: state non-finite"
                del b
            except Exception as e:  # noqa: BLE001
                rows.append({"kind": "mujoco_c", "method": "mujoco.batch.Batch.step", "error": repr(e)})
    return rows


# ----------------------------------------------------------------------------------------- main
def main(argv=None) -> int:
    args = parse_args(argv)
    if args.platform is not None:
        os.environ["JAX_PLATFORMS"] = args.platform
    elif args.quick:
        os.environ.setdefault("JAX_PLATFORMS", "cpu")
    t_start = time.perf_counter()

    import jax
    if not args.no_cache:
        jax.config.update("jax_compilation_cache_dir", args.cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    cache_counts = _cache_listener()
    import mujoco

    dev = jax.devices()[0]
    cmd = " ".join(shlex.quote(x) for x in ["python", *sys.argv]) if argv is None else \
        " ".join(shlex.quote(x) for x in ["bench_step.py", *argv])
    res = {
        "meta": {
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "command": cmd, "label": args.label, "host": platform.node(),
            "python": platform.python_version(), "jax": jax.__version__,
            "jaxlib": getattr(__import__("jaxlib"), "__version__", None),
            "mujoco": mujoco.__version__, "mujoco_mjx": _version("mujoco-mjx"),
            "backend": jax.default_backend(), "device_kind": dev.device_kind, "n_devices": jax.device_count(),
            "cpu_count": os.cpu_count(), "cpu_model": _cpu_model(), "numba": _version("numba"), "x64": _x64(jax),
            "loadavg_at_start": _loadavg(),
            "cache_dir": None if args.no_cache else args.cache_dir, "repeats": args.repeats,
            "steps": args.steps, "dt": args.dt, "quick": args.quick,
            "xla_flags": os.environ.get("XLA_FLAGS"),
        },
        "rows": [], "stages": [], "mujoco_c": [], "kernels": {},
    }

    def dump():
        if args.out:
            pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            res["meta"]["total_wall_s"] = time.perf_counter() - t_start
            pathlib.Path(args.out).write_text(json.dumps(res, indent=1, default=_json_default))

    common = {k: res["meta"][k] for k in ("device_kind", "backend", "jax", "mujoco", "date", "command", "label")}
    env = Env(args.dt, "planar" if args.backend == "fused" else args.backend, args.w)
    res["state_bytes"] = env.state_bytes()
    res["state_breakdown"] = env.state_breakdown()

    if not args.no_rollout:
        for b in args.batches:
            for u in args.unroll:
                try:
                    row = {**bench_rollout(env, b, u, args, cache_counts), "implementation": "jax"}
                except Exception as e:  # noqa: BLE001 -- e.g. out of memory: keep the other rows
                    row = {"kind": "rollout", "batch": b, "unroll": u, "error": f"{type(e).__name__}: {e}"[:2000]}
                    print(f"batch {b} unroll {u}: {row['error'][:300]}", file=sys.stderr)
                res["rows"].append({**row, **common})
                if "error" not in row:
                    print(f"  batch {b:>6} unroll {u}: compile {row['compile_s']:.1f} s, "
                          f"{row['us_per_batched_step']:.1f} us/batched step, {row['env_steps_per_s']:.3g} env-steps/s",
                          flush=True)
                dump()
            if args.backend == "fused":
                try:
                    row = bench_fused(env, b, args)
                except Exception as e:  # noqa: BLE001 -- keep the JAX rows of this run
                    row = {"kind": "rollout", "implementation": "fused", "batch": b, "unroll": 1,
                           "error": f"{type(e).__name__}: {e}"[:2000]}
                    print(f"batch {b} fused: {row['error'][:300]}", file=sys.stderr)
                res["rows"].append({**row, **common})
                if "error" not in row:
                    print(f"  batch {b:>6} fused: compile/load {row['compile_s']:.1f} s, "
                          f"{row['us_per_batched_step']:.1f} us/batched step, {row['env_steps_per_s']:.3g} env-steps/s",
                          flush=True)
                dump()

    if args.profile_stages or args.count_kernels:
        res["stages"] = [{**r, **common} for r in bench_stages(env, args, cache_counts, time_them=args.profile_stages,
                                                                 out_kernels=res["kernels"])]
        dump()
    if args.count_kernels:
        res["one_step_cost"] = one_step_cost(env)
        dump()

    if not args.no_mujoco:
        res["mujoco_c"] = [{**r, **common} for r in bench_mujoco(env, args)]
        dump()

    ok_rows = [r for r in res["rows"] if "error" not in r]
    res["rows"] = ok_rows + [r for r in res["rows"] if "error" in r]
    print_tables({**res, "rows": ok_rows})
    for r in res["rows"]:
        if "error" in r:
            print(f"ERROR batch {r['batch']} unroll {r['unroll']}: {r['error'][:300]}")
    res["meta"]["total_wall_s"] = time.perf_counter() - t_start
    res["meta"]["loadavg_at_end"] = _loadavg()
    print(f"\nload average at start {res['meta']['loadavg_at_start']}, at end {res['meta']['loadavg_at_end']} "
          f"(other processes on this machine distort CPU timings)")
    print(f"total wall {res['meta']['total_wall_s']:.1f} s" + (f"; results -> {args.out}" if args.out else ""))
    dump()
    return 0


def _x64(jax) -> bool:
    try:
        return bool(jax.config.read("jax_enable_x64"))
    except Exception:  # noqa: BLE001
        return bool(getattr(jax.config, "jax_enable_x64", False))


def _cpu_model():
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def _loadavg():
    try:
        return list(os.getloadavg())
    except (AttributeError, OSError):
        return None


def _version(dist: str):
    try:
        from importlib.metadata import version
        return version(dist)
    except Exception:  # noqa: BLE001
        return None


def _json_default(o):
    try:
        import numpy as np
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:
        pass
    return str(o)


if __name__ == "__main__":
    sys.exit(main())
