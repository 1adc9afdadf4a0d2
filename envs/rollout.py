"""Rollouts: `lax.scan` of the step over time, and THE batched evaluation (members x scenario columns).

`evaluate(ec, w, dc, scen, s0, n_steps)` is the one place where rollouts are vmapped: over the
scenario columns of `scen`/`s0` (target speeds, schedules, terrain seeds, start states, ensemble
courses: all are columns, see `envs.scenario`) and over the members of a population. `reset` gives
the start states of a scenario batch. `Columns` bundles what stays fixed while a search runs (the
constants, the batch, its start states, the rollout length) and is passed, as an argument, to the
jitted generation of `optim.search`.

The scan carries only `EnvState` (state plus running measures); trajectories for plots come from
`record`, which keeps every `stride`-th step of a few signals.
"""
from __future__ import annotations

import functools
from typing import Sequence

import jax
import jax.numpy as jnp
from flax import struct

from envs import physics
from envs import step as step_mod
from envs.measures import Measures
from envs.scenario import Scenario, ScenarioSpec, stack, target_speed
from neuromech import delay, muscles

UNROLL = 1  # scan unroll; the benchmark measures other values (benchmarks/NOTES.md)


def rollout(ec: step_mod.EnvConsts, w: jnp.ndarray, dc: jnp.ndarray, sc: Scenario, s0: step_mod.EnvState,
            n_steps: int, unroll: int = UNROLL) -> tuple[Measures, step_mod.EnvState]:
    """Run n_steps (static) steps of one member from s0; returns the final measures and state.

    w (64,) or (n_seg, 64) (one row per target segment, `envs.step.step`); dc (5,) Δc_1..5."""
    def body(s, _):
        return step_mod.step(ec, w, dc, sc, s), None

    s, _ = jax.lax.scan(body, s0, None, length=n_steps, unroll=unroll)
    return s.meas, s


def reset_one(ec: step_mod.EnvConsts, sc: Scenario, pose: step_mod.Pose = step_mod.Pose()) -> step_mod.EnvState:
    """The start state of one scenario: `pose`, run forward at the scenario's v_start."""
    return step_mod.reset(ec, sc, pose, vx=sc.v_start)


@functools.partial(jax.jit, static_argnames=("ec", "pose"))
def reset(ec: step_mod.EnvConsts, scen: Scenario, pose: step_mod.Pose = step_mod.Pose()) -> step_mod.EnvState:
    """Start states (n_sc,) of a scenario batch `scen` (fields with a leading n_sc axis). Jitted: an
    eager reset of the MJX model takes tens of seconds on a CPU."""
    return jax.vmap(lambda sc: reset_one(ec, sc, pose))(scen)


def evaluate_fn(ec: step_mod.EnvConsts, w: jnp.ndarray, dc: jnp.ndarray, scen: Scenario, s0: step_mod.EnvState,
                n_steps: int, unroll: int = UNROLL) -> Measures:
    """Measures (pop, n_sc) of every member on every scenario column: one batched rollout.

    w (pop, n_sc, 64) or (pop, n_sc, n_seg, 64) (one w per target segment; with n_seg = 1 the
    segment axis is dropped, so a one-segment rollout runs on w (64,)); dc (pop, n_sc, 5) Δc_1..5;
    scen: a Scenario batch (n_sc,); s0: its start states (n_sc,) (`reset`); n_steps static.
    """
    if w.ndim == 4 and w.shape[2] == 1:  # static: shapes decide, never values
        w = w[:, :, 0]
    P, C = w.shape[:2]

    def one(w1, dc1, sc1, s01):
        return rollout(ec, w1, dc1, sc1, s01, n_steps, unroll)[0]

    # one vmap over the P * C (member, column) pairs, not a vmap over members of a vmap over columns:
    # batching the scan body (~7,700 equations) once instead of twice halves the trace and lowering time
    # and shortens the compile (benchmarks/NOTES.md §5); the columns are broadcast over the members
    rows = lambda x: x.reshape((P * C,) + x.shape[2:])
    per_member = lambda x: rows(jnp.broadcast_to(x[None], (P,) + x.shape))
    m = jax.vmap(one)(rows(w), rows(dc), jax.tree.map(per_member, scen), jax.tree.map(per_member, s0))
    return jax.tree.map(lambda x: x.reshape((P, C) + x.shape[1:]), m)


