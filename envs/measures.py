"""Running gait measures for the costs of paper Eq. (2) and (3), O(1) memory per rollout.

The env step reports a `StepInfo` every time step; `update` folds it into `Measures`, which lives in
the `lax.scan` carry (no trajectories are stored). Accumulation stops for good at the first fallen
step (sticky, `jnp.where`), so the static-length scan can keep running after a fall.
Definitions, units and the reasons for every CHOICE are in `docs/measures.md`.

CHOICES (constants below):
- Fall: pelvis height above the ground below it < Z_FALL = 0.6 m, or |theta| > THETA_FALL = 45 deg,
  or a non-finite state. The fallen step itself is not accumulated (its values may be NaN).
- Touch-down: a leg's true contact turns False -> True, unless it comes less than T_DEBOUNCE = 50 ms
  after that leg's last lift-off (a bounce: treated as the same stance).
- Step length: x_ankle of the touching-down leg minus x_ankle of the other leg at ITS last
  touch-down (foot-placement to foot-placement); counted only once the other leg has touched down.
- v_step: pelvis dx/dt between the last two touch-downs of either leg (paper §II-B.3).
- Window time (t_ds, t_flight): the part of [t - dt, t] inside the windows, with the contact state
  reported at t.
- d_steady: RMS of the normalised difference between successive same-leg touch-down states
  s = [z, vx, theta, x_ankle_own - x, x_ankle_other - x] inside one window, / D_STEADY_SCALE;
  D_STEADY_FEW (and the cap) when a leg has fewer than 3 touch-downs inside the windows.
- C_E = e_met / (body mass x x_fall) over the whole run; COT_NO_DISTANCE when x_fall <= X_MIN_COT.
  Whether p_met includes basal power is the env's choice (`neuromech.metabolics.total_power`).
- Scenario times are compared with a slack of TIME_EPS_FRAC x dt (float32 scenario vs step time).
- t_reach uses V_REACH_TOL = 0.05 m/s on v_step, checked every step from seg_start[k] (and at init).
- Ground force (ours; the paper's cost has none): grf_exc integrates, over the window time, each leg's
  normal ground force above GRF_CAP_BW = 3.0 body weights (human running peaks at 2.1-2.6 BW from 2 to
  5 m/s, SD 0.2, Hamner & Delp 2013 in experiments/data/human_running.json: the cap is the 4 m/s mean
  plus two SD), so a human-like force plate leaves it at 0 and a hard foot strike does not; grf_peak is
  the largest per-leg normal force inside the windows. Both read the force the integrator applied.
- Cadence and trunk (ours, for the optional human-gait terms of Eq. (2a)): step_freq = (n - 1)/(t_last -
  t_first) over the n touch-downs of either leg inside the windows (exact for a periodic gait, no
  count quantisation); trunk_mean and trunk_sd are the window-time mean and standard deviation of theta.
- v_wrong (paper §III-C, the constraint against "first the wrong way" speed changes): the largest
  excursion of v_step AGAINST the commanded change, from v_ref = v_step at the switch, while segment k
  lasts (seg_start[k] .. win_end[k]); v_step is a per-step mean, so within-step oscillation is not counted.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

from envs.scenario import Scenario
from neuromech.body import DEFAULT, G

Z_FALL = 0.6  # m, pelvis height above the ground under it; running keeps it above ~0.85 m
THETA_FALL = 45.0 * math.pi / 180.0  # rad, |trunk pitch|; running lean is ~5-15 deg
T_DEBOUNCE = 0.05  # s, a re-contact sooner than this after lift-off is a bounce, not a step
V_REACH_TOL = 0.05  # m/s, |v_step - v_tgt| that counts as reached (paper Eq. (3a) threshold)
# d_steady normalisation of s = [z, vx, theta, x_ankle_own - x, x_ankle_other - x]: a stride-to-
# stride change of this size counts as 1 (2 cm, 0.1 m/s, 3 deg, 5 cm, 5 cm).
D_STEADY_SCALE = (0.02, 0.1, 3.0 * math.pi / 180.0, 0.05, 0.05)
N_STATE = len(D_STEADY_SCALE)
D_STEADY_MIN_TD = 3  # touch-downs per leg inside the windows needed to judge steadiness
D_STEADY_FEW = 100.0  # cap of a measured d_steady; too few touch-downs give 100..200 (keeps Eq. 2c < 2d)
X_MIN_COT = 1e-3  # m, below this distance C_E is not defined
COT_NO_DISTANCE = 1e3  # J/(kg m), C_E reported when the model did not move forward
# Scenario times (float32) are compared with the step time with this slack, in units of dt, so a
# window ending at the rollout's last step is reached although t_end and n*dt differ by an ulp
# (float32 ulp at 30 s is 2e-6 s = 0.004 dt at dt = 0.5 ms).
TIME_EPS_FRAC = 0.01
GRF_CAP_BW = 3.0  # body weights, per leg: the normal force above which grf_exc counts (module CHOICES)


@struct.dataclass
class StepInfo:
    """What the env step reports each step (scalars unless noted; SI units).

      t:       s, time at the END of the step
      x:       m, pelvis (= hip) forward position
      z:       m, pelvis height above the ground under it
      vx:      m/s, pelvis forward velocity
      theta:   rad, trunk pitch, forward lean +
      contact: (2,) bool, true (undelayed) foot contact per leg (0 = right, 1 = left)
      x_ankle: (2,) m, ankle forward position per leg
      p_met:   W, total metabolic power of the 18 muscles (basal included or not, as the env decides)
      tau_lim: N m, sum over both legs' hip, knee and ankle of |passive joint-stop torque| applied
      f_n:     (2,) N, normal ground force per leg (heel + ball) the integrator applied over the step
      finite:  bool, the state is finite
    """

    t: jnp.ndarray
    x: jnp.ndarray
    z: jnp.ndarray
    vx: jnp.ndarray
    theta: jnp.ndarray
    contact: jnp.ndarray
    x_ankle: jnp.ndarray
    p_met: jnp.ndarray
    tau_lim: jnp.ndarray
    f_n: jnp.ndarray
    finite: jnp.ndarray


@struct.dataclass
class Measures:
    """Running measures of one rollout (n_seg = number of scenario segments).

    Fields (shapes, units):
      fallen:        () bool, sticky
      t_fall:        () s, time of the first fallen step (inf if none)
      t_live:        () s, time of the last step that was accumulated
      x0:            () m, pelvis x at the start
      x_live:        () m, pelvis x at the last accumulated step
      contact:       (2,) bool, raw contact at the last accumulated step
      t_lo:          (2,) s, last lift-off time per leg (-inf before any)
      n_td:          (2,) int32, touch-downs per leg
      t_td, x_td:    () s, m, time and pelvis x of the last touch-down of either leg
      x_ankle_td:    (2,) m, ankle x at each leg's last touch-down
      v_step:        () m/s, mean forward velocity over the previous step (initial vx before 2 TDs)
      step_len_last: () m, last step length (0 before the first)
      step_len_sum:  (n_seg,) m, sum of step lengths of touch-downs inside each window
      n_steps_win:   (n_seg,) int32, number of those step lengths
      x_ws:          (n_seg,) m, pelvis x at win_start (interpolated at the crossing)
      reached_ws, reached_we: (n_seg,) bool, window start / end crossed while upright
      v_avg:         (n_seg,) m/s, (x(win_end) - x(win_start)) / (win_end - win_start); 0 if not reached
      t_ds:          () s, double-stance time inside the windows
      t_flight:      () s, flight time inside the windows
      s_td:          (2, N_STATE) touch-down state of each leg's last in-window touch-down
      k_td:          (2,) int32, window index of that touch-down (-1 none)
      n_td_win:      (2,) int32, touch-downs per leg inside the windows
      d_sq_sum:      () 1, sum of squared normalised state differences
      n_d:           () int32, number of same-leg differences summed (each of N_STATE components)
      e_met:         () J, metabolic energy (integral of p_met) while upright
      lim_imp:       () N m s, integral of the joint stops' |torque| (StepInfo.tau_lim) inside the windows
      t_win:         () s, time inside the windows (for the mean stop torque)
      grf_exc:       () BW s, integral over the window time of sum_legs max(0, f_n / (m g) - GRF_CAP_BW)
      grf_peak:      () BW, the largest per-leg normal ground force of a step inside the windows
      td_first, td_last: () s, times of the first and the last touch-down (either leg) inside the windows
      th_int, th_sq_int: () rad s, rad^2 s, integrals of theta and theta^2 over the window time
      t_reach:       (n_seg,) s, first t >= seg_start[k] with |v_step - v_tgt[k]| <= V_REACH_TOL
                     (absolute time, inf if never; `dt_reach` is the same after the segment start)
      seg_start:     (n_seg,) s, copy of the scenario's segment starts (for `dt_reach`)
      v_ref:         (n_seg,) m/s, v_step when segment k started (the speed the change starts from)
      v_wrong:       (n_seg,) m/s, max over segment k of dir_k (v_ref[k] - v_step) >= 0, dir_k =
                     sign(v_tgt[k] - v_tgt[k-1]) (0 for k = 0 and for a constant target): how far the
                     speed first went the wrong way after the switch (paper §III-C special cases)
      body_mass:     kg, static
    """

    fallen: jnp.ndarray
    t_fall: jnp.ndarray
    t_live: jnp.ndarray
    x0: jnp.ndarray
    x_live: jnp.ndarray
    contact: jnp.ndarray
    t_lo: jnp.ndarray
    n_td: jnp.ndarray
    t_td: jnp.ndarray
    x_td: jnp.ndarray
    x_ankle_td: jnp.ndarray
    v_step: jnp.ndarray
    step_len_last: jnp.ndarray
    step_len_sum: jnp.ndarray
    n_steps_win: jnp.ndarray
    x_ws: jnp.ndarray
    reached_ws: jnp.ndarray
    reached_we: jnp.ndarray
    v_avg: jnp.ndarray
    t_ds: jnp.ndarray
    t_flight: jnp.ndarray
    s_td: jnp.ndarray
    k_td: jnp.ndarray
    n_td_win: jnp.ndarray
    d_sq_sum: jnp.ndarray
    n_d: jnp.ndarray
    e_met: jnp.ndarray
    lim_imp: jnp.ndarray
    t_win: jnp.ndarray
    grf_exc: jnp.ndarray
    grf_peak: jnp.ndarray
    td_first: jnp.ndarray
    td_last: jnp.ndarray
    th_int: jnp.ndarray
    th_sq_int: jnp.ndarray
    t_reach: jnp.ndarray
    seg_start: jnp.ndarray
    v_ref: jnp.ndarray
    v_wrong: jnp.ndarray
    body_mass: float = struct.field(pytree_node=False, default=DEFAULT.seg.mass)

    @property
    def x_fall(self) -> jnp.ndarray:
        """m, distance run until the fall (or until the end if no fall), from the start x."""
        return self.x_live - self.x0

    @property
    def n_steps(self) -> jnp.ndarray:
        """int32, total touch-downs of both legs."""
        return jnp.sum(self.n_td, axis=-1, dtype=jnp.int32)

    @property
    def step_len_mean(self) -> jnp.ndarray:
        """(n_seg,) m, mean step length of the touch-downs inside each window (0 if none)."""
        n = self.n_steps_win
        return jnp.where(n > 0, self.step_len_sum / jnp.maximum(n, 1).astype(self.step_len_sum.dtype), 0.0)

    @property
    def d_steady(self) -> jnp.ndarray:
        """1, steadiness (0 = perfectly periodic), capped at D_STEADY_FEW (see module CHOICES)."""
        f = self.d_sq_sum.dtype
        enough = jnp.min(self.n_td_win, axis=-1) >= D_STEADY_MIN_TD
        rms = jnp.sqrt(self.d_sq_sum / (N_STATE * jnp.maximum(self.n_d, 1)).astype(f))
        # Too few touch-downs: D_STEADY_FEW plus up to D_STEADY_FEW more the fewer there are, so a
        # model that survives standing still (200) scores worse than one that starts to run (-> 100)
        # and Eq. (2c) keeps a slope toward stepping (CHOICE, docs/measures.md).
        have = jnp.minimum(jnp.min(self.n_td_win, axis=-1), D_STEADY_MIN_TD).astype(f)
        few = D_STEADY_FEW * (2.0 - have / D_STEADY_MIN_TD)
        return jnp.where(enough, jnp.minimum(rms, D_STEADY_FEW), few)

    @property
    def lim_per_stride(self) -> jnp.ndarray:
        """N m s, joint-stop |torque| impulse per stride inside the windows (0 before a stride)."""
        strides = jnp.sum(self.n_steps_win).astype(self.lim_imp.dtype) / 2.0
        return jnp.where(strides > 0, self.lim_imp / jnp.maximum(strides, 1.0), 0.0)

    @property
    def lim_mean(self) -> jnp.ndarray:
        """N m, mean joint-stop |torque| over the window time (the optional cost term, docs/measures.md)."""
        return jnp.where(self.t_win > 0, self.lim_imp / jnp.maximum(self.t_win, 1e-9), 0.0)

    @property
    def grf_exc_mean(self) -> jnp.ndarray:
        """BW, the mean normal force above GRF_CAP_BW over the window time (the optional cost term)."""
        return jnp.where(self.t_win > 0, self.grf_exc / jnp.maximum(self.t_win, 1e-9), 0.0)

    @property
    def step_freq(self) -> jnp.ndarray:
        """1/s, steps (touch-downs of either leg) per second inside the windows; 0 below 2 touch-downs."""
        f = self.td_first.dtype
        gaps = (jnp.sum(self.n_td_win, axis=-1) - 1).astype(f)
        span = self.td_last - self.td_first
        return jnp.where((gaps > 0) & (span > 0), gaps / jnp.where(span > 0, span, 1.0), 0.0)

    @property
    def trunk_mean(self) -> jnp.ndarray:
        """rad, window-time mean trunk pitch theta (forward +); 0 before any window time."""
        return jnp.where(self.t_win > 0, self.th_int / jnp.maximum(self.t_win, 1e-9), 0.0)

    @property
    def trunk_sd(self) -> jnp.ndarray:
        """rad, window-time standard deviation of theta (the within-stride rocking; a sine of range R has
        sd R / (2 sqrt 2))."""
        mean_sq = jnp.where(self.t_win > 0, self.th_sq_int / jnp.maximum(self.t_win, 1e-9), 0.0)
        return jnp.sqrt(jnp.maximum(mean_sq - jnp.square(self.trunk_mean), 0.0))

    @property
    def dt_reach(self) -> jnp.ndarray:
        """(n_seg,) s, t_reach - seg_start: time to reach each segment's target (inf if never)."""
        return self.t_reach - self.seg_start

    @property
    def cost_of_transport(self) -> jnp.ndarray:
        """J/(kg m), C_E = e_met / (body mass x x_fall) (paper Eq. (2a))."""
        d = self.x_fall
        ok = d > X_MIN_COT
        return jnp.where(ok, self.e_met / (self.body_mass * jnp.where(ok, d, 1.0)), COT_NO_DISTANCE)


