"""Geyer–Herr Hill-type muscle–tendon units: geometry, activation, CE dynamics, joint torques.

One state per muscle: the contractile-element length l_ce (m), plus the activation A. All arrays
are (2, 9) = (leg, muscle); joint angles are (2, 3) = (leg, [phi_h, phi_k, phi_a]) inner angles.
Equations: facts §2.3 (geometry), §2.4 (dynamics), §2.5 (activation).

Integration (the CE equation is stiff: with a short tendon at high force the time constant of
l_ce falls to ~0.3 ms, below the 0.5 ms step): l_ce is advanced with a linearly implicit
(Rosenbrock–Euler) step, l' = l + dt v(l) / (1 - dt dv/dl), with the diagonal Jacobian dv/dl from
one forward-mode derivative. It is exact for the linearised dynamics and stable for any dt where
dv/dl < 0 (always, near equilibrium); `tests/test_muscles.py` shows explicit Euler diverging where
this step converges.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from neuromech.body import Body, DEG

CE_VELOCITIES = ("end_state", "implicit_step")  # what `advance` reports as the CE velocity (its docstring)
F_GUARD = 1e-6  # smallest denominator A f_L + f_PE; A >= 0.01 keeps it >= ~5e-4 in the working range


@struct.dataclass
class MtuConsts:
    """Per-muscle constants tiled to (2, 9) (geometry (2, 9, 3)); built once on the host."""

    f_max: jnp.ndarray  # N
    l_opt: jnp.ndarray  # m
    v_max: jnp.ndarray  # l_opt/s
    l_slack: jnp.ndarray  # m
    a: jnp.ndarray  # (2,9,3) +1/-1/0 action on the inner angle
    r_max: jnp.ndarray  # (2,9,3) m
    s: jnp.ndarray  # (2,9,3) 1/rad, 0 = constant arm
    phi_max: jnp.ndarray  # (2,9,3) rad
    phi_ref: jnp.ndarray  # (2,9,3) rad
    rho: jnp.ndarray  # (2,9,3)
    w: float = struct.field(pytree_node=False, default=0.56)
    c: float = struct.field(pytree_node=False, default=0.05)
    N: float = struct.field(pytree_node=False, default=1.5)
    K: float = struct.field(pytree_node=False, default=5.0)
    eps_ref: float = struct.field(pytree_node=False, default=0.04)
    tau_act: float = struct.field(pytree_node=False, default=0.01)
    a_min: float = struct.field(pytree_node=False, default=0.01)

    @staticmethod
    def from_body(body: Body, dtype=jnp.float32) -> "MtuConsts":
        t, m = body.mtu, body.mus

        def leg2(x):
            return jnp.asarray(np.broadcast_to(x, (2,) + np.shape(x)), dtype)

        return MtuConsts(
            f_max=leg2(t.f_max), l_opt=leg2(t.l_opt), v_max=leg2(t.v_max), l_slack=leg2(t.l_slack),
            a=leg2(t.a), r_max=leg2(t.r_max), s=leg2(t.s), phi_max=leg2(t.phi_max_deg * DEG),
            phi_ref=leg2(t.phi_ref_deg * DEG), rho=leg2(t.rho),
            w=m.w, c=m.c, N=m.N, K=m.K, eps_ref=m.eps_ref, tau_act=m.tau_act, a_min=m.a_min)


@struct.dataclass
class MuscleState:
    l_ce: jnp.ndarray  # (2, 9) m
    act: jnp.ndarray  # (2, 9) 1, activation A


@struct.dataclass
class MuscleOut:
    """Muscle quantities after a step, (2, 9) each (the sensor and energy inputs)."""

    f_mtu: jnp.ndarray  # N, tendon force
    f_ce: jnp.ndarray  # N, A f_L f_V F_max
    l_ce_norm: jnp.ndarray  # l_ce / l_opt
    v_ce_norm: jnp.ndarray  # l_opt/s, + lengthening
    v_ce: jnp.ndarray  # m/s
    f_l: jnp.ndarray  # force-length factor


# ---------------------------------------------------------------- geometry (facts §2.3)

def _arm_and_dl(mc: MtuConsts, phi: jnp.ndarray):
    """Moment arms r (2,9,3) m and per-joint length changes dl (2,9,3) m at inner angles phi (2,3)."""
    p = phi[:, None, :]
    var = mc.s != 0.0
    s = jnp.where(var, mc.s, 1.0)
    r_var = mc.r_max * jnp.cos(s * (p - mc.phi_max))
    r = jnp.where(var, r_var, mc.r_max)
    integral_var = (mc.r_max / s) * (jnp.sin(s * (p - mc.phi_max)) - jnp.sin(s * (mc.phi_ref - mc.phi_max)))
    integral = jnp.where(var, integral_var, mc.r_max * (p - mc.phi_ref))  # int_{phi_ref}^{phi} r dphi
    dl = -mc.a * mc.rho * integral  # facts §2.3 sign rule: lengthens when moved against its action
    return r, dl


def mtu_length(mc: MtuConsts, phi: jnp.ndarray) -> jnp.ndarray:
    """(2, 9) m: l_MTU = l_opt + l_slack + sum over spanned joints of dl (facts §2.3)."""
    _, dl = _arm_and_dl(mc, phi)
    return mc.l_opt + mc.l_slack + jnp.sum(dl, axis=-1)


def joint_torques(mc: MtuConsts, phi: jnp.ndarray, f_mtu: jnp.ndarray) -> jnp.ndarray:
    """(2, 3) N m on the inner angles [phi_h, phi_k, phi_a]: sum_m a r(phi) F_MTU (facts §2.3)."""
    r, _ = _arm_and_dl(mc, phi)
    return jnp.sum(mc.a * r * f_mtu[..., None], axis=1)


# ---------------------------------------------------------------- force elements (facts §2.4)

def _sq_pos(x):
    return jnp.square(jnp.maximum(x, 0.0))


def f_se(mc: MtuConsts, l_se: jnp.ndarray) -> jnp.ndarray:
    return _sq_pos((l_se / mc.l_slack - 1.0) / mc.eps_ref)  # series elastic (tendon)


def f_pe(mc: MtuConsts, l_ce_n: jnp.ndarray) -> jnp.ndarray:
    return _sq_pos((l_ce_n - 1.0) / mc.w)  # parallel elastic


def f_be(mc: MtuConsts, l_ce_n: jnp.ndarray) -> jnp.ndarray:
    return _sq_pos(((1.0 - mc.w) - l_ce_n) / (mc.w / 2.0))  # buffer elastic, below (1 - w) l_opt


def f_l(mc: MtuConsts, l_ce_n: jnp.ndarray) -> jnp.ndarray:
    return jnp.exp(np.log(mc.c) * jnp.abs((l_ce_n - 1.0) / mc.w) ** 3)  # force-length


def inverse_fv(mc: MtuConsts, fv: jnp.ndarray) -> jnp.ndarray:
    """Normalised CE velocity v/(v_max l_opt) (+ lengthening) from the force-velocity factor (facts §2.4)."""
    conc = (fv - 1.0) / (1.0 + mc.K * fv)
    ecc = (fv - 1.0) / ((mc.N - 1.0) + 7.56 * mc.K * (mc.N - fv))
    over = 1.0 + 0.01 * (fv - mc.N)
    return jnp.where(fv <= 1.0, conc, jnp.where(fv <= mc.N, ecc, over))


def _velocity(mc: MtuConsts, l_ce: jnp.ndarray, l_mtu: jnp.ndarray, act: jnp.ndarray):
    """CE velocity (m/s) and the force factors, from the force balance with velocity-scaled PE:
    F_SE + F_BE = (A f_L + f_PE) f_V F_max (facts §2.4)."""
    l_n = l_ce / mc.l_opt
    fse = f_se(mc, l_mtu - l_ce)
    fl = f_l(mc, l_n)
    den = jnp.maximum(act * fl + f_pe(mc, l_n), F_GUARD)
    fv = (fse + f_be(mc, l_n)) / den
    v = inverse_fv(mc, fv) * mc.v_max * mc.l_opt
    return v, fse, fl, fv


# ---------------------------------------------------------------- dynamics

def activate(mc: MtuConsts, act: jnp.ndarray, stim: jnp.ndarray, dt: float) -> jnp.ndarray:
    """First-order excitation-contraction lag dA/dt = (S - A)/tau, integrated exactly over dt (facts §2.5)."""
    return act + (stim - act) * (1.0 - np.exp(-dt / mc.tau_act))


def advance(mc: MtuConsts, ms: MuscleState, stim: jnp.ndarray, l_mtu: jnp.ndarray, dt: float,
            ce_velocity: str = "end_state"):
    """One step: activation, then l_ce by linearly implicit Euler at the new MTU length.

    stim (2,9) in [0.01, 1]; l_mtu (2,9) m at the end of the step. Returns (MuscleState, MuscleOut)
    with forces at the new state. ce_velocity: the velocity reported (the sensors', the metabolic model's):
    "end_state", the force-velocity law at the new state (the plant of every result so far); "implicit_step",
    the step's own velocity (l_ce' - l_ce)/dt after one Newton correction of the implicit equation
    l_ce' = l_ce + dt v(l_ce'). At low activation the CE is stiff and the first differs from the converged
    velocity by O(1) at 8 substeps while the forces converge (docs/model.md, the sensed CE velocity).
    """
    act = activate(mc, ms.act, stim, dt)

    def vel(l):
        return _velocity(mc, l, l_mtu, act)[0]

    v0, dvdl = jax.jvp(vel, (ms.l_ce,), (jnp.ones_like(ms.l_ce),))
    l_ce = ms.l_ce + dt * v0 / (1.0 - dt * jnp.minimum(dvdl, 0.0))
    if ce_velocity == "implicit_step":
        v1, dv1 = jax.jvp(vel, (l_ce,), (jnp.ones_like(l_ce),))
        l_ce = l_ce - (l_ce - ms.l_ce - dt * v1) / (1.0 - dt * jnp.minimum(dv1, 0.0))
    elif ce_velocity not in CE_VELOCITIES:
        raise ValueError(f"ce_velocity {ce_velocity!r} is not one of {CE_VELOCITIES}")
    l_ce = jnp.maximum(l_ce, 0.05 * mc.l_opt)  # floor against collapse under extreme states
    v, fse, fl, fv = _velocity(mc, l_ce, l_mtu, act)
    if ce_velocity == "implicit_step":
        v = (l_ce - ms.l_ce) / dt
    out = MuscleOut(f_mtu=fse * mc.f_max, f_ce=act * fl * fv * mc.f_max, l_ce_norm=l_ce / mc.l_opt,
                    v_ce_norm=v / mc.l_opt, v_ce=v, f_l=fl)
    return MuscleState(l_ce=l_ce, act=act), out


def advance_explicit(mc: MtuConsts, ms: MuscleState, stim: jnp.ndarray, l_mtu: jnp.ndarray, dt: float):
    """Explicit-Euler counterpart of `advance`, kept only to show the stiffness in tests."""
    act = activate(mc, ms.act, stim, dt)
    v, _, _, _ = _velocity(mc, ms.l_ce, l_mtu, act)
    return MuscleState(l_ce=ms.l_ce + dt * v, act=act)


def observe(mc: MtuConsts, ms: MuscleState, l_mtu: jnp.ndarray) -> MuscleOut:
    """Muscle quantities of a state without advancing it (for the initial sensor sample)."""
    v, fse, fl, fv = _velocity(mc, ms.l_ce, l_mtu, ms.act)
    return MuscleOut(f_mtu=fse * mc.f_max, f_ce=ms.act * fl * fv * mc.f_max, l_ce_norm=ms.l_ce / mc.l_opt,
                     v_ce_norm=v / mc.l_opt, v_ce=v, f_l=fl)


def equilibrium_l_ce(mc: MtuConsts, l_mtu: jnp.ndarray, act: jnp.ndarray, iters: int = 60) -> jnp.ndarray:
    """(2,9) m: the l_ce at which the MTU is in static equilibrium (f_V = 1), by bisection.

    Residual g(l) = F_SE + F_BE - (A f_L + f_PE) F_max is > 0 for a very short CE (buffer or
    tendon stretched) and < 0 at l = max(l_mtu - l_slack, l_opt) (tendon slack, CE at or beyond
    the buffer onset), so the root is bracketed there; an MTU shorter than l_slack + the buffer
    onset finds its slack-tendon equilibrium F_BE = A f_L.
    """
    def g(l):
        l_n = l / mc.l_opt
        return f_se(mc, l_mtu - l) + f_be(mc, l_n) - act * f_l(mc, l_n) - f_pe(mc, l_n)

    lo = jnp.full_like(l_mtu, 1e-3) * mc.l_opt
    hi = jnp.maximum(l_mtu - mc.l_slack, mc.l_opt)

    def body(_, lh):
        lo, hi = lh
        mid = 0.5 * (lo + hi)
        pos = g(mid) > 0.0
        return jnp.where(pos, mid, lo), jnp.where(pos, hi, mid)

    lo, hi = jax.lax.fori_loop(0, iters, body, (lo, hi))
    return 0.5 * (lo + hi)
