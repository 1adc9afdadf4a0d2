"""A scenario: what one rollout is asked to do (target-speed schedule, averaging windows, terrain, push,
start speed).

`ScenarioSpec` is the host-side description of one rollout (what a config asks for); `make` turns it
into a `Scenario` and `stack` turns a list of them into the scenario batch of `envs.rollout.evaluate`
(one column per spec). Everything that differs between two columns (target speeds, schedule, terrain
seed and heights, push, start speed) is a field of the batch, so an ensemble of perturbed courses is
just more columns.

Scenarios are vmapped beside the population: every field is an array of fixed shape. A schedule
has `n_seg` segments; segment k starts at `seg_start[k]` (seg_start[0] = 0) and asks for
`v_tgt[k]`. The speed actually run in segment k is averaged over [win_start[k], win_end[k]].
"""
from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from neuromech import terrain as terrain_mod


V_START = 3.0  # m/s, the default running start (envs.step.Pose.vx)


@struct.dataclass
class Scenario:
    """Fields (shapes, units):
      v_tgt:     (n_seg,) m/s, target speed per segment
      seg_start: (n_seg,) s, start of each segment (seg_start[0] = 0)
      win_start: (n_seg,) s, start of the v_avg window of each segment
      win_end:   (n_seg,) s, end of the v_avg window of each segment
      terrain:   (n_knots,) m, ground height at `terrain.KNOTS_X`
      push_f:    (n_seg,) N, horizontal force on the trunk (forward +) during the push window
      push_start:(n_seg,) s, push window start per segment
      push_end:  (n_seg,) s, push window end per segment
      v_start:   () m/s, forward speed of the running start (`envs.rollout.reset`)
      pose_jitter: (2, 3) rad, added to the start pose's inner angles [hip, knee, ankle] per leg
      sensor_noise: () 1, std of the white noise on each sensor sample in units of
                 `neuromech.sensors.noise_scale` (drawn only where `EnvConsts.sensor_noise` is on)
      noise_key: (2,) uint32, the PRNG key of this column's noise (folded with the step index)
    """

    v_tgt: jnp.ndarray
    seg_start: jnp.ndarray
    win_start: jnp.ndarray
    win_end: jnp.ndarray
    terrain: jnp.ndarray
    push_f: jnp.ndarray
    push_start: jnp.ndarray
    push_end: jnp.ndarray
    v_start: jnp.ndarray
    pose_jitter: jnp.ndarray
    sensor_noise: jnp.ndarray
    noise_key: jnp.ndarray

    @property
    def n_seg(self) -> int:
        return self.v_tgt.shape[-1]


def segment_index(sc: Scenario, t: jnp.ndarray) -> jnp.ndarray:
    """() int: the last segment that has started at time t (s)."""
    return jnp.clip(jnp.sum(t >= sc.seg_start) - 1, 0, sc.n_seg - 1)


def target_speed(sc: Scenario, t: jnp.ndarray) -> jnp.ndarray:
    """v_tgt at time t (s): the target of the last segment that has started."""
    return sc.v_tgt[segment_index(sc, t)]


def push_force(sc: Scenario, t: jnp.ndarray) -> jnp.ndarray:
    """External horizontal trunk force at time t (N): sum of the active push windows."""
    on = (t >= sc.push_start) & (t < sc.push_end)
    return jnp.sum(jnp.where(on, sc.push_f, 0.0))


