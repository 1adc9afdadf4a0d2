"""How much a committed gait depends on the precision of its dot products (docs/model.md, "Dot precision").

At JAX's default precision an NVIDIA H100 computes float32 dots in TF32: both operands rounded to a 10-bit
mantissa, products accumulated in float32. Since 2026-12-17 every dot of the step asks for HIGHEST
(tests/test_dense.py), so a GPU runs the CPU's plant; the results searched on an H100 before that ran on
the TF32 plant. This probe replays a result on the CPU either as it is (float32) or with TF32 emulated:
every float32 dot_general is lowered with its operands rounded to TF32 (round to nearest even), whatever
precision it asks for. It prints the mean pelvis speed over windows of the run and whether it fell.

    python benchmarks/tf32_probe.py RESULT --v 2.4 --seed 0            # float32 (RESULT: a K result, e.g. results/paper/K;
                                                                    # the TF32 K_search of 2026-12-17 is in commit 85ad9b1)
    python benchmarks/tf32_probe.py RESULT --v 2.4 --seed 0 --tf32     # the old GPU plant

The emulation rounds every dot; a GPU rounds the ones its GEMM kernels take (not necessarily all of them),
so the emulated plant brackets the old GPU plant rather than equalling it bit for bit.
"""
from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np


def tf32(x: jnp.ndarray) -> jnp.ndarray:
    """float32 x rounded to TF32 (10 mantissa bits, round to nearest even), kept as float32."""
    b = jax.lax.bitcast_convert_type(x, jnp.uint32)
    b = (b + jnp.uint32(0xFFF) + ((b >> 13) & jnp.uint32(1))) & jnp.uint32(0xFFFFE000)
    return jax.lax.bitcast_convert_type(b, jnp.float32)


def emulate_tf32_dots() -> None:
    """From now on, this process lowers every float32 dot on the CPU with TF32-rounded operands. At lowering
    time, after autodiff, so the forward-mode Jacobians of the skeleton are rounded as a GPU's would be."""
    from jax._src.interpreters import mlir
    from jax._src.lax import lax as lax_internal

    rnd = mlir.lower_fun(tf32, multiple_results=False)

    def rule(ctx, lhs, rhs, **kw):
        al, ar = ctx.avals_in
        if al.dtype == np.float32:
            lhs, = rnd(ctx.replace(avals_in=[al], avals_out=[al]), lhs)
        if ar.dtype == np.float32:
            rhs, = rnd(ctx.replace(avals_in=[ar], avals_out=[ar]), rhs)
        return lax_internal._dot_general_lower(ctx, lhs, rhs, platform="cpu", **kw)

    mlir.register_lowering(lax_internal.dot_general_p, rule, platform="cpu")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("result")
    ap.add_argument("--v", default="3.0", help="target speed(s) m/s, comma-separated segments 12 s apart")
    ap.add_argument("--seed", type=int, default=0, help="rough course (the result's rough_start)")
    ap.add_argument("--t-end", type=float, default=12.0)
    ap.add_argument("--search", type=int, default=0, help="which search of a sweep (its v_tgt order)")
    ap.add_argument("--tf32", action="store_true", help="emulate TF32 dots")
    a = ap.parse_args(argv)
    if a.tf32:
        emulate_tf32_dots()
    from experiments.api import load_result
    res = load_result(a.result)
    v = [float(x) for x in a.v.split(",")]
    spec = res.scenario(v_tgt=v, t_end=a.t_end, seg_start=[12.0 * i for i in range(len(v))], rough_seed=a.seed)
    t0 = time.perf_counter()
    traj = res.record(spec, stride=10, search=a.search)
    vx, t, done = np.asarray(traj.qvel[:, 0]), np.asarray(traj.t), np.asarray(traj.done)
    fell_at = float(t[np.argmax(done)]) if done.any() else None
    windows = {f"{lo:g}-{hi:g}": round(float(vx[(t >= lo) & (t < hi)].mean()), 3)
               for lo, hi in ((4, 8), (8, 12), (20, 30)) if ((t >= lo) & (t < hi)).any()}
    print(json.dumps({"result": a.result, "search": a.search, "v_tgt": v, "seed": a.seed,
                      "dots": "tf32" if a.tf32 else "float32", "fell_at_s": fell_at, "v_mean": windows,
                      "wall_s": round(time.perf_counter() - t0, 1), "jax": jax.__version__}))


if __name__ == "__main__":
    main()