def tree_where(c: jnp.ndarray, a, b):
    """Leafwise jnp.where(c, a, b) over two pytrees of the same structure."""
    return jax.tree_util.tree_map(lambda u, v: jnp.where(c, u, v), a, b)


def _float_dtype(x) -> jnp.dtype:
    dt = jnp.asarray(x).dtype
    return dt if jnp.issubdtype(dt, jnp.floating) else jnp.dtype(jnp.float32)


def fallen(info: StepInfo) -> jnp.ndarray:
    """() bool: the model has fallen (pelvis low, trunk tipped) or its state is not finite."""
    vals = (info.x, info.z, info.vx, info.theta)
    finite = jnp.asarray(info.finite, bool) & jnp.all(jnp.stack([jnp.isfinite(v) for v in vals]))
    finite = finite & jnp.all(jnp.isfinite(info.x_ankle))
    low = info.z < Z_FALL
    tipped = jnp.abs(info.theta) > THETA_FALL
    return ~finite | low | tipped


def _td_state(info: StepInfo, f) -> jnp.ndarray:
    """(2, N_STATE) state of each leg as it would be recorded at its touch-down."""
    x = info.x
    own = info.x_ankle - x
    other = info.x_ankle[::-1] - x
    common = jnp.stack([info.z, info.vx, info.theta])
    return jnp.concatenate([jnp.broadcast_to(common, (2, 3)), jnp.stack([own, other], -1)], -1).astype(f)


