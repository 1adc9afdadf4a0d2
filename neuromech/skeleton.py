"""The planar 7-segment skeleton: its MJCF (built from `body.Segments`), analytic kinematics, MJX step.

9 dof in qpos order: rootx (slide), rootz (slide), rooty (trunk pitch hinge), then hip, knee, ankle
of the right and of the left leg. The trunk frame's origin is the hip joint, so rootx/rootz are
the pelvis position. MuJoCo's contact, joint limits and constraint solver are off: ground and limit
forces come from `contact.py`/`limits.py` and enter as joint-space forces, their damping
implicitly (see `advance`).

Hinges turn about +y, which pitches a downward limb backwards: positive q_hip extends the hip,
positive q_knee flexes the knee, positive q_ankle plantarflexes, positive pitch leans the trunk
forward. Inner angles: phi_h = pi + q_hip, phi_k = pi - q_knee, phi_a = pi/2 + q_ankle.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from neuromech.body import Body, Segments, DEFAULT

NQ = 9
JOINT_NAMES = ("rootx", "rootz", "rooty", "hip_r", "knee_r", "ankle_r", "hip_l", "knee_l", "ankle_l")
# d(inner angle)/d(q) for hip, knee, ankle
INNER_SIGN = np.array([1.0, -1.0, 1.0])
INNER_OFFSET = np.array([np.pi, np.pi, np.pi / 2])
N_POINTS = 9  # heel_r, ball_r, heel_l, ball_l, hat_com, ankle_r, ankle_l, knee_r, knee_l


def mjcf(seg: Segments = DEFAULT.seg, dt: float = 5e-4) -> str:
    """The MJCF of the planar model (constraints off, Euler, gravity -z)."""
    def leg(side: str, y: float) -> str:
        return f"""
      <body name="thigh_{side}" pos="0 {y} 0">
        <joint name="hip_{side}" type="hinge" axis="0 1 0"/>
        <inertial pos="0 0 {-(seg.l_thigh - seg.thigh_com_from_distal)}" mass="{seg.m_thigh}"
                  diaginertia="{seg.i_thigh} {seg.i_thigh} {seg.i_thigh}"/>
        <geom type="capsule" fromto="0 0 0 0 0 {-seg.l_thigh}" size="0.06" rgba=".7 .5 .4 1"/>
        <body name="shank_{side}" pos="0 0 {-seg.l_thigh}">
          <joint name="knee_{side}" type="hinge" axis="0 1 0"/>
          <inertial pos="0 0 {-(seg.l_shank - seg.shank_com_from_distal)}" mass="{seg.m_shank}"
                    diaginertia="{seg.i_shank} {seg.i_shank} {seg.i_shank}"/>
          <geom type="capsule" fromto="0 0 0 0 0 {-seg.l_shank}" size="0.045" rgba=".7 .5 .4 1"/>
          <body name="foot_{side}" pos="0 0 {-seg.l_shank}">
            <joint name="ankle_{side}" type="hinge" axis="0 1 0"/>
            <inertial pos="{seg.foot_com_x} 0 {seg.foot_com_z}" mass="{seg.m_foot}"
                      diaginertia="{seg.i_foot} {seg.i_foot} {seg.i_foot}"/>
            <geom type="capsule" fromto="{seg.heel_x} 0 {-seg.ankle_height} {seg.ball_x} 0 {-seg.ankle_height}"
                  size="0.02" rgba=".3 .3 .3 1"/>
            <geom type="capsule" fromto="0 0 0 {seg.heel_x} 0 {-seg.ankle_height}" size="0.02" rgba=".3 .3 .3 1"/>
            <site name="heel_{side}" pos="{seg.heel_x} 0 {-seg.ankle_height}" size="0.015"/>
            <site name="ball_{side}" pos="{seg.ball_x} 0 {-seg.ankle_height}" size="0.015"/>
          </body>
        </body>
      </body>"""

    return f"""<mujoco model="neuromech_planar7">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{dt}" integrator="Euler" gravity="0 0 -9.81">
    <flag constraint="disable" contact="disable"/>
  </option>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <light pos="0 -3 4" dir="0 1 -1"/>
    <geom name="floor" type="plane" size="200 2 0.1" pos="95 0 0" rgba=".85 .85 .8 1"/>
    <body name="trunk" pos="0 0 0">
      <joint name="rootx" type="slide" axis="1 0 0"/>
      <joint name="rootz" type="slide" axis="0 0 1"/>
      <joint name="rooty" type="hinge" axis="0 1 0"/>
      <inertial pos="0 0 {seg.hat_com}" mass="{seg.m_hat}" diaginertia="{seg.i_hat} {seg.i_hat} {seg.i_hat}"/>
      <geom type="capsule" fromto="0 0 0 0 0 {seg.hat_len}" size="0.1" rgba=".4 .5 .7 1"/>
      <site name="hip" pos="0 0 0" size="0.02"/>{leg("r", -0.1)}{leg("l", 0.1)}
    </body>
  </worldbody>
