"""The skeleton's implicit step with one-sided force laws: ground contact and joint stops that push, never pull.

Every passive force of the model is a row: a scalar force f_i along a velocity u_i = J_i v of the
skeleton (a contact point's vertical or horizontal velocity, a joint's inner-angle rate). Each law is
affine in the end-of-step velocity, f_i = a_i - b_i u_i (the Geyer-Herr spring-dampers with position
and anchor taken at the start of the step), but only inside its admissible set:
  - normal rows (ground normal, joint stops): f_i >= 0 (a stop that is let go does not hold on);
  - tangential rows: |f_t| <= mu f_n of their point. A sticking point has the anchored spring-damper
    (mu = mu_stick); a sliding one has Coulomb friction against its END-of-step slip velocity,
    written as a stiff damper held at the cap (a_t = 0, b_t = B_SLIDE, mu = mu_slide): the force is
    -mu_slide sgn(u') f_n while the point slides on and whatever holds it (< mu_slide f_n) once it
    would stop, so friction never reverses a slip within a step (taking the start-of-step slip
    direction instead makes a slowing point overshoot through zero and chatter at dt period).
The step is semi-implicit Euler, (M (v' - v) = dt (r + J^T f(J v')), q' = q + dt v'), where r
holds every other generalised force minus the bias. Because the damping of these laws grows with
penetration (k/v_max ~ 2.6e6 N s/m per m), f must be taken at v', and because it is one-sided the
step is a small complementarity problem, not a linear solve: taking the linearisation everywhere
(as `skeleton.integrate` does) lets a point that separates faster than v_max pull the body down.

Method (docs/model.md): an active-set iteration fixes each row's mode (normal on/off; tangential
free or held at +-mu f_n), solves the linear system of that mode set, and re-reads the modes from
the law at the resulting u' = J v'. A mode set makes f affine in v', so its system is written in
generalised coordinates, (M + dt J^T (I + h) B J) v' = M v + dt (r + J^T (I + h) c), NQ x NQ (9)
whatever the number of rows m (14); the contact-space form (I + dt B W) f = ..., W = J M^-1 J^T,
is the same system and cost 17 % more per env step on the CPU (benchmarks/NOTES.md). After N_ITER
rounds the forces are projected onto the admissible set (a no-op once the modes have settled) and
the velocity is advanced with exactly those forces, so what is applied is what the caller records.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from neuromech import dense
from neuromech.dense import matmul as _mm

N_ITER = 4  # active-set rounds; a running gait settles in <= 3 (tests/test_contact.py counts them)


@struct.dataclass
class Rows:
    """The force rows of one step. n_u one-sided rows (the first n_c are contact normals), n_c
    tangential rows (row i belongs to normal row i). u = jac @ v; the law is f = a - b u."""

    jac_n: jnp.ndarray  # (n_u, NQ)
    a_n: jnp.ndarray  # (n_u,) N or N m, >= 0; 0 = row not engaged
    b_n: jnp.ndarray  # (n_u,) N s/m or N m s/rad, >= 0
    jac_t: jnp.ndarray  # (n_c, NQ)
    a_t: jnp.ndarray  # (n_c,) N
    b_t: jnp.ndarray  # (n_c,) N s/m
    mu: jnp.ndarray  # (n_c,) friction cap |f_t| <= mu f_n


@struct.dataclass
class Solution:
    qvel: jnp.ndarray  # (NQ,) velocity at the end of the step
    f_n: jnp.ndarray  # (n_u,) applied one-sided forces, >= 0
    f_t: jnp.ndarray  # (n_c,) applied tangential forces, |f_t| <= mu f_n
    settled: jnp.ndarray  # () bool, the modes of the last round reproduced themselves


def _modes(rows: Rows, u_n, u_t):
    """Modes read from the law at end-of-step velocities: (normal on, tangential cap in {-1, 0, 1})."""
    l_n = rows.a_n - rows.b_n * u_n
    on = (rows.a_n > 0.0) & (l_n > 0.0)
    n_c = rows.a_t.shape[0]
    fn_c = jnp.where(on[:n_c], l_n[:n_c], 0.0)
    l_t = rows.a_t - rows.b_t * u_t
    cap = jnp.where(jnp.abs(l_t) > rows.mu * fn_c, jnp.sign(l_t), 0.0)
    return on, cap


def _mode_law(rows: Rows, on, cap):
    """The forces of one mode set as an affine map of u = J v': f = (I + h)(c + g u).

    c, g (m,): each active row's own law (off rows and held tangential rows 0); couple (n_c,): a held
    tangential row takes couple * (its normal's force). h (the coupling) is nilpotent (it maps normal
    forces onto tangential rows only), so (I - h)^-1 = I + h."""
    free_t = cap == 0.0
    c = jnp.concatenate([jnp.where(on, rows.a_n, 0.0), jnp.where(free_t, rows.a_t, 0.0)])
    g = -jnp.concatenate([jnp.where(on, rows.b_n, 0.0), jnp.where(free_t, rows.b_t, 0.0)])
    return c, g, cap * rows.mu


def _couple(n_u: int, x: jnp.ndarray, couple: jnp.ndarray) -> jnp.ndarray:
    """(I + h) x for x (m, ...): adds couple[i] x[i] (normal row i) to tangential row n_u + i."""
    n_c = couple.shape[0]
    extra = couple.reshape((n_c,) + (1,) * (x.ndim - 1)) * x[:n_c]
    return x + jnp.concatenate([jnp.zeros((n_u,) + x.shape[1:], x.dtype), extra])


def _solve_modes(rows: Rows, jac, mass, p_free, dt, on, cap):
    """End-of-step velocity (NQ,) and forces (m,) of one mode set, in generalised coordinates:
    M v' = p_free + dt J^T f with f = (I + h)(c + g J v'), i.e.
    (M - dt J^T (I + h) diag(g) J) v' = p_free + dt J^T (I + h) c, one NQ x NQ solve (NQ = 9 < m = 14)."""
    n_u = rows.a_n.shape[0]
    c, g, couple = _mode_law(rows, on, cap)
    gj = _couple(n_u, g[:, None] * jac, couple)  # (m, NQ) = (I + h) diag(g) J
    hc = _couple(n_u, c, couple)  # (m,) = (I + h) c
    v = dense.solve(mass - dt * _mm(jac.T, gj), p_free + dt * _mm(jac.T, hc))
    return v, hc + _mm(gj, v)


