"""One source, two targets: the device functions of `envs.fused.{body,solve,ctrl,meas,loop}` compiled with
numba for the CPU (`njit`, members over cores with `prange`) or for an NVIDIA GPU (`cuda.jit`, one
thread per member).

Each function is re-created over one shared namespace (the modules' constants and the compiled
functions), so a call inside the source resolves to the compiled function of the same target. Numba is
imported only here, on first use: the JAX backend never needs it.
"""
from __future__ import annotations

import functools
import os
import pathlib
import types

MODULES = ("envs.fused.body", "envs.fused.muscles", "envs.fused.solve", "envs.fused.ctrl", "envs.fused.meas",
           "envs.fused.loop")
# small device functions called inside the muscle loops: inlined by numba on the CPU (LLVM alone does not
# inline them, and a loop with a call in it stays scalar); NVVM inlines device functions by itself
INLINE_CPU = frozenset({"velocity", "exp_neg", "f_se", "log_pos"})
# LLVM may fuse a multiply and an add into one FMA (rounded once instead of twice), nothing else of fast
# math (no reassociation, NaN and inf kept): the CPU build's floating-point contract, as NVVM's default on
# the GPU; a shorter dependency chain in the latency-bound muscle loop (benchmarks/NOTES.md §6).
# NEUROMECH_FUSED_NO_FMA=1 builds without it: the rounding of numba's CUDA simulator (plain Python), which
# `benchmarks/fused_cudasim.py` compares bit for bit
FASTMATH_CPU = frozenset({"contract"})


def fastmath_cpu() -> set:
    return set() if os.environ.get("NEUROMECH_FUSED_NO_FMA") == "1" else set(FASTMATH_CPU)


def device_options(name: str) -> dict:
    """numba.njit's options for the CPU build of the device function `name` (`cpu`, and
    benchmarks/fused_profile.py's build). Without numba's reference counting (NRT, `_nrt=False`): the
    device functions allocate nothing and every array they see is owned by `run_cpu` or a caller, alive
    for the call; with it, each array passed on or sliced cost an atomic NRT_incref / NRT_decref call,
    about 50 a step (benchmarks/NOTES.md §6)."""
    return dict(error_model="numpy", fastmath=fastmath_cpu(), _nrt=False,
                inline="always" if name in INLINE_CPU else "never")


def namespace(decorate) -> dict:
    import importlib
    mods = [importlib.import_module(m) for m in MODULES]
    ns: dict = {}
    for m in mods:
        ns.update({k: v for k, v in vars(m).items() if not k.startswith("__")})
    funcs = {k: v for m in mods for k, v in vars(m).items()
             if isinstance(v, types.FunctionType) and v.__module__ == m.__name__}
    for name, f in funcs.items():
        g = types.FunctionType(f.__code__, ns, name, f.__defaults__, f.__closure__)
        g.__qualname__ = f.__qualname__
        g.__module__ = f.__module__
        ns[name] = decorate(g)
    return ns


def _source_hash() -> str:
    """A digest of the kernel as this process compiles it (every function's code object and every plain
    constant of the kernel's modules, as imported) and of numba's and Python's versions: the cache
    folder's name, so that a cached kernel is never one of other sources (numba itself re-checks only the
    file a function is in). Taken from the imported modules, not the files: a file edited after this
    process imported it cannot give its digest to the code compiled before."""
    import hashlib
    import importlib
    import sys
    import numba
    import numpy as np
    h = hashlib.sha256(f"{numba.__version__} {sys.version} {sorted(fastmath_cpu())}".encode())

    def code(c):  # bytecode, names and constants (marshal's bytes depend on reference counts)
        h.update(c.co_code + repr((c.co_names, c.co_varnames)).encode())
        for x in c.co_consts:
            code(x) if isinstance(x, types.CodeType) else h.update(repr(x).encode())
    for m in MODULES + ("envs.fused.layout", "envs.fused.compile"):
        mod = importlib.import_module(m)
        for k, v in sorted(vars(mod).items()):
            if k.startswith("__"):
                continue
            if isinstance(v, types.FunctionType) and v.__module__ == mod.__name__:
                h.update(k.encode())
                code(v.__code__)
            elif isinstance(v, (bool, int, float, str, tuple, np.generic)):  # np.float32 constants too
                h.update(f"{m}.{k}={v!r}".encode())
            elif isinstance(v, frozenset):
                h.update(f"{m}.{k}={sorted(map(repr, v))}".encode())
    return h.hexdigest()[:16]


