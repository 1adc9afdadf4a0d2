#!/usr/bin/env python
"""The GPU kernel of `envs.fused` in numba's CUDA simulator, on the CPU, against the CPU kernel: the same
random states as tests/test_fused.py, a few steps, every field of the state compared (the two must agree
to float rounding; they are one source; the CPU kernel built without FMA contraction, as the simulator
rounds). Slow: the simulator interprets every thread in Python (about
2 s per member-step).

    python benchmarks/fused_cudasim.py --members 4 --steps 2
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys

os.environ["NUMBA_ENABLE_CUDASIM"] = "1"  # before numba.cuda is imported
os.environ["NEUROMECH_FUSED_NO_FMA"] = "1"  # the CPU build rounded as the simulator (no fused multiply-add)
ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--members", type=int, default=4)
    ap.add_argument("--steps", type=int, default=2)
    a = ap.parse_args(argv)
    import jax
    import numpy as np
    from envs import fused, step as st
    from test_fused import _random_states

    ec = st.EnvConsts.build(backend="planar")
    scen, s, w, dc = _random_states(ec, a.members)
    gpu = fused.rollout_state(ec, w[None], dc[None], scen, s, a.steps, target="gpu")
    cpu = fused.rollout_state(ec, w[None], dc[None], scen, s, a.steps, target="cpu")
    worst = 0.0
    for (p, x), y in zip(jax.tree_util.tree_flatten_with_path(cpu)[0], jax.tree_util.tree_leaves(gpu)):
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        same = np.array_equal(x, y, equal_nan=True)
        if not same:
            fin = np.isfinite(x) & np.isfinite(y)
            d = float(np.max(np.abs(x[fin] - y[fin]))) if fin.any() else float("nan")
            scale = float(np.max(np.abs(x[fin]))) if fin.any() else 0.0
            worst = max(worst, d / scale if scale else d)
            print(f"{jax.tree_util.keystr(p)}: max |gpu - cpu| = {d:.3g} (scale {scale:.3g})")
    print(f"{a.members} members, {a.steps} steps: largest difference {worst:.3g} of a field's scale")
    return 0 if worst < 1e-6 else 1


if __name__ == "__main__":
    sys.exit(main())
