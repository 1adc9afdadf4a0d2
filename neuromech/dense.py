"""The small dense solves of one implicit step (9 x 9), by platform.

On a GPU, `jnp.linalg.solve` is a batched LU kernel plus a `while` loop that turns the pivots into
a permutation (one trip per row, each a launch), four times per step. Gauss-Jordan elimination
unrolled at trace time is n fused rank-1 updates and no loop, so there it is the solve. On XLA:CPU
the same elementwise code measured slower than LAPACK (1.6 against 1.0 us per 9 x 9 member at batch
64, benchmarks/NOTES.md), so the CPU keeps LAPACK. `jax.lax.platform_dependent` picks the branch when
the step is lowered; the two agree to float32 rounding (tests/test_dense.py).

`gauss_jordan` does not pivot. The implicit step's matrices are M + dt J^T B J (SPD: M SPD, B >= 0
diagonal) plus, for each sliding point, dt b mu J_t^T J_n, which is small against M unless a point
slides hard under a large normal damping (a Painlevé-like jam, where the system is near singular
for any method). For matrices whose symmetric part is positive definite, elimination without row
exchanges meets no zero pivot and its growth is bounded (Golub & Van Loan, Sec. 4.4); the CPU
branch pivots anyway.

Every dot of the step is float32 at full precision (`HIGHEST`, `matmul`). At JAX's default precision
a GPU computes float32 dots in TF32 (inputs rounded to a 10-bit mantissa): a different plant from the
CPU's: the K policy found on an H100 ran its 2.4 m/s start at 2.42-2.43 m/s there and runs it at
2.31-2.32 m/s in float32 (docs/model.md, "Dot precision").
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

HIGHEST = jax.lax.Precision.HIGHEST


def matmul(a: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """a @ b in full float32 on every platform."""
    return jnp.matmul(a, b, precision=HIGHEST)


def solve(a: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """x with a @ x = b, a (n, n) as the module says, b (n,) or (n, k): LAPACK on the CPU, else `gauss_jordan`."""
    return jax.lax.platform_dependent(a, b, cpu=jnp.linalg.solve, default=gauss_jordan)


def solve_spd(a: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """x with a @ x = b for a (n, n) SPD: a Cholesky solve on the CPU, else `gauss_jordan`."""
    cho = lambda a, b: jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(a), b)
    return jax.lax.platform_dependent(a, b, cpu=cho, default=gauss_jordan)


def gauss_jordan(a: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """x with a @ x = b for a (n, n) with nonzero leading minors (see the module), b (n,) or (n, k)."""
    n = a.shape[-1]
    vec = b.ndim == a.ndim - 1
    ab = jnp.concatenate([a, b[..., None] if vec else b], axis=-1)  # (n, n + k)
    rows = jnp.arange(n)
    for k in range(n):  # unrolled: n is 9
        piv = ab[..., k, :] / ab[..., k, k, None]  # (n + k,)
        col = jnp.where(rows == k, 0.0, ab[..., :, k])  # (n,) what to remove from every other row
        ab = ab - col[..., :, None] * piv[..., None, :]
        ab = jnp.where((rows == k)[:, None], piv[..., None, :], ab)
    x = ab[..., n:]
    return x[..., 0] if vec else x