def step(mass: jnp.ndarray, r: jnp.ndarray, qvel: jnp.ndarray, rows: Rows, dt: float,
         n_iter: int = N_ITER) -> Solution:
    """One implicit step: mass (NQ, NQ), r (NQ,) generalised forces minus bias without the rows.

    The active set starts cold, every engaged normal row on and every tangential row free: starting
    the caps from the last step's forces settled worse (benchmarks/NOTES.md)."""
    n_u = rows.a_n.shape[0]
    jac = jnp.concatenate([rows.jac_n, rows.jac_t])  # (m, NQ)
    p_free = _mm(mass, qvel) + dt * r  # momentum the step reaches without the rows

    # a Python loop, unrolled at trace time: n_iter is small and a while loop costs a launch per round on GPU
    on, cap = rows.a_n > 0.0, jnp.zeros_like(rows.a_t)
    for _ in range(n_iter):
        v, f = _solve_modes(rows, jac, mass, p_free, dt, on, cap)
        u = _mm(jac, v)
        on_next, cap_next = _modes(rows, u[:n_u], u[n_u:])
        settled = jnp.all(on_next == on) & jnp.all(cap_next == cap)
        on, cap = on_next, cap_next
    f_n = jnp.maximum(f[:n_u], 0.0)
    n_c = rows.a_t.shape[0]
    lim = rows.mu * f_n[:n_c]
    f_t = jnp.clip(f[n_u:], -lim, lim)
    f_all = jnp.concatenate([f_n, f_t])
    # the velocity of exactly the projected forces (a no-op on v once the modes have settled)
    v_out = dense.solve_spd(mass, p_free + dt * _mm(jac.T, f_all))
    return Solution(qvel=v_out, f_n=f_n, f_t=f_t, settled=settled)

