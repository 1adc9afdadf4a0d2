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

from neuromech import contact, implicit, limits, muscles, planar, skeleton
from neuromech.body import Body, DEFAULT, Segments


BACKENDS = ("mjx", "planar")  # MJX, or the planar Lagrangian of `neuromech.planar` (same model)
# CHOICE: 8 muscle substeps bring a 0.5 ms step within 2 % of the finest step on every gait measure
# for 26 % more time per step (docs/model.md, the dt table; 4 plant substeps cost 5x)
MUSCLE_SUBSTEPS = 8
CE_VELOCITIES = muscles.CE_VELOCITIES  # the CE velocity the muscles report (neuromech.muscles.advance)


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
    # plant substeps per dt: muscles, skeleton, ground and stops advance `substeps` times by dt/substeps
    # under the same stimulation, the controller and the delays once per dt (docs/model.md, dt table)
    substeps: int = struct.field(pytree_node=False, default=1)
    # muscle substeps per plant step: the CE and activation ODEs advance this many times by
    # dt/(substeps * muscle_substeps) along the MTU lengths the step predicts, and the skeleton takes
    # their mean force (docs/model.md, dt table: the plant step's error is the muscles')
    muscle_substeps: int = struct.field(pytree_node=False, default=MUSCLE_SUBSTEPS)
    # the CE velocity the muscles report (`neuromech.muscles.advance`): "end_state" (every result so far) or
    # "implicit_step" (a candidate, docs/model.md, the sensed CE velocity; the JAX step only)
    ce_velocity: str = struct.field(pytree_node=False, default="end_state")

    @staticmethod
    def build(body: Body = DEFAULT, dt: float = 5e-4, dtype=jnp.float32, backend: str = "mjx",
              substeps: int = 1, muscle_substeps: int = MUSCLE_SUBSTEPS,
              ce_velocity: str = "end_state") -> "PhysConsts":
        if not 0.0 < dt <= 1e-3:
            raise ValueError(f"dt = {dt} s is outside (0, 1e-3] s: the contact and muscle laws need dt <= 1 ms")
        if backend not in BACKENDS:
            raise ValueError(f"skeleton backend {backend!r} is not one of {BACKENDS}")
        if not (isinstance(substeps, int) and 1 <= substeps <= 16):
            raise ValueError(f"substeps = {substeps!r} must be an int in [1, 16]")
        if not (isinstance(muscle_substeps, int) and 1 <= muscle_substeps <= 32):
            raise ValueError(f"muscle_substeps = {muscle_substeps!r} must be an int in [1, 32]")
        if ce_velocity not in CE_VELOCITIES:
            raise ValueError(f"ce_velocity {ce_velocity!r} is not one of {CE_VELOCITIES}")
        m = skeleton.mjx_model(body, dt)
        return PhysConsts(model=m, data0=mjx.make_data(m), mtu=muscles.MtuConsts.from_body(body, dtype),
                          contact=contact.ContactConsts.from_body(body.contact),
                          limits=limits.LimitConsts.from_body(body.limits, dtype),
                          seg=body.seg, dt=float(dt), weight=float(body.seg.weight), backend=backend,
                          substeps=substeps, muscle_substeps=muscle_substeps, ce_velocity=ce_velocity)


@struct.dataclass
class PhysState:
    qpos: jnp.ndarray  # (9,)
    qvel: jnp.ndarray  # (9,)
    mus: muscles.MuscleState
    con: contact.ContactState
    # what the last step applied (zero at reset): the one ground force that sensors, measures,
    # recordings and plots read, and the passive joint-stop torque
    grf: jnp.ndarray  # (2, 2, 2) N per (leg, heel/ball, [F_t, F_n])
    tau_lim: jnp.ndarray  # (2, 3) N m on the inner angles


@struct.dataclass
class Sensed:
    """What the current state shows, before the step (all at time t)."""

    phi: jnp.ndarray  # (2, 3) rad inner angles
    rate: jnp.ndarray  # (2, 3) rad/s
    pts: jnp.ndarray  # (N_POINTS, 2) m
    vel: jnp.ndarray  # (N_POINTS, 2) m/s
    grf: jnp.ndarray  # (2, 2, 2) N ground force applied over the last step, (leg, heel/ball, [t, n])
    law: contact.PointLaw  # the contact law for the coming step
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
        law, con = contact.law(pc.contact, ps.con, jnp.reshape(pts[:4], (2, 2, 2)),
                               jnp.reshape(vel[:4], (2, 2, 2)), heights, ps.grf)
    with jax.named_scope("muscles"):
        l_mtu = muscles.mtu_length(pc.mtu, phi)
        mo = muscles.observe(pc.mtu, ps.mus, l_mtu)
    return Sensed(phi=phi, rate=rate, pts=pts, vel=vel, grf=ps.grf, law=law, con=con, l_mtu=l_mtu, mus_out=mo), pullback