def change_direction(sc: Scenario) -> jnp.ndarray:
    """(n_seg,) sign of the commanded speed change at each segment start (0 at k = 0 and if constant)."""
    v = jnp.asarray(sc.v_tgt)
    return jnp.concatenate([jnp.zeros_like(v[..., :1]), jnp.sign(v[..., 1:] - v[..., :-1])], axis=-1)


def init(info0: StepInfo, sc: Scenario, body_mass: float = DEFAULT.seg.mass) -> Measures:
    """Measures at the start of a rollout, from the state before the first step."""
    f = _float_dtype(info0.x)
    n = sc.v_tgt.shape[-1]
    i32 = jnp.int32
    t0 = jnp.asarray(info0.t, f)
    x0 = jnp.asarray(info0.x, f)
    vx0 = jnp.asarray(info0.vx, f)
    down = fallen(info0)
    ws = jnp.asarray(sc.win_start, f)
    at_ws = ~down & (ws <= t0)  # a window that starts at t0 starts at x0
    reach = ~down & (jnp.asarray(sc.seg_start, f) <= t0) & (jnp.abs(vx0 - sc.v_tgt) <= V_REACH_TOL)
    zero = jnp.zeros((), f)
    return Measures(
        fallen=down, t_fall=jnp.where(down, t0, jnp.asarray(jnp.inf, f)), t_live=t0, x0=x0, x_live=x0,
        contact=jnp.asarray(info0.contact, bool), t_lo=jnp.full((2,), -jnp.inf, f),
        n_td=jnp.zeros((2,), i32), t_td=t0, x_td=x0, x_ankle_td=jnp.asarray(info0.x_ankle, f),
        v_step=vx0, step_len_last=zero, step_len_sum=jnp.zeros((n,), f), n_steps_win=jnp.zeros((n,), i32),
        x_ws=jnp.where(at_ws, x0, 0.0).astype(f), reached_ws=at_ws, reached_we=jnp.zeros((n,), bool),
        v_avg=jnp.zeros((n,), f), t_ds=zero, t_flight=zero, s_td=jnp.zeros((2, N_STATE), f),
        k_td=jnp.full((2,), -1, i32), n_td_win=jnp.zeros((2,), i32), d_sq_sum=zero,
        n_d=jnp.zeros((), i32), e_met=zero, lim_imp=zero, t_win=zero, grf_exc=zero, grf_peak=zero,
        td_first=zero, td_last=zero, th_int=zero, th_sq_int=zero, t_reach=jnp.where(reach, t0, jnp.inf).astype(f),
        seg_start=jnp.asarray(sc.seg_start, f), v_ref=jnp.full((n,), vx0, f), v_wrong=jnp.zeros((n,), f),
        body_mass=float(body_mass))