# ec static: its arrays are compiled in as constants (EnvConsts hashes by value), as when the stored
# results were made; scen and s0 are traced, so new columns do not recompile
evaluate_jax = jax.jit(evaluate_fn, static_argnames=("ec", "n_steps", "unroll"))


def evaluate(ec: step_mod.EnvConsts, w: jnp.ndarray, dc: jnp.ndarray, scen: Scenario, s0: step_mod.EnvState,
             n_steps: int, unroll: int = UNROLL) -> Measures:
    """`evaluate_fn`, jitted, on the implementation `ec.kernel` names: "jax" (the default and the
    definition) or "fused" (`envs.fused`: the same plant as one numba kernel per member, a host call
    inside jit). Same arguments, same Measures (pop, n_sc)."""
    if ec.kernel == "fused":
        from envs import fused
        return fused.evaluate_in_jax(ec, w, dc, scen, s0, n_steps)
    return evaluate_jax(ec, w, dc, scen, s0, n_steps=n_steps, unroll=unroll)


@struct.dataclass
class Columns:
    """The scenario columns of a batched evaluation, fixed for a whole search.

    ec: static, the environment constants (compiled in: a jitted function taking Columns recompiles
    for other constants, not for other scenarios); scen: Scenario batch (n_sc,); s0: start states
    (n_sc,); n_steps: static, steps per rollout.
    `evaluate(cols.ec, w, dc, cols.scen, cols.s0, cols.n_steps)` scores a population on them.
    """

    ec: step_mod.EnvConsts = struct.field(pytree_node=False)
    scen: Scenario
    s0: step_mod.EnvState
    n_steps: int = struct.field(pytree_node=False)

    def evaluate(self, w: jnp.ndarray, dc: jnp.ndarray) -> Measures:
        """Measures (pop, n_sc) of w (pop, n_sc, [n_seg,] 64), dc (pop, n_sc, 5) on these columns."""
        return evaluate(self.ec, w, dc, self.scen, self.s0, self.n_steps)

    @property
    def n_sc(self) -> int:
        return self.scen.v_tgt.shape[0]

    @staticmethod
    def build(ec: step_mod.EnvConsts, specs: Sequence[ScenarioSpec], n_steps: int,
              pose: step_mod.Pose = step_mod.Pose()) -> "Columns":
        """The columns of `specs` (one each, in order), started from `pose` at each spec's v_start."""
        scen = stack(specs)
        return Columns(ec=ec, scen=scen, s0=reset(ec, scen, pose), n_steps=int(n_steps))


@struct.dataclass
class Trajectory:
    """Strided samples of one rollout, leading axis = sample (for plots and video)."""

    t: jnp.ndarray  # (n,) s
    qpos: jnp.ndarray  # (n, 9)
    qvel: jnp.ndarray  # (n, 9)
    phi: jnp.ndarray  # (n, 2, 3) rad inner angles
    tau: jnp.ndarray  # (n, 2, 3) N m muscle joint torques on the inner angles
    tau_lim: jnp.ndarray  # (n, 2, 3) N m passive joint-stop torques on the inner angles (applied last step)
    grf: jnp.ndarray  # (n, 2, 2) N foot ground force [F_t, F_n] summed over heel and ball
    grf_pts: jnp.ndarray  # (n, 2, 2, 2) N the same per point (leg, [heel, ball], [F_t, F_n]): centres of pressure
    grf_peak: jnp.ndarray  # (n, 2) N largest F_n of each foot over the `stride` steps up to the sample
    stim: jnp.ndarray  # (n, 2, 9) stimulation reaching the muscles
    act: jnp.ndarray  # (n, 2, 9)
    f_mtu: jnp.ndarray  # (n, 2, 9) N
    vx: jnp.ndarray  # (n,) m/s
    v_step: jnp.ndarray  # (n,) m/s
    v_tgt: jnp.ndarray  # (n,) m/s
    phase: jnp.ndarray  # (n, 2) int32 swing phase (0 stance, 1..4 Sw1..Sw4)
    done: jnp.ndarray  # (n,) bool