</mujoco>"""


def mj_model(body: Body = DEFAULT, dt: float = 5e-4) -> mujoco.MjModel:
    """C MuJoCo model, checked to be the 9-dof planar skeleton with constraints off."""
    m = mujoco.MjModel.from_xml_string(mjcf(body.seg, dt))
    names = tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(m.njnt))
    if m.nq != NQ or names != JOINT_NAMES:
        raise ValueError(f"skeleton must have joints {JOINT_NAMES} (nq = {NQ}); got {names} (nq = {m.nq})")
    if not m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT:
        raise ValueError("MuJoCo's constraint solver must be disabled (<flag constraint='disable'/>)")
    return m


def mjx_model(body: Body = DEFAULT, dt: float = 5e-4) -> mjx.Model:
    return mjx.put_model(mj_model(body, dt))


def inner_angles(qpos: jnp.ndarray) -> jnp.ndarray:
    """(2, 3) rad: [phi_h, phi_k, phi_a] per leg from qpos (9,)."""
    q = jnp.reshape(qpos[3:9], (2, 3))
    return INNER_OFFSET + INNER_SIGN * q


def inner_rates(qvel: jnp.ndarray) -> jnp.ndarray:
    """(2, 3) rad/s: time derivatives of the inner angles from qvel (9,)."""
    return INNER_SIGN * jnp.reshape(qvel[3:9], (2, 3))


def inner_to_qfrc(tau_inner: jnp.ndarray) -> jnp.ndarray:
    """(9,) generalised forces from (2, 3) torques on the inner angles (same power)."""
    return jnp.concatenate([jnp.zeros(3, tau_inner.dtype), jnp.reshape(INNER_SIGN * tau_inner, (-1,))])


def _rot(a, v):
    """Rotate planar vectors v (..., 2) = (x, z) by a pitch angle a about +y (MuJoCo's sense)."""
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.stack([c * v[0] + s * v[1], -s * v[0] + c * v[1]])


def points(seg: Segments, qpos: jnp.ndarray) -> jnp.ndarray:
    """(N_POINTS, 2) m: x, z of heel_r, ball_r, heel_l, ball_l, HAT CoM, ankle_r, ankle_l, knee_r, knee_l."""
    hip = qpos[0:2]
    pitch = qpos[2]
    hat = hip + _rot(pitch, jnp.array([0.0, seg.hat_com], qpos.dtype))
    out = {}
    for k, side in enumerate("rl"):
        qh, qk, qa = qpos[3 + 3 * k], qpos[4 + 3 * k], qpos[5 + 3 * k]
        a1 = pitch + qh
        a2 = a1 + qk
        a3 = a2 + qa
        knee = hip + _rot(a1, jnp.array([0.0, -seg.l_thigh], qpos.dtype))
        ankle = knee + _rot(a2, jnp.array([0.0, -seg.l_shank], qpos.dtype))
        out[f"heel_{side}"] = ankle + _rot(a3, jnp.array([seg.heel_x, -seg.ankle_height], qpos.dtype))
        out[f"ball_{side}"] = ankle + _rot(a3, jnp.array([seg.ball_x, -seg.ankle_height], qpos.dtype))
        out[f"ankle_{side}"], out[f"knee_{side}"] = ankle, knee
    order = ("heel_r", "ball_r", "heel_l", "ball_l")
    rest = (out["ankle_r"], out["ankle_l"], out["knee_r"], out["knee_l"])
    return jnp.stack([out[n] for n in order] + [hat, *rest])


def points_and_pullback(seg: Segments, qpos: jnp.ndarray, qvel: jnp.ndarray):
    """Point positions (N_POINTS, 2), velocities (N_POINTS, 2) and the map F (N_POINTS, 2) -> qfrc (9,).

    The pullback is J^T, so a force F_i applied at point i does the same power as qfrc on qvel.
    """
    f = lambda q: points(seg, q)
    p, v = jax.jvp(f, (qpos,), (qvel,))
    _, vjp = jax.vjp(f, qpos)
    return p, v, lambda F: vjp(F)[0]


def point_jacobian(seg: Segments, qpos: jnp.ndarray) -> jnp.ndarray:
    """(N_POINTS, 2, 9): d(point x, z)/d(qpos)."""
    return jax.jacfwd(lambda q: points(seg, q))(qpos)


def advance(m: mjx.Model, d0: mjx.Data, qpos: jnp.ndarray, qvel: jnp.ndarray, qfrc: jnp.ndarray,
            damping: jnp.ndarray, dt: float) -> tuple[jnp.ndarray, jnp.ndarray]:
    """One semi-implicit Euler step of the skeleton; returns (qpos, qvel) at t + dt.

    MJX supplies the mass matrix M and the bias forces (Coriolis, centrifugal, gravity) of the
    current state. The velocity-dependent part of our own forces, -damping (9, 9) @ qvel, is taken
    implicitly, exactly as MuJoCo's Euler integrator treats joint damping:
    (M + dt D) (v' - v) = dt (qfrc - bias), q' = q + dt v'. With D = 0 this is `mj_step`'s Euler
    (tests/test_skeleton.py). Implicit damping is what keeps the contact and joint-limit laws, whose
    damping grows with penetration (c/w_max ~ 1e3 N m s/rad per rad), stable at dt = 0.5 ms.
    """
    mass, bias = mass_and_bias(m, d0, qpos, qvel)
    return integrate(qpos, qvel, mass, bias, qfrc, damping, dt)


def mass_and_bias(m: mjx.Model, d0: mjx.Data, qpos: jnp.ndarray, qvel: jnp.ndarray):
    """MJX's mass matrix (9, 9) and bias forces (9,) at (qpos, qvel). MJX's own dots are traced at full
    float32 precision, as the planar skeleton's (`dense.HIGHEST`: a GPU's default is TF32)."""
    with jax.default_matmul_precision("highest"):
        d = d0.replace(qpos=qpos, qvel=qvel)
        d = mjx.fwd_position(m, d)
        d = mjx.fwd_velocity(m, d)
        return mjx.full_m(m, d), d.qfrc_bias


def integrate(qpos, qvel, mass, bias, qfrc, damping, dt: float):
    """Semi-implicit Euler with implicit damping: (M + dt D) dv = dt (qfrc - bias); q' = q + dt v'."""
    lhs = mass + dt * damping
    dv = dt * jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(lhs), qfrc - bias)
    qvel_new = qvel + dv
    return qpos + dt * qvel_new, qvel_new
