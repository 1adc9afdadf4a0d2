"""The fused backend: the whole closed-loop step as one kernel per member, many steps per call.

`evaluate(ec, w, dc, scen, s0, n_steps)` has the signature and the result of `envs.rollout.evaluate`
(Measures (pop, n_sc)); `rollout_state` returns the final `EnvState` batch as well (the equivalence
tests). The start states are the JAX reset's (`envs.rollout.reset`), so both implementations begin
from the same numbers. The JAX step stays the definition of the plant (docs/model.md,
"Implementations"): this kernel is the same model written per member in scalar code (`envs.fused.body`,
`solve`, `ctrl`, `meas`, `loop`), compiled with numba for the CPU (`envs.fused.compile.cpu`) and for NVIDIA GPUs
(`envs.fused.compile.gpu`). It covers the planar skeleton with one plant step per dt and no sensor noise;
other constants are refused with a one-line error (`envs.fused.host.check`).
"""
from __future__ import annotations

import os
import threading

import jax
import numpy as np

from envs.fused import host

_CPU_LOCK = threading.Lock()


def target() -> str:
    """Where the kernel runs: "gpu" (numba-cuda) or "cpu" (numba). NEUROMECH_FUSED_TARGET=cpu|gpu decides;
    unset, the kernel follows JAX's own choice of platform: the GPU when JAX's default backend is one and
    numba sees a CUDA device, else the CPU. Only the rounding differs between the two (docs/model.md)."""
    want = os.environ.get("NEUROMECH_FUSED_TARGET", "").strip().lower()
    if want in ("cpu", "gpu"):
        return want
    if want:
        raise ValueError(f"NEUROMECH_FUSED_TARGET={want!r}: allowed cpu or gpu (or unset)")
    if jax.default_backend() != "gpu":
        return "cpu"
    try:
        from numba import cuda
        return "gpu" if cuda.is_available() else "cpu"
    except ImportError:
        return "cpu"


def _columns(scen):
    f = lambda x: np.array(jax.device_get(x), np.float32, order="C")  # noqa: E731  (writable: one kernel type)
    return tuple(f(getattr(scen, n)) for n in ("v_tgt", "seg_start", "win_start", "win_end", "push_f",
                                                "push_start", "push_end", "terrain"))


def _broadcast(w, dc, scen, s0):
    """Member rows: w (P*C, n_w, 64) float32, dc (P*C, 5), the column of each row, s0 rows repeated."""
    w = np.array(jax.device_get(w), np.float32)  # copies: writable arrays, one kernel type
    dc = np.array(jax.device_get(dc), np.float32)
    if w.ndim == 3:
        w = w[:, :, None, :]
    P, C = w.shape[:2]
    if dc.shape != (P, C, 5):
        raise ValueError(f"dc must have shape ({P}, {C}, 5), got {dc.shape}")
    n_sc = np.shape(scen.v_tgt)[0]
    if C != n_sc:
        raise ValueError(f"w has {C} scenario columns, the scenario batch {n_sc}")
    n_seg = np.shape(scen.v_tgt)[1]
    if w.shape[2] not in (1, n_seg):
        raise ValueError(f"w has {w.shape[2]} segment rows; the scenarios have {n_seg} segments")
    col = np.tile(np.arange(C, dtype=np.int64), P)
    rows = host.pack_state(s0)
    rows = tuple(np.ascontiguousarray(np.tile(a, (P,) + (1,) * (a.ndim - 1))) for a in rows)
    return (np.ascontiguousarray(w.reshape(P * C, w.shape[2], 64)), np.ascontiguousarray(dc.reshape(P * C, 5)),
            col, rows, (P, C))


def run_gpu(cf, ci, W, DC, col, cols, rows, n_steps: int, threads: int = 64, chunk: int | None = None) -> None:
    """The same rollout on an NVIDIA GPU (`envs.fused.compile.gpu`, one thread per member), in place on
    the host rows; chunk: steps per launch (default all)."""
    from numba import cuda
    from envs.fused import compile as fc
    kernel = fc.gpu()
    d = [cuda.to_device(a) for a in (cf, ci, W, DC, col, *cols, *rows)]
    blocks = (rows[0].shape[0] + threads - 1) // threads
    left = int(n_steps)
    while left > 0:
        k = left if chunk is None else min(chunk, left)
        kernel[blocks, threads](*d, k)
        left -= k
    cuda.synchronize()
    for a, da in zip(rows, d[13:]):
        da.copy_to_host(a)


def _run(ec, w, dc, scen, s0, n_steps, where: str = "cpu"):
    cf, ci = host.consts(ec)
    W, DC, col, rows, lead = _broadcast(w, dc, scen, s0)
    if where == "gpu":
        run_gpu(cf, ci, W, DC, col, _columns(scen), rows, n_steps)
    else:
        from envs.fused import compile as fc
        run = fc.cpu()
        with _CPU_LOCK:  # one kernel at a time: numba's default thread pool is not re-entrant, and the
            run(cf, ci, W, DC, col, *_columns(scen), *rows, int(n_steps))  # blocks of --devices call from threads
    return rows, lead


def evaluate(ec, w, dc, scen, s0, n_steps: int):
    """Measures (pop, n_sc) of every member on every column, as `envs.rollout.evaluate`.

    w (pop, n_sc, 64) or (pop, n_sc, n_seg, 64); dc (pop, n_sc, 5); scen a Scenario batch (n_sc,);
    s0 its start states (`envs.rollout.reset`); n_steps steps of ec.dt. The kernel runs where `target()`
    says."""
    rows, lead = _run(ec, w, dc, scen, s0, n_steps, target())
    like = jax.tree_util.tree_map(lambda x: x[0], s0.meas)
    return host.unpack_measures(rows[4], rows[5], like, lead)


def rollout_state(ec, w, dc, scen, s0, n_steps: int, target: str = "cpu"):
    """The final EnvState rows (pop * n_sc,) after n_steps, member-major as `evaluate`'s rows; target
    "cpu" (numba) or "gpu" (numba-cuda, or its simulator under NUMBA_ENABLE_CUDASIM=1)."""
    rows, lead = _run(ec, w, dc, scen, s0, n_steps, target)
    like = jax.tree_util.tree_map(lambda x: np.broadcast_to(x[:1], (lead[0] * lead[1],) + np.shape(x)[1:]), s0)
    return host.unpack_state(*rows, like)


def evaluate_in_jax(ec, w, dc, scen, s0, n_steps: int):
    """`evaluate` callable inside jit, vmap-free: the kernel as a `jax.pure_callback` with the Measures'
    shapes (pop, n_sc) (what `envs.rollout.evaluate` returns), so a jitted search generation takes it
    unchanged. Concrete arguments run the kernel directly."""
    P, C = np.shape(w)[:2]

    def host_call(w, dc, scen, s0):
        return jax.tree_util.tree_map(np.asarray, evaluate(ec, w, dc, scen, s0, n_steps))

    if not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves((w, dc, scen, s0))):
        return host_call(w, dc, scen, s0)
    shapes = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct((P,) + tuple(np.shape(x)), x.dtype), s0.meas)
    return jax.pure_callback(host_call, shapes, w, dc, scen, s0)