@struct.dataclass
class _Now:
    """One step's end, in the measures' float dtype: time t (s), pelvis x (m), ankle x (2,) m, contact
    (2,) bool, dt (s), the v_avg windows ws/we (n_seg,) s, and eps, the slack of a scenario time (s)."""

    t: jnp.ndarray
    x: jnp.ndarray
    xa: jnp.ndarray
    c: jnp.ndarray
    dt: jnp.ndarray
    ws: jnp.ndarray
    we: jnp.ndarray
    eps: jnp.ndarray


def _touchdowns(m: Measures, n: _Now) -> tuple[dict, jnp.ndarray]:
    """Touch-down / lift-off edges with the bounce filter; the last touch-down's time, x and ankles."""
    rise = n.c & ~m.contact
    lift = ~n.c & m.contact
    td = rise & (n.t - m.t_lo >= T_DEBOUNCE)  # (2,)
    any_td = jnp.any(td)
    return dict(contact=n.c, t_lo=jnp.where(lift, n.t, m.t_lo), n_td=m.n_td + td.astype(jnp.int32),
                t_td=jnp.where(any_td, n.t, m.t_td), x_td=jnp.where(any_td, n.x, m.x_td),
                x_ankle_td=jnp.where(td, n.xa, m.x_ankle_td)), td