def actuate(pc: PhysConsts, ps: PhysState, sd: Sensed, pullback: Callable, stim: jnp.ndarray,
            tau_extra: jnp.ndarray, f_points_extra: jnp.ndarray, heights: jnp.ndarray | None = None):
    """Advance muscles and skeleton by dt.

    stim (2, 9) stimulation reaching the muscles (efferent delay applied); tau_extra (2, 3) N m extra
    torques on the inner angles (speed-change strategies, test fixtures); f_points_extra
    (N_POINTS, 2) N extra point forces (e.g. a push at the HAT CoM, index 4).
    heights (N_KNOTS,): the terrain, needed only with pc.substeps > 1 (the ground law of each substep).
    Returns (PhysState, MuscleOut after the last muscle update). With substeps, the recorded ground
    force and stop torque are their means over dt (the impulse applied over the step, divided by dt).
    """
    h = pc.dt / pc.substeps
    q, v, con, f_last, mus = ps.qpos, ps.qvel, sd.con, ps.grf, ps.mus
    grf_sum, lim_sum = jnp.zeros_like(ps.grf), jnp.zeros_like(ps.tau_lim)
    for i in range(pc.substeps):  # unrolled: substeps is small and static
        if i == 0:
            sub, pb = sd, pullback
        else:
            sub, pb = sense(pc, PhysState(qpos=q, qvel=v, mus=mus, con=con, grf=f_last, tau_lim=ps.tau_lim), heights)
            con = sub.con
        with jax.named_scope("muscles"):
            mus, mo, f_mean = _advance_muscles(pc, mus, stim, sub, h)
            tau_q = skeleton.inner_to_qfrc(muscles.joint_torques(pc.mtu, sub.phi, f_mean) + tau_extra)
        with jax.named_scope("skeleton"):
            if pc.backend == "mjx":
                mass, bias = skeleton.mass_and_bias(pc.model, pc.data0, q, v)
            else:
                mass, bias = planar.mass_and_bias(pc.seg, q, v)
            rows, s_lim = _rows(pc, q, sub)
            sol = implicit.step(mass, tau_q + pb(f_points_extra) - bias, v, rows, h)
        f_last = jnp.stack([jnp.reshape(sol.f_t, (2, 2)), jnp.reshape(sol.f_n[:4], (2, 2))], axis=-1)
        grf_sum = grf_sum + f_last
        lim_sum = lim_sum + s_lim * jnp.reshape(sol.f_n[4:], (2, 3))
        v = sol.qvel
        q = q + h * v
    n = float(pc.substeps)
    return PhysState(qpos=q, qvel=v, mus=mus, con=con, grf=grf_sum / n if pc.substeps > 1 else grf_sum,
                     tau_lim=lim_sum / n if pc.substeps > 1 else lim_sum), mo


def _advance_muscles(pc: PhysConsts, mus: muscles.MuscleState, stim: jnp.ndarray, sd: Sensed, h: float):
    """The muscles over one plant step h: `pc.muscle_substeps` steps of h/n, each at the MTU length the
    joint rates predict for its end (l_mtu + tau * dl_mtu/dt). Returns (state, MuscleOut at the end,
    f_mtu (2, 9) N averaged over the substeps: the force whose impulse the skeleton step applies)."""
    n = pc.muscle_substeps
    if n == 1:  # the plant of the results found before 2026-12-17: the start-of-step length, kept so they replay
        mus, mo = muscles.advance(pc.mtu, mus, stim, sd.l_mtu, h, pc.ce_velocity)
        return mus, mo, mo.f_mtu
    l_dot = jax.jvp(lambda phi: muscles.mtu_length(pc.mtu, phi), (sd.phi,), (sd.rate,))[1]  # (2, 9) m/s
    f_sum = jnp.zeros_like(sd.l_mtu)
    for k in range(n):  # unrolled: n is small and static
        mus, mo = muscles.advance(pc.mtu, mus, stim, sd.l_mtu + ((k + 1) * h / n) * l_dot, h / n, pc.ce_velocity)
        f_sum = f_sum + mo.f_mtu
    return mus, mo, f_sum / n


def _rows(pc: PhysConsts, qpos: jnp.ndarray, sd: Sensed) -> tuple[implicit.Rows, jnp.ndarray]:
    """The implicit step's rows: 4 ground normals and 6 joint stops (one-sided), 4 ground tangentials.
    Also returns the stops' signs s (2, 3) (inner-angle torque = s f)."""
    jac = skeleton.point_jacobian(pc.seg, qpos)[:4]  # (4, 2, 9)
    a_l, b_l, s_l = limits.law(pc.limits, sd.phi)
    sign = jnp.reshape(s_l * jnp.asarray(skeleton.INNER_SIGN, qpos.dtype), (-1,))  # u = s * rate
    jac_l = jnp.zeros((6, skeleton.NQ), qpos.dtype).at[jnp.arange(6), 3 + jnp.arange(6)].set(sign)
    law = sd.law
    flat = lambda a: jnp.reshape(a, (-1,))
    rows = implicit.Rows(
        jac_n=jnp.concatenate([jac[:, 1, :], jac_l]),
        a_n=jnp.concatenate([flat(law.a_n), flat(a_l)]), b_n=jnp.concatenate([flat(law.b_n), flat(b_l)]),
        jac_t=jac[:, 0, :], a_t=flat(law.a_t), b_t=flat(law.b_t), mu=flat(law.mu))
    return rows, s_l


def passive_step(pc: PhysConsts, ps: PhysState, heights: jnp.ndarray, tau_extra: jnp.ndarray | None = None,
                 stim: jnp.ndarray | None = None) -> tuple[PhysState, Sensed]:
    """One step with constant stimulation (default the floor 0.01): drops, contact and dt tests."""
    sd, pullback = sense(pc, ps, heights)
    stim = jnp.full((2, 9), pc.mtu.a_min, ps.qpos.dtype) if stim is None else stim
    tau_extra = jnp.zeros((2, 3), ps.qpos.dtype) if tau_extra is None else tau_extra
    ps, _ = actuate(pc, ps, sd, pullback, stim, tau_extra, jnp.zeros((skeleton.N_POINTS, 2), ps.qpos.dtype), heights)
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
                     con=contact.init_state(dtype), grf=jnp.zeros((2, 2, 2), dtype), tau_lim=jnp.zeros((2, 3), dtype))


def is_finite(ps: PhysState) -> jnp.ndarray:
    """() bool: every number of the state is finite."""
    leaves = [x for x in jax.tree_util.tree_leaves(ps) if jnp.issubdtype(x.dtype, jnp.floating)]
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))
