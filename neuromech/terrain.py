"""Ground height as a function of x: flat, or a 10 m section of +-2 cm roughness (paper §II-C, Fig. 2).

The terrain is a fixed grid of knots (`KNOTS_X`) with heights, linearly interpolated, so every
scenario's terrain is an array of one static shape and can be vmapped. CHOICE (facts gap): the
paper gives only "10 m of maximum height disturbances of +-2 cm"; we draw knot heights uniformly
in [-2, 2] cm every 0.25 m (about one foot length, so heel and ball see different heights) and
keep the ground flat (h = 0) before and after the section. The contact normal is vertical: slopes
are at most 0.04 m / 0.25 m = 9 deg.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

SPACING = 0.25  # m between knots
X_MAX = 100.0  # m; the grid covers [0, X_MAX], the ground is flat beyond it
KNOTS_X = np.arange(0.0, X_MAX + SPACING / 2, SPACING)
N_KNOTS = KNOTS_X.size
ROUGH_LEN = 10.0  # m
ROUGH_AMP = 0.02  # m


def flat() -> np.ndarray:
    """(N_KNOTS,) m: flat ground at height 0."""
    return np.zeros(N_KNOTS)


def rough(seed: int, x_start: float = 10.0, length: float = ROUGH_LEN, amp: float = ROUGH_AMP) -> np.ndarray:
    """(N_KNOTS,) m: flat ground with a `length` m section of uniform +-`amp` heights from `seed`."""
    if not (0.0 <= x_start and x_start + length <= X_MAX):
        raise ValueError(f"rough section [{x_start}, {x_start + length}] m must lie in [0, {X_MAX}] m")
    rng = np.random.default_rng(seed)
    h = np.zeros(N_KNOTS)
    inside = (KNOTS_X > x_start) & (KNOTS_X < x_start + length)
    h[inside] = rng.uniform(-amp, amp, size=int(inside.sum()))
    return h


def height(heights: jnp.ndarray, x: jnp.ndarray) -> jnp.ndarray:
    """Ground height (m) at x (m), any shape; `heights` is (N_KNOTS,)."""
    # uniform grid: index arithmetic instead of a search (cheaper inside the scanned step)
    u = jnp.clip(x / SPACING, 0.0, N_KNOTS - 1.0)
    i = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, N_KNOTS - 2)
    frac = u - i
    return heights[i] * (1.0 - frac) + heights[i + 1] * frac