def _step_speed(m: Measures, n: _Now, td: jnp.ndarray) -> jnp.ndarray:
    """v_step: pelvis dx/dt between the last two touch-downs of either leg (paper §II-B.3)."""
    dt_td = n.t - m.t_td
    had_td = jnp.sum(m.n_td, dtype=jnp.int32) > 0
    v_new = (n.x - m.x_td) / jnp.where(dt_td > 0, dt_td, 1.0)
    return jnp.where(jnp.any(td) & had_td & (dt_td > 0), v_new, m.v_step)


def _step_length(m: Measures, n: _Now, td: jnp.ndarray) -> tuple[dict, jnp.ndarray]:
    """Step length: foot placement to the other foot's last placement; summed inside the windows.
    Also returns in_win (n_seg,): this step's end lies in window k."""
    f, i32 = m.x0.dtype, jnp.int32
    sl = n.xa - m.x_ankle_td[::-1]  # (2,)
    sl_ok = td & (m.n_td[::-1] > 0)
    n_sl = jnp.sum(sl_ok, dtype=i32)
    sl_sum = jnp.sum(jnp.where(sl_ok, sl, 0.0))
    step_len_last = jnp.where(n_sl > 0, sl_sum / jnp.maximum(n_sl, 1).astype(f), m.step_len_last)
    in_win = (n.t >= n.ws - n.eps) & (n.t <= n.we + n.eps)
    return dict(step_len_last=step_len_last, step_len_sum=m.step_len_sum + jnp.where(in_win, sl_sum, 0.0),
                n_steps_win=m.n_steps_win + jnp.where(in_win, n_sl, 0).astype(i32)), in_win


