"""Geyer–Herr ground contact at heel and ball: nonlinear spring–damper normal force, stiction with an
anchored tangential spring, sliding friction, and an S-R latch between the two (facts §3).

Every point keeps its anchor (m) and its mode (stick/slide) in `ContactState`; arrays are (2, 2) =
(leg, [heel, ball]). The ground normal is vertical (see `terrain.py` for why that is adequate).
"""
from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from neuromech import terrain
from neuromech.body import Contact


@struct.dataclass
class ContactConsts:
    k_n: float = struct.field(pytree_node=False, default=Contact.k_n)
    v_n_max: float = struct.field(pytree_node=False, default=Contact.v_n_max)
    k_t: float = struct.field(pytree_node=False, default=Contact.k_t)
    v_t_max: float = struct.field(pytree_node=False, default=Contact.v_t_max)
    mu_slide: float = struct.field(pytree_node=False, default=Contact.mu_slide)
    mu_stick: float = struct.field(pytree_node=False, default=Contact.mu_stick)
    v_limit: float = struct.field(pytree_node=False, default=Contact.v_limit)

    @staticmethod
    def from_body(c: Contact) -> "ContactConsts":
        return ContactConsts(k_n=c.k_n, v_n_max=c.v_n_max, k_t=c.k_t, v_t_max=c.v_t_max,
                             mu_slide=c.mu_slide, mu_stick=c.mu_stick, v_limit=c.v_limit)


@struct.dataclass
class ContactState:
    anchor: jnp.ndarray  # (2, 2) m, x where the current stiction began
    stick: jnp.ndarray  # (2, 2) bool, True = stiction, False = sliding
    touching: jnp.ndarray  # (2, 2) bool, below the ground at the last step


def init_state(dtype=jnp.float32) -> ContactState:
    return ContactState(anchor=jnp.zeros((2, 2), dtype), stick=jnp.ones((2, 2), bool),
                        touching=jnp.zeros((2, 2), bool))


def normal_force(cc: ContactConsts, depth: jnp.ndarray, v_n: jnp.ndarray) -> jnp.ndarray:
    """F_n = k_n delta (1 - v_n/v_n_max), zero when not penetrating or separating faster than v_n_max."""
    return jnp.where(depth > 0.0, cc.k_n * depth * jnp.maximum(1.0 - v_n / cc.v_n_max, 0.0), 0.0)


def stiction_force(cc: ContactConsts, dx: jnp.ndarray, v_t: jnp.ndarray) -> jnp.ndarray:
    """F_t = -k_t dx (1 + sgn(dx) v_t / v_t_max): a spring to the anchor with displacement-scaled damping."""
    return -cc.k_t * dx * (1.0 + jnp.sign(dx) * v_t / cc.v_t_max)


def sliding_force(cc: ContactConsts, f_n: jnp.ndarray, v_t: jnp.ndarray) -> jnp.ndarray:
    """F_t = -mu_slide F_n sgn(v_t), zero below 0.9 v_limit (no chatter at rest)."""
    return jnp.where(jnp.abs(v_t) >= 0.9 * cc.v_limit, -cc.mu_slide * f_n * jnp.sign(v_t), 0.0)


def forces(cc: ContactConsts, cs: ContactState, p: jnp.ndarray, v: jnp.ndarray, heights: jnp.ndarray):
    """Ground forces on the 4 contact points and the next contact state.

    p, v: (2, 2, 2) m, m/s = (leg, point, [x, z]); heights: (N_KNOTS,) terrain.
    Returns F (2, 2, 2) N = (leg, point, [F_t, F_n]), the damping coefficients
    B = -dF/dv (2, 2, 2) N s/m of the same layout (the skeleton step takes them implicitly) and
    the ContactState.
    """
    x, z = p[..., 0], p[..., 1]
    vx, vz = v[..., 0], v[..., 1]
    depth = terrain.height(heights, x) - z
    touching = depth > 0.0
    f_n = normal_force(cc, depth, vz)

    landed = touching & ~cs.touching  # a new contact sticks where it lands
    anchor = jnp.where(landed, x, cs.anchor)
    stick = cs.stick | landed
    # slide -> stick when slow enough: a new anchor is latched at the current point
    regain = ~stick & (jnp.abs(vx) < cc.v_limit)
    anchor = jnp.where(regain, x, anchor)
    stick = stick | regain
    f_stick = stiction_force(cc, x - anchor, vx)
    # stick -> slide when stiction would need more than mu_stick F_n
    slip = stick & (jnp.abs(f_stick) > cc.mu_stick * f_n)
    stick = stick & ~slip
    f_t = jnp.where(stick, f_stick, sliding_force(cc, f_n, vx))
    f_t = jnp.where(touching, f_t, 0.0)
    b_n = jnp.where(f_n > 0.0, cc.k_n * depth / cc.v_n_max, 0.0)
    b_t = jnp.where(touching & stick, cc.k_t * jnp.abs(x - anchor) / cc.v_t_max, 0.0)
    new = ContactState(anchor=anchor, stick=jnp.where(touching, stick, True), touching=touching)
    return jnp.stack([f_t, f_n], axis=-1), jnp.stack([b_t, b_n], axis=-1), new
