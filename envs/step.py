"""The closed-loop environment step: sensors -> delay -> reflex controller -> muscles -> skeleton -> measures.

`step(ec, w, dc, sc, s)` is pure, jit-compiles and vmaps (batching happens in `envs.rollout`).
Order within a step at time t (state s_t):
  1. `physics.sense`: kinematics, ground forces and muscle state at s_t; the sensor sample of s_t is
     written into the afferent ring, then read back late by each signal's delay (facts §4).
  2. the controller maps the delayed sensors to stimulations; these enter the efferent ring and
     reach the muscles after the per-muscle efferent delay.
  3. speed-change strategies C1–C3 add joint torques, C4/C5 shift alpha_tgt and theta_ref
     (paper §II-B.3), each Δc_i·Δv with Δv = v_tgt − v_step.
  4. `physics.actuate`: muscles and skeleton advance one dt; the measures are updated.
A member that has fallen (or gone non-finite) is frozen: its state stops changing and its
measures keep their values at the fall, so a blow-up becomes a cost, never a NaN.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs import measures, physics
from envs.scenario import Scenario, push_force, segment_index, target_speed
from neuromech import delay, metabolics, reflex, sensors, skeleton, terrain
from neuromech.body import Body, DEFAULT, DEG

N_DC = 5  # Δc_1..Δc_5
SEGMENT_W = True  # `step` accepts w (64,) or one w per target-speed segment (n_seg, 64)


@dataclasses.dataclass(frozen=True)
class Pose:
    """An initial state, at the edge in degrees. Inner angles per leg [hip, knee, ankle] (facts
    convention); `clearance` is the height of the lowest contact point above the ground.

    CHOICE (facts §5.6 gives only walking values): a running start at mid-flight, right leg
    reaching forward for touch-down, left leg trailing behind after push-off.
    """

    vx: float = 3.0  # m/s
    vz: float = 0.0  # m/s
    theta_deg: float = 6.0
    right_deg: tuple[float, float, float] = (158.0, 172.0, 95.0)
    left_deg: tuple[float, float, float] = (200.0, 120.0, 110.0)
    clearance: float = 0.01  # m

    def qpos_qvel(self, seg) -> tuple[np.ndarray, np.ndarray]:
        phi = np.array([self.right_deg, self.left_deg]) * DEG
        q = np.zeros(9)
        q[2] = self.theta_deg * DEG
        q[3:9] = ((phi - skeleton.INNER_OFFSET) * skeleton.INNER_SIGN).reshape(-1)
        with jax.ensure_compile_time_eval():  # host-side even when `reset` is traced under jit
            pts = np.asarray(skeleton.points(seg, jnp.asarray(q)))
        q[1] = self.clearance - pts[:4, 1].min()
        q[0] = -pts[:4, 0].min() + 0.5  # start with the rearmost point 0.5 m past x = 0
        qd = np.zeros(9)
        qd[0], qd[1] = self.vx, self.vz
        return q, qd


@struct.dataclass
class EnvConsts:
    phys: physics.PhysConsts
    ctrl: reflex.CtrlConsts
    aff_steps: jnp.ndarray  # (N_SIG,) int32 afferent delays in steps
    eff_steps: jnp.ndarray  # (18,) int32 efferent delays in steps
    n_aff: int = struct.field(pytree_node=False)  # ring lengths
    n_eff: int = struct.field(pytree_node=False)
    energy: str = struct.field(pytree_node=False, default="umberger2003")
    add_basal: bool = struct.field(pytree_node=False, default=False)
    body: Body = struct.field(pytree_node=False, default=DEFAULT)
    # static: the noise is drawn only where it is on, so a noiseless run pays nothing and replays bit for
    # bit; its size and seed are per column (`Scenario.sensor_noise`, `Scenario.noise_key`)
    sensor_noise: bool = struct.field(pytree_node=False, default=False)
    # static: which implementation `envs.rollout.evaluate` runs, "jax" (this module's step, the definition)
    # or "fused" (the same plant as one numba kernel per member, `envs.fused`; docs/model.md, Implementations)
    kernel: str = struct.field(pytree_node=False, default="jax")

    @property
    def dt(self) -> float:
        return self.phys.dt

    # hashed and compared by value, so that it can be a static argument of jit (`envs.rollout.evaluate`):
    # its arrays are then compiled in as constants, which is how the stored results were computed
    # (as traced arguments XLA:CPU rounds some float32 products differently)
    def _value(self) -> tuple:
        leaves, tree = jax.tree_util.tree_flatten(self)
        return tree, tuple((x.shape, str(x.dtype), np.asarray(x).tobytes()) for x in leaves)

    def __hash__(self) -> int:
        return hash(self._value())

    def __eq__(self, other) -> bool:
        return type(other) is type(self) and self._value() == other._value()

    @staticmethod
    def build(body: Body = DEFAULT, dt: float = 5e-4, energy: str = "umberger2003", add_basal: bool = False,
              dtype=jnp.float32, backend: str = "mjx", substeps: int = 1,
              muscle_substeps: int = physics.MUSCLE_SUBSTEPS, sensor_noise: bool = False,
              kernel: str = "jax", swing_alpha: str = "muscle", ce_velocity: str = "end_state") -> "EnvConsts":
        if energy not in ("umberger2003", "wang2012"):
            raise ValueError(f"energy model {energy!r} is not one of 'umberger2003', 'wang2012'")
        if kernel not in ("jax", "fused"):
            raise ValueError(f"kernel {kernel!r} is not one of 'jax', 'fused'")
        aff = sensors.delay_steps(body, dt)
        eff = sensors.efferent_steps(body, dt)
        ec = EnvConsts(phys=physics.PhysConsts.build(body, dt, dtype, backend, substeps, muscle_substeps,
                                                             ce_velocity), ctrl=reflex.CtrlConsts.from_body(body, dt, dtype=dtype, swing_alpha=swing_alpha),
                         aff_steps=jnp.asarray(aff), eff_steps=jnp.asarray(eff), n_aff=delay.length_for(aff),
                         n_eff=delay.length_for(eff), energy=energy, add_basal=add_basal, body=body,
                         sensor_noise=bool(sensor_noise), kernel=kernel)
        if kernel == "fused":  # refuse here, with the reason, what the kernel does not implement
            from envs.fused import host
            host.check(ec)
        return ec


@struct.dataclass
class EnvState:
    phys: physics.PhysState
    ctrl: reflex.CtrlState
    ring_aff: jnp.ndarray  # (n_aff, N_SIG) raw sensor samples
    ring_eff: jnp.ndarray  # (n_eff, 18) stimulations
    meas: measures.Measures
    phase: jnp.ndarray  # (2,) int32 swing phase of the last control step (0 stance, 1..4 Sw1..Sw4)
    t: jnp.ndarray  # () int32 step index
    done: jnp.ndarray  # () bool, fallen or non-finite (sticky)


def _sensor_sample(ec: EnvConsts, ps: physics.PhysState, sd: physics.Sensed) -> sensors.Sensors:
    x_hip, vx_hip = ps.qpos[0], ps.qvel[0]
    ank = sd.pts[5:7, 0]
    v_ank = sd.vel[5:7, 0]
    return sensors.Sensors(
        f=sd.mus_out.f_mtu, l_ce=sd.mus_out.l_ce_norm, v_ce=sd.mus_out.v_ce_norm,
        load=sd.foot_fz / ec.phys.weight, contact=sd.foot_contact.astype(ps.qpos.dtype),
        theta=ps.qpos[2], dtheta=ps.qvel[2], phi_h=sd.phi[:, 0], phi_k=sd.phi[:, 1],
        d_ank=x_hip - ank, v_ank=vx_hip - v_ank)


def _info(ec: EnvConsts, ps: physics.PhysState, sc: Scenario, t: jnp.ndarray, contact, x_ankle, p_met):
    dtype = ps.qpos.dtype
    return measures.StepInfo(
        t=jnp.asarray(t, dtype), x=ps.qpos[0], z=ps.qpos[1] - terrain.height(sc.terrain, ps.qpos[0]),
        vx=ps.qvel[0], theta=ps.qpos[2], contact=contact, x_ankle=x_ankle, p_met=jnp.asarray(p_met, dtype),
        tau_lim=jnp.sum(jnp.abs(ps.tau_lim)), f_n=jnp.sum(ps.grf[..., 1], axis=-1), finite=physics.is_finite(ps))


def _met_power(ec: EnvConsts, stim, act, mo) -> jnp.ndarray:
    table = ec.body.mtu
    if ec.energy == "umberger2003":
        # heat floor on: with negative work counted, eccentric work can exceed the lengthening heat and
        # a total below zero would let the search earn energy by braking (docs/measures.md)
        p = metabolics.umberger2003(table, stim, act, mo.l_ce_norm, mo.v_ce_norm, mo.f_ce, heat_floor=True)
    else:
        p = metabolics.wang2012(table, stim, act, mo.l_ce_norm, mo.v_ce, mo.f_ce, mo.f_mtu)
    return metabolics.total_power(p, add_basal=ec.add_basal, body_mass=ec.body.seg.mass)


def reset(ec: EnvConsts, sc: Scenario, pose: Pose = Pose(), vx=None) -> EnvState:
    """Initial state from a pose; the delay rings are filled with the initial sample (constant past).

    vx (m/s, may be traced): overrides the pose's forward speed, so one compiled reset serves rollouts
    that start at different speeds."""
    q, qd = pose.qpos_qvel(ec.body.seg)
    if vx is not None:
        qd = jnp.asarray(qd, dtype=jnp.result_type(float)).at[0].set(vx)
    ps = physics.init_state(ec.phys, _jittered(ec, jnp.asarray(q, ec.phys.mtu.l_opt.dtype), sc.pose_jitter), qd)
    sd, _ = physics.sense(ec.phys, ps, sc.terrain)
    ps = ps.replace(con=sd.con)
    sample = sensors.pack(_sensor_sample(ec, ps, sd))
    dtype = ps.qpos.dtype
    stim0 = jnp.full((18,), ec.phys.mtu.a_min, dtype)
    info0 = _info(ec, ps, sc, 0.0, sd.foot_contact, sd.pts[5:7, 0], 0.0)
    return EnvState(phys=ps, ctrl=reflex.init_state(), ring_aff=delay.init(sample, ec.n_aff),
                    ring_eff=delay.init(stim0, ec.n_eff), meas=measures.init(info0, sc),
                    phase=jnp.zeros((2,), jnp.int32), t=jnp.asarray(0, jnp.int32), done=jnp.asarray(False))


def _jittered(ec: EnvConsts, q: jnp.ndarray, jitter: jnp.ndarray) -> jnp.ndarray:
    """q (9,) with the inner angles moved by jitter (2, 3) rad, shifted so that the lowest contact point
    keeps its clearance and the rearmost its x. Zero jitter returns q exactly (the shifts are the
    difference of two identical computations), so unjittered columns replay bit for bit."""
    q1 = q.at[3:9].add(jnp.reshape(jitter * jnp.asarray(skeleton.INNER_SIGN, q.dtype), (-1,)))
    p0, p1 = skeleton.points(ec.body.seg, q)[:4], skeleton.points(ec.body.seg, q1)[:4]
    return q1.at[0].add(jnp.min(p0[:, 0]) - jnp.min(p1[:, 0])).at[1].add(jnp.min(p0[:, 1]) - jnp.min(p1[:, 1]))


def _noise(ec: EnvConsts, sc: Scenario, t: jnp.ndarray, dtype) -> jnp.ndarray:
    """(N_SIG,) white sensor noise of step t: std sc.sensor_noise in units of `sensors.noise_scale`, one
    independent draw per column and step (the column's key folded with the step index), then delayed
    like the signal it perturbs."""
    xi = jax.random.normal(jax.random.fold_in(sc.noise_key, t), (sensors.N_SIG,), dtype)
    return sc.sensor_noise.astype(dtype) * jnp.asarray(sensors.noise_scale(ec.body), dtype) * xi


def step(ec: EnvConsts, w: jnp.ndarray, dc: jnp.ndarray, sc: Scenario, s: EnvState) -> EnvState:
    """One closed-loop step of dt. dc (5,) Δc_1..5 (see CONTRACTS.md); w (64,) control parameters,
    or (n_seg, 64) one row per target-speed segment (the K policy of Eq. (1) evaluated at each
    segment's v_tgt: the controller switches with the command)."""
    ps = s.phys
    dtype = ps.qpos.dtype
    t_now = s.t.astype(dtype) * ec.dt
    if w.ndim == 2:  # static: shapes decide, never values
        w = w[segment_index(sc, t_now)]
    sd, pullback = physics.sense(ec.phys, ps, sc.terrain)

    with jax.named_scope("delays"):
        sample = sensors.pack(_sensor_sample(ec, ps, sd))
        if ec.sensor_noise:
            sample = sample + _noise(ec, sc, s.t, sample.dtype)
        ring_aff = delay.write(s.ring_aff, s.t, sample)
        sens = sensors.unpack(delay.read(ring_aff, s.t, ec.aff_steps))

    dv = target_speed(sc, t_now) - s.meas.v_step  # paper §II-B.3: Δv = v_tgt − v_step
    with jax.named_scope("controller"):
        mod = reflex.Modulation(d_alpha_tgt=dc[3] * dv, d_theta_tgt=dc[4] * dv)  # C4, C5
        stim, ctrl, cinfo = reflex.control(ec.ctrl, w, sens, s.ctrl, mod)
        ring_eff = delay.write(s.ring_eff, s.t, jnp.reshape(stim, (-1,)))
        stim_m = jnp.reshape(delay.read(ring_eff, s.t, ec.eff_steps), (2, 9))

    # C1: hip extension torque in stance; C2/C3: knee/ankle extension torque in late stance
    # (x_pelvis > x_stance ankle). Positive inner-angle torque = extension / plantarflexion.
    stance = cinfo.stance
    late = stance & (ps.qpos[0] > sd.pts[5:7, 0])
    tau_c = jnp.stack([jnp.where(stance, dc[0] * dv, 0.0), jnp.where(late, dc[1] * dv, 0.0),
                       jnp.where(late, dc[2] * dv, 0.0)], axis=-1).astype(dtype)
    f_ext = jnp.zeros((skeleton.N_POINTS, 2), dtype).at[4, 0].set(push_force(sc, t_now))  # push at HAT CoM

    ps_new, mo = physics.actuate(ec.phys, ps, sd, pullback, stim_m, tau_c, f_ext, sc.terrain)
    p_met = _met_power(ec, stim_m, ps_new.mus.act, mo)
    info = _info(ec, ps_new, sc, t_now + ec.dt, sd.foot_contact, sd.pts[5:7, 0], p_met)
    meas = measures.update(s.meas, info, sc, ec.dt)
    done = s.done | meas.fallen | ~info.finite

    # Freeze a fallen member: its body, controller and measures keep their values. The rings are
    # left out of the select: they are 96 % of the state, nothing reads them once frozen, and a
    # select over them would rewrite ~90 KB per member per step (benchmarks/NOTES.md).
    keep = lambda old, upd: jax.tree_util.tree_map(lambda a, b: jnp.where(s.done, a, b), old, upd)
    return EnvState(phys=keep(s.phys, ps_new), ctrl=keep(s.ctrl, ctrl), ring_aff=ring_aff, ring_eff=ring_eff,
                    meas=keep(s.meas, meas), phase=keep(s.phase, cinfo.swing_phase.astype(jnp.int32)),
                    t=s.t + 1, done=done)