def _stance_times(m: Measures, n: _Now, w_time: jnp.ndarray) -> dict:
    """Double stance / flight: time of [t - dt, t] inside the windows (w_time, contact state at t)."""
    return dict(t_ds=m.t_ds + jnp.where(jnp.all(n.c), w_time, 0.0),
                t_flight=m.t_flight + jnp.where(~jnp.any(n.c), w_time, 0.0))


def _window_time(n: _Now) -> jnp.ndarray:
    """s, the part of [t - dt, t] inside the windows."""
    overlap = jnp.clip(jnp.minimum(n.t, n.we) - jnp.maximum(n.t - n.dt, n.ws), 0.0, None)
    return jnp.minimum(jnp.sum(overlap), n.dt)


def _joint_stops(m: Measures, info: StepInfo, w_time: jnp.ndarray) -> dict:
    """The stops' |torque| integrated over the window time w_time of the step (the applied torque)."""
    return dict(lim_imp=m.lim_imp + jnp.asarray(info.tau_lim, m.x0.dtype) * w_time, t_win=m.t_win + w_time)


def _ground_force(m: Measures, info: StepInfo, w_time: jnp.ndarray) -> dict:
    """The applied normal ground force in body weights: its excess over GRF_CAP_BW integrated over the
    window time w_time of the step, and its largest value in a step that lies in the windows."""
    bw = jnp.asarray(info.f_n, m.x0.dtype) / (m.body_mass * G)  # (2,)
    exc = jnp.sum(jnp.clip(bw - GRF_CAP_BW, 0.0, None))
    return dict(grf_exc=m.grf_exc + exc * w_time,
                grf_peak=jnp.where(w_time > 0, jnp.maximum(m.grf_peak, jnp.max(bw)), m.grf_peak))


def _cadence_trunk(m: Measures, info: StepInfo, n: _Now, td: jnp.ndarray, in_win: jnp.ndarray,
                   w_time: jnp.ndarray) -> dict:
    """The first and last in-window touch-down times (step_freq) and theta integrated over the window time."""
    rec = jnp.any(td) & jnp.any(in_win)  # the touch-downs _steadiness counts in n_td_win
    first = rec & (jnp.sum(m.n_td_win) == 0)
    th = jnp.asarray(info.theta, m.x0.dtype)
    return dict(td_first=jnp.where(first, n.t, m.td_first), td_last=jnp.where(rec, n.t, m.td_last),
                th_int=m.th_int + th * w_time, th_sq_int=m.th_sq_int + th * th * w_time)


def _window_speed(m: Measures, n: _Now) -> dict:
    """v_avg: pelvis x interpolated at the window crossings (paper Eq. (2), (3) v_avg)."""
    span = n.t - m.t_live

    def x_at(tc):
        frac = jnp.clip((tc - m.t_live) / jnp.where(span > 0, span, 1.0), 0.0, 1.0)
        return m.x_live + (n.x - m.x_live) * frac
    cross_s = ~m.reached_ws & (n.ws <= n.t + n.eps)
    x_ws = jnp.where(cross_s, x_at(n.ws), m.x_ws)
    reached_ws = m.reached_ws | cross_s
    cross_e = ~m.reached_we & reached_ws & (n.we <= n.t + n.eps)
    length = n.we - n.ws
    v_win = (x_at(n.we) - x_ws) / jnp.where(length > 0, length, 1.0)
    return dict(x_ws=x_ws, reached_ws=reached_ws, v_avg=jnp.where(cross_e & (length > 0), v_win, m.v_avg),
                reached_we=m.reached_we | cross_e)