def _sample(ec: step_mod.EnvConsts, sc: Scenario, s: step_mod.EnvState, grf_peak: jnp.ndarray) -> Trajectory:
    """The recorded signals of state s; grf_peak (2,) N from the steps since the last sample. The ground
    force is the one `envs.physics.sense` reports for the state (what the step applied)."""
    ps = s.phys
    sd, _ = physics.sense(ec.phys, ps, sc.terrain)
    stim = jnp.reshape(delay.read(s.ring_eff, s.t - 1, ec.eff_steps), (2, 9))
    tau = muscles.joint_torques(ec.phys.mtu, sd.phi, sd.mus_out.f_mtu)
    t = s.t.astype(ps.qpos.dtype) * ec.dt
    return Trajectory(t=t, qpos=ps.qpos, qvel=ps.qvel, phi=sd.phi, tau=tau, tau_lim=ps.tau_lim,
                      grf=jnp.sum(sd.grf, axis=1), grf_pts=sd.grf, grf_peak=grf_peak,
                      stim=stim, act=ps.mus.act, f_mtu=sd.mus_out.f_mtu, vx=ps.qvel[0], v_step=s.meas.v_step,
                      v_tgt=target_speed(sc, t), phase=s.phase, done=s.done)


def record(ec: step_mod.EnvConsts, w: jnp.ndarray, dc: jnp.ndarray, sc: Scenario, n_steps: int, stride: int,
           pose: step_mod.Pose = step_mod.Pose(), vx=None) -> tuple[Trajectory, Measures]:
    """A recording rollout of one member: every `stride`-th step's signals (n_steps a multiple of stride).
    vx (m/s, may be traced): the start speed, as `envs.step.reset` (None: the pose's own)."""
    if n_steps % stride:
        raise ValueError(f"n_steps = {n_steps} is not a multiple of stride = {stride}")
    s0 = step_mod.reset(ec, sc, pose, vx=vx)

    def one(c, _):  # an impact spike lasts a few steps: a sample every `stride` steps can miss it
        s, peak = c
        s = step_mod.step(ec, w, dc, sc, s)
        # the applied force the step stored (what `physics.sense` reports), so no extra sensing per step
        return (s, jnp.maximum(peak, jnp.sum(s.phys.grf[..., 1], axis=-1))), None

    def chunk(s, _):
        (s, peak), _ = jax.lax.scan(one, (s, jnp.zeros(2, s.phys.qpos.dtype)), None, length=stride)
        return s, _sample(ec, sc, s, peak)

    s, traj = jax.lax.scan(chunk, s0, None, length=n_steps // stride)
    return traj, s.meas


def record_columns(ec: step_mod.EnvConsts, w: jnp.ndarray, dc: jnp.ndarray, scen: Scenario, n_steps: int,
                   stride: int, pose: step_mod.Pose = step_mod.Pose()) -> tuple[Trajectory, Measures]:
    """`record` of one member per scenario column, each started at its column's v_start.

    w (n_sc, 64) or (n_sc, n_seg, 64); dc (n_sc, 5); scen a Scenario batch (n_sc,).
    Returns a Trajectory with leading axes (n_sc, n) and the final Measures (n_sc,)."""
    if n_steps % stride:
        raise ValueError(f"n_steps = {n_steps} is not a multiple of stride = {stride}")
    if w.ndim == 3 and w.shape[1] == 1:
        w = w[:, 0]
    return jax.vmap(lambda w1, dc1, sc1: record(ec, w1, dc1, sc1, n_steps, stride, pose, vx=sc1.v_start))(w, dc, scen)
