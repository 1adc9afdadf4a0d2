"""The body's open-loop step: kinematics, ground contact, joint limits, muscles, MJX skeleton.

`sense` evaluates everything that depends only on the current state (the sensor sample is taken
here, before anything moves); `actuate` advances muscles and skeleton one dt under given (already
efferent-delayed) stimulations and extra joint torques. `envs.step` wraps them with the controller
and the measures; tests use them alone for passive drops and for the comparison with C MuJoCo.
"""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
from flax import struct
from mujoco import mjx

from neuromech import contact, limits, muscles, planar, skeleton
from neuromech.body import Body, DEFAULT, Segments


BACKENDS = ("mjx", "planar")  # MJX, or the planar Lagrangian of `neuromech.planar` (same model)


@struct.dataclass
class PhysConsts:
    model: mjx.Model
    data0: mjx.Data  # template; only qpos, qvel and qfrc_applied change per step
    mtu: muscles.MtuConsts
    contact: contact.ContactConsts
    limits: limits.LimitConsts
    seg: Segments = struct.field(pytree_node=False)
    dt: float = struct.field(pytree_node=False)
    weight: float = struct.field(pytree_node=False)  # N, body weight
    backend: str = struct.field(pytree_node=False, default="mjx")  # skeleton dynamics: "mjx" | "planar"

    @staticmethod
    def build(body: Body = DEFAULT, dt: float = 5e-4, dtype=jnp.float32, backend: str = "mjx") -> "PhysConsts":
        if not 0.0 < dt <= 1e-3:
            raise ValueError(f"dt = {dt} s is outside (0, 1e-3] s: the contact and muscle laws need dt <= 1 ms")
        if backend not in BACKENDS:
            raise ValueError(f"skeleton backend {backend!r} is not one of {BACKENDS}")
        m = skeleton.mjx_model(body, dt)
        return PhysConsts(model=m, data0=mjx.make_data(m), mtu=muscles.MtuConsts.from_body(body, dtype),
                          contact=contact.ContactConsts.from_body(body.contact),
                          limits=limits.LimitConsts.from_body(body.limits, dtype),
                          seg=body.seg, dt=float(dt), weight=float(body.seg.weight), backend=backend)


@struct.dataclass
class PhysState:
    qpos: jnp.ndarray  # (9,)
    qvel: jnp.ndarray  # (9,)
    mus: muscles.MuscleState
    con: contact.ContactState


@struct.dataclass
class Sensed:
    """What the current state shows, before the step (all at time t)."""

    phi: jnp.ndarray  # (2, 3) rad inner angles
    rate: jnp.ndarray  # (2, 3) rad/s
    pts: jnp.ndarray  # (N_POINTS, 2) m
    vel: jnp.ndarray  # (N_POINTS, 2) m/s
    grf: jnp.ndarray  # (2, 2, 2) N ground force per (leg, heel/ball, [t, n])
    grf_damp: jnp.ndarray  # (2, 2, 2) N s/m, -dF/dv of the same layout
    con: contact.ContactState  # contact state after this step's mode switching
    l_mtu: jnp.ndarray  # (2, 9) m
    mus_out: muscles.MuscleOut  # muscle quantities of the current state

    @property
    def foot_fz(self) -> jnp.ndarray:
        """(2,) N vertical ground force per foot."""
        return jnp.sum(self.grf[..., 1], axis=-1)

    @property
    def foot_contact(self) -> jnp.ndarray:
        """(2,) bool: some point of the foot carries load."""
        return self.foot_fz > 0.0


def sense(pc: PhysConsts, ps: PhysState, heights: jnp.ndarray) -> tuple[Sensed, Callable]:
    """Kinematics, contact forces and muscle state at the current state; also returns J^T (pullback)."""
    with jax.named_scope("kinematics"):
        pts, vel, pullback = skeleton.points_and_pullback(pc.seg, ps.qpos, ps.qvel)
        phi = skeleton.inner_angles(ps.qpos)
        rate = skeleton.inner_rates(ps.qvel)
    with jax.named_scope("contact"):
        grf, grf_damp, con = contact.forces(pc.contact, ps.con, jnp.reshape(pts[:4], (2, 2, 2)),
                                  jnp.reshape(vel[:4], (2, 2, 2)), heights)
    with jax.named_scope("muscles"):
        l_mtu = muscles.mtu_length(pc.mtu, phi)
        mo = muscles.observe(pc.mtu, ps.mus, l_mtu)
    return Sensed(phi=phi, rate=rate, pts=pts, vel=vel, grf=grf, grf_damp=grf_damp, con=con, l_mtu=l_mtu, mus_out=mo), pullback