def _steadiness(m: Measures, info: StepInfo, n: _Now, td: jnp.ndarray, in_win: jnp.ndarray) -> dict:
    """Steadiness: successive same-leg touch-down states inside one window."""
    f, i32 = m.x0.dtype, jnp.int32
    k_now = jnp.where(jnp.any(in_win), jnp.argmax(in_win), -1).astype(i32)
    rec = td & (k_now >= 0)
    s_new = _td_state(info, f)
    same = rec & (m.k_td == k_now)
    scale = jnp.asarray(D_STEADY_SCALE, f)[None, :]  # (1, N_STATE), explicit leg broadcast
    d = (s_new - m.s_td) / scale
    return dict(d_sq_sum=m.d_sq_sum + jnp.sum(jnp.where(same[:, None], d * d, 0.0)),
                n_d=m.n_d + jnp.sum(same, dtype=i32), s_td=jnp.where(rec[:, None], s_new, m.s_td),
                k_td=jnp.where(rec, k_now, m.k_td), n_td_win=m.n_td_win + rec.astype(i32))


def _speed_change(m: Measures, n: _Now, sc: Scenario, v_step: jnp.ndarray) -> dict:
    """t_reach (paper Eq. (3a)): first time after each segment start; v_ref, v_wrong (paper §III-C):
    v_ref is the step speed just before the first step that ends at or after seg_start[k]; the
    wrong-way excursion counts from that step on."""
    hit = jnp.isinf(m.t_reach) & (n.t >= sc.seg_start - n.eps) & (jnp.abs(v_step - sc.v_tgt) <= V_REACH_TOL)
    seg0 = jnp.asarray(sc.seg_start, m.x0.dtype)
    switch = (m.t_live < seg0 - n.eps) & (n.t >= seg0 - n.eps)  # m.t_live: the previous step's end
    v_ref = jnp.where(switch, m.v_step, m.v_ref)
    in_seg = (n.t >= seg0 - n.eps) & (n.t <= n.we + n.eps)
    # change_direction reads only the scenario, a loop invariant of the scan (2 elements)
    wrong = change_direction(sc).astype(m.x0.dtype) * (v_ref - v_step)
    return dict(t_reach=jnp.where(hit, n.t, m.t_reach), v_ref=v_ref,
                v_wrong=jnp.maximum(m.v_wrong, jnp.where(in_seg, wrong, 0.0)))


def update(m: Measures, info: StepInfo, sc: Scenario, dt: float) -> Measures:
    """Fold one step's `info` (state at the end of a step of length dt, s) into `m`."""
    with jax.named_scope("measures"):
        f = m.x0.dtype
        down = fallen(info)
        live = ~m.fallen & ~down
        dt = jnp.asarray(dt, f)
        n = _Now(t=jnp.asarray(info.t, f), x=jnp.asarray(info.x, f), xa=jnp.asarray(info.x_ankle, f),
                 c=jnp.asarray(info.contact, bool), dt=dt, ws=jnp.asarray(sc.win_start, f),
                 we=jnp.asarray(sc.win_end, f), eps=TIME_EPS_FRAC * dt)
        tds, td = _touchdowns(m, n)
        w_time = _window_time(n)
        v_step = _step_speed(m, n, td)
        lengths, in_win = _step_length(m, n, td)
        new = m.replace(t_live=n.t, x_live=n.x, v_step=v_step, e_met=m.e_met + jnp.asarray(info.p_met, f) * dt,
                        **tds, **lengths, **_stance_times(m, n, w_time), **_window_speed(m, n),
                        **_joint_stops(m, info, w_time), **_ground_force(m, info, w_time),
                        **_cadence_trunk(m, info, n, td, in_win, w_time),
                        **_steadiness(m, info, n, td, in_win), **_speed_change(m, n, sc, v_step))
        new = jax.tree_util.tree_map(lambda a, b: jnp.asarray(a, b.dtype), new, m)  # keep dtypes fixed
        out = tree_where(live, new, m)
        fell_now = ~m.fallen & down
        return out.replace(fallen=m.fallen | down, t_fall=jnp.where(fell_now, n.t, m.t_fall))
