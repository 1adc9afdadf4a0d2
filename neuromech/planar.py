"""Planar rigid-body dynamics of the 7-segment skeleton, from its Lagrangian.

An alternative to MJX for the mass matrix and bias forces of `skeleton.advance` (selected with
`skeleton_backend="planar"`). The skeleton is a planar tree with 9 generalised coordinates whose
segment CoMs and pitch angles are explicit functions of q (`com_and_angle`), so

    T(q, q̇) = ½ q̇ᵀ M(q) q̇,  M = Σ_b m_b J_bᵀ J_b + I_b e_bᵀ e_b,   V(q) = Σ_b m_b g z_b(q),
    M q̈ = τ − [Ṁ q̇ − ∂T/∂q + ∂V/∂q] = τ − Σ_b m_b J_bᵀ (J̇_b q̇ + g ẑ)   (Euler–Lagrange),

with J_b = ∂p_b/∂q from forward-mode autodiff and e_b the constant pitch selector of body b. It is
the same model as the MJCF (same bodies, masses, inertias, CoMs), so M and the bias equal MJX's
(`tests/test_planar.py`: 1e-10 in float64, and C MuJoCo's `mj_step` over 1000 steps). Why it
exists: MJX walks the kinematic tree level by level in 3-D (quaternions, spatial inertias), about
200 XLA ops per step on a CPU; this is a few dozen fused elementwise ops on (9,) vectors, which is
what a launch-bound GPU step at small batch pays for (benchmarks/NOTES.md).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from neuromech.body import G, Segments
from neuromech.dense import HIGHEST

# pitch selector e_b (7, 9): body pitch = e_b · q (trunk, thigh_r, shank_r, foot_r, thigh_l, shank_l, foot_l)
_E = np.zeros((7, 9))
_E[:, 2] = 1.0
for _leg in range(2):
    for _k in range(3):  # thigh: pitch + hip; shank: + knee; foot: + ankle
        _E[1 + 3 * _leg + _k, 3 + 3 * _leg:4 + 3 * _leg + _k] = 1.0


def _rot(a, v):
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.stack([c * v[0] + s * v[1], -s * v[0] + c * v[1]])


def com_positions(seg: Segments, q: jnp.ndarray) -> jnp.ndarray:
    """(7, 2) m: x, z of the CoM of trunk, thigh_r, shank_r, foot_r, thigh_l, shank_l, foot_l."""
    f = q.dtype
    hip = q[0:2]
    out = [hip + _rot(q[2], jnp.array([0.0, seg.hat_com], f))]
    for k in range(2):
        a1 = q[2] + q[3 + 3 * k]
        a2 = a1 + q[4 + 3 * k]
        a3 = a2 + q[5 + 3 * k]
        knee = hip + _rot(a1, jnp.array([0.0, -seg.l_thigh], f))
        ankle = knee + _rot(a2, jnp.array([0.0, -seg.l_shank], f))
        out += [hip + _rot(a1, jnp.array([0.0, -(seg.l_thigh - seg.thigh_com_from_distal)], f)),
                knee + _rot(a2, jnp.array([0.0, -(seg.l_shank - seg.shank_com_from_distal)], f)),
                ankle + _rot(a3, jnp.array([seg.foot_com_x, seg.foot_com_z], f))]
    return jnp.stack(out)


def _masses(seg: Segments):
    m = np.array([seg.m_hat] + [seg.m_thigh, seg.m_shank, seg.m_foot] * 2)
    i = np.array([seg.i_hat] + [seg.i_thigh, seg.i_shank, seg.i_foot] * 2)
    return m, i


def mass_and_bias(seg: Segments, q: jnp.ndarray, qd: jnp.ndarray, gravity: float = G):
    """M (9, 9) and the bias c (9,) at (q, q̇).

    M = sum_b m_b J_b^T J_b + I_b e_b^T e_b, and, because every body's pitch is linear in q (no
    rotational velocity-product term in the plane), c = sum_b m_b J_b^T (J̇_b q̇ + g z): the
    Euler–Lagrange bias Ṁ q̇ − ∂T/∂q + ∂V/∂q written with the CoM accelerations (J̇ q̇ from a
    second directional derivative of the CoM positions along q̇).
    """
    m, i = _masses(seg)
    m = jnp.asarray(m, q.dtype)
    f = lambda x: com_positions(seg, x)
    jac = jax.jacfwd(f)(q)  # (7, 2, 9)
    acc_c = jax.jvp(lambda x: jax.jvp(f, (x,), (qd,))[1], (q,), (qd,))[1]  # (7, 2) J̇ q̇
    e = jnp.asarray(_E, q.dtype)
    mass = (jnp.einsum("b,bki,bkj->ij", m, jac, jac, precision=HIGHEST)
            + jnp.einsum("b,bi,bj->ij", jnp.asarray(i, q.dtype), e, e, precision=HIGHEST))
    acc = acc_c + jnp.asarray([0.0, gravity], q.dtype)
    return mass, jnp.einsum("b,bki,bk->i", m, jac, acc, precision=HIGHEST)


def mass_matrix(seg: Segments, q: jnp.ndarray) -> jnp.ndarray:
    """(9, 9) M(q) (see `mass_and_bias`)."""
    return mass_and_bias(seg, q, jnp.zeros_like(q))[0]


def bias(seg: Segments, q: jnp.ndarray, qd: jnp.ndarray, gravity: float = G) -> jnp.ndarray:
    """(9,) c(q, q̇) (see `mass_and_bias`)."""
    return mass_and_bias(seg, q, qd, gravity)[1]