def make(v_tgt: Sequence[float], seg_start: Sequence[float] | None = None, *, t_end: float,
         settle: float = 4.0, rough_seed: int | None = None, rough_start: float = 10.0,
         push_f: Sequence[float] | None = None, push_start: Sequence[float] | None = None,
         push_end: Sequence[float] | None = None, v_start: float = V_START,
         rough_amp: float = terrain_mod.ROUGH_AMP, pose_jitter_deg: Sequence[float] | None = None,
         sensor_noise: float = 0.0, noise_seed: int = 0) -> Scenario:
    """Build a scenario on the host.

    v_avg windows: each segment is averaged from `settle` s after its start to its end (t_end for
    the last); a segment not longer than `settle` is averaged over its second half.
    `rough_seed=None` gives flat ground; otherwise a 10 m section of +-2 cm roughness from the seed
    starting at `rough_start` m (paper §II-C); `rough_amp` m is its height bound.
    v_start (m/s): forward speed of the running start.
    pose_jitter_deg (6,) degrees: added to the start pose's inner angles (right hip, knee, ankle, left ...).
    sensor_noise, noise_seed: std (units of `neuromech.sensors.noise_scale`) and seed of the sensor noise.
    """
    v = np.asarray(v_tgt, dtype=np.float32).reshape(-1)
    n = v.size
    starts = np.zeros(n, np.float32) if seg_start is None else np.asarray(seg_start, np.float32).reshape(-1)
    if starts.size != n or starts[0] != 0.0 or np.any(np.diff(starts) <= 0):
        raise ValueError(f"seg_start must have {n} increasing entries starting at 0, got {starts.tolist()}")
    ends = np.append(starts[1:], np.float32(t_end))
    if np.any(ends <= starts):
        raise ValueError(f"t_end = {t_end} s must be after the last segment start {float(starts[-1])} s")
    w0 = np.where(ends - starts > settle, starts + settle, 0.5 * (starts + ends)).astype(np.float32)
    h = (terrain_mod.flat() if rough_seed is None
         else terrain_mod.rough(rough_seed, x_start=rough_start, amp=rough_amp))

    def seg(vals, default):
        a = np.full(n, default, np.float32) if vals is None else np.asarray(vals, np.float32).reshape(-1)
        if a.size != n:
            raise ValueError(f"push arrays need {n} entries (one per segment), got {a.size}")
        return a

    return Scenario(v_tgt=jnp.asarray(v), seg_start=jnp.asarray(starts), win_start=jnp.asarray(w0),
                    win_end=jnp.asarray(ends), terrain=jnp.asarray(h, jnp.float32),
                    push_f=jnp.asarray(seg(push_f, 0.0)), push_start=jnp.asarray(seg(push_start, 0.0)),
                    push_end=jnp.asarray(seg(push_end, 0.0)), v_start=jnp.asarray(v_start, jnp.float32),
                    pose_jitter=jnp.asarray(_pose_jitter(pose_jitter_deg), jnp.float32),
                    sensor_noise=jnp.asarray(_noise(sensor_noise), jnp.float32),
                    noise_key=jnp.asarray(np.array([0, noise_seed], np.uint32)))


def _noise(sigma: float) -> float:
    if not (np.isfinite(sigma) and 0.0 <= sigma <= 1.0):
        raise ValueError(f"sensor_noise = {sigma!r} must lie in [0, 1] (units of sensors.noise_scale)")
    return float(sigma)


def _pose_jitter(deg: Sequence[float] | None) -> np.ndarray:
    """(2, 3) rad from 6 degrees (or None: zeros)."""
    if deg is None or len(deg) == 0:
        return np.zeros((2, 3), np.float32)
    a = np.asarray(deg, np.float64).reshape(-1)
    if a.size != 6 or not np.all(np.isfinite(a)):
        raise ValueError(f"pose_jitter_deg needs 6 finite angles (right hip, knee, ankle, left ...), got {list(deg)}")
    return (np.deg2rad(a)).reshape(2, 3).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class ScenarioSpec:
    """One rollout's scenario on the host (hashable): what a config asks of one column.

    label: a name for result files and plots; v_tgt (n_seg,) m/s per segment; seg_start (n_seg,) s;
    t_end s, the rollout's length; settle s, the v_avg window starts this long after a segment starts;
    rough_seed: None for flat ground, else the seed of the rough section starting at rough_start m,
    rough_amp m its height bound; push_f/push_start/push_end (n_seg,) N, s, s (zero-padded; () = no
    push); v_start m/s, forward speed of the running start; pose_jitter_deg (6,) degrees added to
    the start pose's inner angles (() = none); sensor_noise (units of `sensors.noise_scale`) and
    noise_seed, the white sensor noise of this column.
    """

    label: str
    v_tgt: tuple[float, ...]
    seg_start: tuple[float, ...]
    t_end: float
    settle: float
    rough_seed: int | None
    rough_start: float
    push_f: tuple[float, ...] = ()
    push_start: tuple[float, ...] = ()
    push_end: tuple[float, ...] = ()
    v_start: float = V_START
    rough_amp: float = terrain_mod.ROUGH_AMP
    pose_jitter_deg: tuple[float, ...] = ()
    sensor_noise: float = 0.0
    noise_seed: int = 0

    def make(self) -> Scenario:
        """This spec as a `Scenario` (no leading axis)."""
        return make(self.v_tgt, self.seg_start, t_end=self.t_end, settle=self.settle,
                    rough_seed=self.rough_seed, rough_start=self.rough_start, push_f=self.push_f or None,
                    push_start=self.push_start or None, push_end=self.push_end or None,
                    v_start=self.v_start, rough_amp=self.rough_amp, pose_jitter_deg=self.pose_jitter_deg or None,
                    sensor_noise=self.sensor_noise, noise_seed=self.noise_seed)


def stack(specs: Sequence[ScenarioSpec]) -> Scenario:
    """The scenario batch of `specs`: every field gains a leading axis n_sc = len(specs).

    ValueError when the specs do not share one shape (a different number of target segments)."""
    if not specs:
        raise ValueError("stack needs at least one ScenarioSpec")
    n_seg = {len(s.v_tgt) for s in specs}
    if len(n_seg) != 1:
        raise ValueError(f"scenarios of one batch need the same number of target segments, got {sorted(n_seg)}")
    return jax.tree.map(lambda *x: jnp.stack(x), *[s.make() for s in specs])