def actuate(pc: PhysConsts, ps: PhysState, sd: Sensed, pullback: Callable, stim: jnp.ndarray,
            tau_extra: jnp.ndarray, f_points_extra: jnp.ndarray):
    """Advance muscles and skeleton by dt.

    stim (2, 9) stimulation reaching the muscles (efferent delay applied); tau_extra (2, 3) N m extra
    torques on the inner angles (speed-change strategies, test fixtures); f_points_extra
    (N_POINTS, 2) N extra point forces (e.g. a push at the HAT CoM, index 4).
    Returns (PhysState, MuscleOut after the muscle update).
    """
    with jax.named_scope("muscles"):
        mus, mo = muscles.advance(pc.mtu, ps.mus, stim, sd.l_mtu, pc.dt)
        tau = muscles.joint_torques(pc.mtu, sd.phi, mo.f_mtu)
    with jax.named_scope("limits"):
        tau_lim, b_lim = limits.torques(pc.limits, sd.phi, sd.rate)
    tau = tau + tau_lim + tau_extra
    f_pts = f_points_extra.at[:4].add(jnp.reshape(sd.grf, (4, 2)))
    qfrc = skeleton.inner_to_qfrc(tau) + pullback(f_pts)
    with jax.named_scope("skeleton"):
        damping = _damping_matrix(pc, ps.qpos, sd.grf_damp, b_lim)
        if pc.backend == "mjx":
            mass, bias = skeleton.mass_and_bias(pc.model, pc.data0, ps.qpos, ps.qvel)
        else:
            mass, bias = planar.mass_and_bias(pc.seg, ps.qpos, ps.qvel)
        qpos, qvel = skeleton.integrate(ps.qpos, ps.qvel, mass, bias, qfrc, damping, pc.dt)
    return PhysState(qpos=qpos, qvel=qvel, mus=mus, con=sd.con), mo


def _damping_matrix(pc: PhysConsts, qpos: jnp.ndarray, grf_damp: jnp.ndarray, b_lim: jnp.ndarray) -> jnp.ndarray:
    """(9, 9) D = J^T B J for the contact points plus the joint-limit damping on the diagonal."""
    jac = skeleton.point_jacobian(pc.seg, qpos)[:4]  # (4, 2, 9)
    b = jnp.reshape(grf_damp, (4, 2))
    d_contact = jnp.einsum("pki,pk,pkj->ij", jac, b, jac)
    d_joint = jnp.concatenate([jnp.zeros(3, qpos.dtype), jnp.reshape(b_lim, (-1,))])  # inner sign squared = 1
    return d_contact + jnp.diag(d_joint)


def passive_step(pc: PhysConsts, ps: PhysState, heights: jnp.ndarray, tau_extra: jnp.ndarray | None = None,
                 stim: jnp.ndarray | None = None) -> tuple[PhysState, Sensed]:
    """One step with constant stimulation (default the floor 0.01): drops, contact and dt tests."""
    sd, pullback = sense(pc, ps, heights)
    stim = jnp.full((2, 9), pc.mtu.a_min, ps.qpos.dtype) if stim is None else stim
    tau_extra = jnp.zeros((2, 3), ps.qpos.dtype) if tau_extra is None else tau_extra
    ps, _ = actuate(pc, ps, sd, pullback, stim, tau_extra, jnp.zeros((skeleton.N_POINTS, 2), ps.qpos.dtype))
    return ps, sd


def init_state(pc: PhysConsts, qpos: jnp.ndarray, qvel: jnp.ndarray, act0: float | None = None) -> PhysState:
    """A state at (qpos, qvel) with muscles in static equilibrium at activation act0 (default a_min)."""
    dtype = pc.mtu.l_opt.dtype
    qpos = jnp.asarray(qpos, dtype)
    qvel = jnp.asarray(qvel, dtype)
    act = jnp.full((2, 9), pc.mtu.a_min if act0 is None else act0, dtype)
    l_mtu = muscles.mtu_length(pc.mtu, skeleton.inner_angles(qpos))
    l_ce = muscles.equilibrium_l_ce(pc.mtu, l_mtu, act)
    return PhysState(qpos=qpos, qvel=qvel, mus=muscles.MuscleState(l_ce=l_ce, act=act),
                     con=contact.init_state(dtype))


def is_finite(ps: PhysState) -> jnp.ndarray:
    """() bool: every number of the state is finite."""
    leaves = [x for x in jax.tree_util.tree_leaves(ps) if jnp.issubdtype(x.dtype, jnp.floating)]
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))
