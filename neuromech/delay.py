"""A fixed-length ring buffer that returns any signal exactly `d` steps late (facts §4).

The buffer has static shape (L, n): row `t mod L` holds the values written at step t. Writing at
step t and then reading with delay d returns the value written at step t - d, for 0 <= d < L.
Before anything was written at t - d (t < d) the read returns the buffer's initial fill, which
`init` sets to the first sample so that the controller starts from a consistent past.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def length_for(delay_steps: np.ndarray) -> int:
    """Smallest ring length that serves every delay in `delay_steps` (static, host-side)."""
    return int(np.max(delay_steps)) + 1


def init(x0: jnp.ndarray, length: int) -> jnp.ndarray:
    """(length, n) ring filled with the sample x0 (n,): the signal's past is taken as constant."""
    return jnp.broadcast_to(x0, (length,) + x0.shape).astype(x0.dtype)


def write(ring: jnp.ndarray, t: jnp.ndarray, x: jnp.ndarray) -> jnp.ndarray:
    """Store sample x (n,) of step t (int scalar) in ring (L, n)."""
    return ring.at[t % ring.shape[0]].set(x)


def read(ring: jnp.ndarray, t: jnp.ndarray, delay_steps: jnp.ndarray) -> jnp.ndarray:
    """(n,) values written at steps t - delay_steps[i], one per signal i (delay_steps < L)."""
    rows = (t - delay_steps) % ring.shape[0]
    return ring[rows, jnp.arange(ring.shape[1])]