def run_cpu(cf, ci, W, DC, COL, VT, SS, WS, WE, PF, PS, PE, TER, SF, SI, RA, RE, MF, MI, n_steps):
    """The CPU driver (compiled over the kernel's namespace by `cpu`): advances every member (row b of
    W, DC, SF, ... on scenario column COL[b]) n_steps steps, in place, the members spread over the cores."""
    S = VT.shape[1]
    for b in prange(SF.shape[0]):  # noqa: F821  (numba.prange, in the compiled namespace)
        wk = np.zeros(N_WK)  # noqa: F821
        wi = np.zeros(N_WI, np.int64)  # noqa: F821
        q = np.zeros(9)  # noqa: F821
        v = np.zeros(9)  # noqa: F821
        wf = np.zeros(N_WF, np.float32)  # noqa: F821
        c = COL[b]
        rollout_member(cf, ci, W[b], DC[b], VT[c], SS[c], WS[c], WE[c], PF[c], PS[c], PE[c], TER[c], S,  # noqa: F821
                       SF[b], SI[b], RA[b], RE[b], MF[b], MI[b], n_steps, q, v, wk, wi, wf)


@functools.lru_cache(maxsize=None)
def cpu():
    """`run_cpu` compiled for this CPU. Compiled once per source digest and kept on disk
    (<repo>/.numba_cache/<digest>, or NEUROMECH_NUMBA_CACHE): a fresh process loads it in about a second."""
    import numba
    import numpy as np

    cache = os.environ.get("NEUROMECH_NUMBA_CACHE") or str(pathlib.Path(__file__).resolve().parents[2] / ".numba_cache")
    numba.config.CACHE_DIR = str(pathlib.Path(cache) / _source_hash())
    fm = fastmath_cpu()
    jit = lambda f: numba.njit(f, cache=True, **device_options(f.__name__))  # noqa: E731
    ns = namespace(jit)
    ns.update(np=np, prange=numba.prange)
    f = types.FunctionType(run_cpu.__code__, ns, "run_cpu")
    f.__qualname__, f.__module__ = run_cpu.__qualname__, run_cpu.__module__
    run = numba.njit(f, parallel=True, cache=True, error_model="numpy", fastmath=fm)
    # compile (or load) now, under a file lock: processes starting together (pytest workers) compile once,
    # the others wait and load the cached kernel; a call with no members has every argument's type
    folder = pathlib.Path(numba.config.CACHE_DIR)
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "compile.lock", "w") as lock:
        try:
            import fcntl
            fcntl.flock(lock, fcntl.LOCK_EX)
        except ImportError:  # not POSIX: no lock, each process compiles
            pass
        f32, i32 = np.float32, np.int32
        from envs.fused import layout as L
        run(np.zeros(L.N_CF), np.zeros(L.N_CI, np.int64), np.zeros((0, 1, 64), f32), np.zeros((0, 5), f32),
            np.zeros(0, np.int64), *(np.zeros((1, 1), f32) for _ in range(7)), np.zeros((1, 2), f32),
            np.zeros((0, L.N_SF), f32), np.zeros((0, L.N_SI), i32), np.zeros((0, 1), f32), np.zeros((0, 1), f32),
            np.zeros((0, 1), f32), np.zeros((0, 1), i32), 0)
    return run


def kernel_gpu(cf, ci, W, DC, COL, VT, SS, WS, WE, PF, PS, PE, TER, SF, SI, RA, RE, MF, MI, n_steps):
    """The GPU kernel of the same rollout (compiled over the kernel's namespace by `gpu`): one thread per
    member, its scratch in local memory."""
    b = cuda.grid(1)  # noqa: F821  (numba.cuda, in the compiled namespace)
    if b >= SF.shape[0]:
        return
    wk = cuda.local.array(N_WK, np.float64)  # noqa: F821
    wi = cuda.local.array(N_WI, np.int64)  # noqa: F821
    q = cuda.local.array(9, np.float64)  # noqa: F821
    v = cuda.local.array(9, np.float64)  # noqa: F821
    wf = cuda.local.array(N_WF, np.float32)  # noqa: F821
    for i in range(N_WK):  # noqa: F821
        wk[i] = 0.0
    for i in range(N_WI):  # noqa: F821
        wi[i] = 0
    for i in range(N_WF):  # noqa: F821
        wf[i] = 0.0
    S = VT.shape[1]
    c = COL[b]
    rollout_member(cf, ci, W[b], DC[b], VT[c], SS[c], WS[c], WE[c], PF[c], PS[c], PE[c], TER[c], S,  # noqa: F821
                   SF[b], SI[b], RA[b], RE[b], MF[b], MI[b], n_steps, q, v, wk, wi, wf)


@functools.lru_cache(maxsize=None)
def gpu():
    """`kernel_gpu` compiled for the GPU: `gpu()[blocks, threads](same arguments as run_cpu)`."""
    import numpy as np
    if not hasattr(np, "row_stack"):  # numba-cuda's typing still names it; NumPy 2.4 removed it (an alias of vstack)
        np.row_stack = np.vstack
    from numba import cuda

    ns = namespace(lambda f: cuda.jit(device=True)(f))
    ns.update(np=np, cuda=cuda)
    f = types.FunctionType(kernel_gpu.__code__, ns, "kernel_gpu")
    f.__qualname__, f.__module__ = kernel_gpu.__qualname__, kernel_gpu.__module__
    return cuda.jit(f)
