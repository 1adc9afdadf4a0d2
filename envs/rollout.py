"""Rollouts: `lax.scan` of the step over time, vmapped over scenarios and population.

The scan carries only `EnvState` (state plus running measures); trajectories for plots come from
`record`, which keeps every `stride`-th step of a few signals.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from envs import step as step_mod
from envs.scenario import Scenario
from envs.measures import Measures

UNROLL = 1  # scan unroll; the benchmark measures other values (benchmarks/NOTES.md)


def rollout(ec: step_mod.EnvConsts, w: jnp.ndarray, dc: jnp.ndarray, sc: Scenario, s0: step_mod.EnvState,
            n_steps: int, unroll: int = UNROLL) -> tuple[Measures, step_mod.EnvState]:
    """Run n_steps (static) steps from s0; returns the final measures and state."""
    def body(s, _):
        return step_mod.step(ec, w, dc, sc, s), None

    s, _ = jax.lax.scan(body, s0, None, length=n_steps, unroll=unroll)
    return s.meas, s


def evaluate(ec: step_mod.EnvConsts, w: jnp.ndarray, dc: jnp.ndarray, sc: Scenario, n_steps: int,
             pose: step_mod.Pose = step_mod.Pose(), unroll: int = UNROLL) -> Measures:
    """Measures (pop, n_sc) of every member on every scenario: one batched rollout.

    w (pop, n_sc, 64), dc (pop, n_sc, 5); sc a Scenario whose fields carry a leading n_sc axis.
    """
    s0 = jax.vmap(lambda c: step_mod.reset(ec, c, pose))(sc)  # (n_sc,)

    def one(w1, dc1, sc1, s01):
        return rollout(ec, w1, dc1, sc1, s01, n_steps, unroll)[0]

    per_sc = jax.vmap(one, in_axes=(0, 0, 0, 0))
    return jax.vmap(per_sc, in_axes=(0, 0, None, None))(w, dc, sc, s0)


@struct.dataclass
class Trajectory:
    """Strided samples of one rollout, leading axis = sample (for plots and video)."""

    t: jnp.ndarray  # (n,) s
    qpos: jnp.ndarray  # (n, 9)
    qvel: jnp.ndarray  # (n, 9)
    phi: jnp.ndarray  # (n, 2, 3) rad inner angles
    tau: jnp.ndarray  # (n, 2, 3) N m muscle joint torques on the inner angles
    grf: jnp.ndarray  # (n, 2, 2) N foot ground force [F_t, F_n] summed over heel and ball
    stim: jnp.ndarray  # (n, 2, 9) stimulation reaching the muscles
    act: jnp.ndarray  # (n, 2, 9)
    f_mtu: jnp.ndarray  # (n, 2, 9) N
    vx: jnp.ndarray  # (n,) m/s
    v_step: jnp.ndarray  # (n,) m/s
    v_tgt: jnp.ndarray  # (n,) m/s
    phase: jnp.ndarray  # (n, 2) int32 swing phase (0 stance, 1..4 Sw1..Sw4)
    done: jnp.ndarray  # (n,) bool


def record(ec: step_mod.EnvConsts, w: jnp.ndarray, dc: jnp.ndarray, sc: Scenario, n_steps: int, stride: int,
           pose: step_mod.Pose = step_mod.Pose(), vx=None) -> tuple[Trajectory, Measures]:
    """A recording rollout: every `stride`-th step's signals (n_steps must be a multiple of stride).
    vx (m/s, may be traced): the start speed, as `envs.step.reset`."""
    from envs import physics
    from envs.scenario import target_speed
    from neuromech import delay, muscles

    if n_steps % stride:
        raise ValueError(f"n_steps = {n_steps} is not a multiple of stride = {stride}")
    s0 = step_mod.reset(ec, sc, pose, vx=vx)

    def sample(s):
        ps = s.phys
        sd, _ = physics.sense(ec.phys, ps, sc.terrain)
        stim = jnp.reshape(delay.read(s.ring_eff, s.t - 1, ec.eff_steps), (2, 9))
        tau = muscles.joint_torques(ec.phys.mtu, sd.phi, sd.mus_out.f_mtu)
        t = s.t.astype(ps.qpos.dtype) * ec.dt
        return Trajectory(t=t, qpos=ps.qpos, qvel=ps.qvel, phi=sd.phi, tau=tau, grf=jnp.sum(sd.grf, axis=1),
                          stim=stim, act=ps.mus.act, f_mtu=sd.mus_out.f_mtu, vx=ps.qvel[0], v_step=s.meas.v_step,
                          v_tgt=target_speed(sc, t), phase=s.phase, done=s.done)

    def chunk(s, _):
        s, _ = jax.lax.scan(lambda c, _: (step_mod.step(ec, w, dc, sc, c), None), s, None, length=stride)
        return s, sample(s)

    s, traj = jax.lax.scan(chunk, s0, None, length=n_steps // stride)
    return traj, s.meas
