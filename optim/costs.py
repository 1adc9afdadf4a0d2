"""The costs of the paper: J(w) of Eq. (2) and J_acc, J_dec of Eq. (3), every branch a function.

Everything here is written for ONE rollout member (the search vmaps it). Inputs are read from a
`Measures`-like object (duck-typed, `envs.measures.Measures` in the real run) with the fields

    fallen () bool, x_fall () m, t_ds () s, v_avg (n_seg,) m/s, cost_of_transport () J/(kg m),
    d_steady () 1, t_reach (n_seg,) s (absolute time the target of segment k was first reached,
    inf if never), n_steps () int (touch-downs); with the §III-C constraint on (Thresholds.v_wrong_max)
    also v_wrong (n_seg,) m/s

and a `Scenario`-like object with `v_tgt (n_seg,)` m/s, `seg_start (n_seg,)` s, `win_end (n_seg,)` s.
`t_ds` and `d_steady` may also come per window, shape (n_seg,): they are summed (value) and
max-reduced (branch selection), which is the same thing for scalars.

Branch codes (also logged per generation):
    SUCCESS   0  Eq. (3a): steady run and every window within `v_tol` of its target
    STEADY    1  Eq. (2a) / (3b)
    DOUBLE    2  Eq. (2b): a double-stance phase (walking, not running)
    NONSTEADY 3  Eq. (2c): d_steady above `d_steady_max`, or fewer than `min_steps` steps
    FALL      4  Eq. (2d): fallen, or ANY used measure non-finite (then x_fall = 0)

CHOICE: each branch's variable part is clipped to [0, SPAN] with SPAN = 0.499 c0, so the branches
never overlap: (3a) in [-c0, -c0 + SPAN], (2a)/(3b) in [0, SPAN], (2b) in [c0, c0 + SPAN], (2c) in
[2c0, 2c0 + SPAN], (2d) in [3c0 - SPAN, 3c0], for every input; the paper only assumes it ("c0 = 1e3
is large enough"). The clip binds only far outside running (e.g. x_fall > 499 m, |dv| > 4.9 m/s).
Every returned cost is finite; the worst is 3 c0 (a fall at x_fall = 0, also the penalty for
non-finite measures).
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp

C0 = 1e3  # paper Eq. (2): branch offset
C1 = 100.0  # paper Eq. (2): weight of the speed error (2a) and the double-stance time (2b)
SPAN = 0.499 * C0  # CHOICE: clip of each branch's variable part (keeps the branches ordered)
PENALTY = 3 * C0  # a fall at x_fall = 0: the cost of a non-finite rollout

SUCCESS, STEADY, DOUBLE, NONSTEADY, FALL = 0, 1, 2, 3, 4
BRANCH_NAMES = ("success", "steady", "double_stance", "non_steady", "fall")


@dataclasses.dataclass(frozen=True)
class Thresholds:
    """Branch-selection thresholds (static, hashable).

    d_steady_max: non-steady when `d_steady` exceeds this (1; envs/measures.py scales d_steady so
                  that 1 is a stride-to-stride change of about 2 cm, 0.1 m/s, 3 deg, 5 cm).
    min_steps:    non-steady when the rollout made fewer steps than this.
    t_ds_max:     s; double stance when `t_ds` exceeds this (0: any double support counts).
    v_tol:        m/s; Eq. (3) success when every |v_avg,i - v_tgt,i| < v_tol (paper: 0.05).
    v_wrong_max:  m/s; the §III-C constraint (ours; the paper asks for one): Eq. (3) success also needs
                  every `v_wrong` (how far the speed first went against the commanded change) at most
                  this, and Eq. (3b) adds c1 x the excess. inf (default): off, the paper's cost.
    limit_weight: 1/(N m); optional joint-stop term (ours, after SCONE's DofLimitMeasure): Eq. (2a),
                  (3a) and (3b) add limit_weight x the mean |stop torque| over the window
                  (`Measures.lim_mean`), so a gait that rests on its stops pays for it. 0 (default): off,
                  the paper's cost.
    grf_weight:   1/BW; optional ground-force term (ours, after SCONE's ReactionForceMeasure): Eq. (2a),
                  (3a) and (3b) add grf_weight x the mean normal force above 3 BW per leg over the window
                  (`Measures.grf_exc_mean`), so a hard foot strike pays for its spike. 0 (default): off.
    cadence_weight, cadence_target: s, 1/s; optional human-cadence term (ours, docs/human_gait.md):
                  the running branches add cadence_weight x |step_freq - cadence_target|
                  (`Measures.step_freq`, steps per second of either leg). 0 (default): off.
    lean_weight, lean_target, lean_sd_weight: 1/rad, rad, 1/rad; optional trunk terms (ours,
                  docs/human_gait.md): add lean_weight x |trunk_mean - lean_target| + lean_sd_weight x
                  trunk_sd (`Measures.trunk_mean`, `trunk_sd`: the window mean and standard deviation of
                  the trunk pitch). 0 (default): off.
    speed_weight: s/m; optional speed-hold term of Eq. (2a) only (ours, docs/human_gait.md): adds
                  speed_weight x sum |v_avg - v_tgt| on top of the paper's c1 = 100, so that a search under
                  the human-gait terms cannot buy cadence with speed. 0 (default): off.
    """

    d_steady_max: float = 0.5
    min_steps: int = 6
    t_ds_max: float = 0.0
    v_tol: float = 0.05
    v_wrong_max: float = float("inf")
    limit_weight: float = 0.0
    grf_weight: float = 0.0
    cadence_weight: float = 0.0
    cadence_target: float = 2.8
    lean_weight: float = 0.0
    lean_target: float = 0.0
    lean_sd_weight: float = 0.0
    speed_weight: float = 0.0

    @property
    def constrained(self) -> bool:
        return self.v_wrong_max != float("inf")


def _term(x):
    """The variable part of a branch, clipped to [0, SPAN] (see CHOICE above)."""
    return jnp.clip(x, 0.0, SPAN)


def _speed_error(v_avg, v_tgt):
    """sum_i |v_avg,i - v_tgt,i| (m/s) over the averaging windows."""
    return jnp.sum(jnp.abs(v_avg - v_tgt))


# ---------------------------------------------------------------- the branches, each a function
def steady_run(v_avg, v_tgt, c_e):
    """Eq. (2a): c1 |v_avg - v_tgt| + C_E.  v_avg, v_tgt (n_seg,) m/s; c_e () cost of transport."""
    return _term(C1 * _speed_error(v_avg, v_tgt) + c_e)  # paper Eq. (2a)


def double_stance(t_ds, v_avg, v_tgt):
    """Eq. (2b): c0 + c1 t_DS + |v_avg - v_tgt|.  t_ds () or (n_seg,) s."""
    return C0 + _term(C1 * jnp.sum(t_ds) + _speed_error(v_avg, v_tgt))  # paper Eq. (2b)


def non_steady(d_steady):
    """Eq. (2c): 2 c0 + d_steady."""
    return 2 * C0 + _term(jnp.sum(d_steady))  # paper Eq. (2c)


def fall(x_fall):
    """Eq. (2d): 3 c0 - x_fall.  x_fall () m, distance run before the fall."""
    return 3 * C0 - _term(x_fall)  # paper Eq. (2d)


def speed_change(dt_reach, extra=0.0):
    """Eq. (3a): -c0 + dt.  dt_reach () s, time to reach the new target(s); extra: the optional terms
    (`optional_terms`, 0 for the paper's cost)."""
    return -C0 + _term(dt_reach + extra)  # paper Eq. (3a)


def steady_windows(v_avg, v_tgt, excess=0.0, extra=0.0):
    """Eq. (3b): |v_avg,1 - v_tgt,1| + |v_avg,2 - v_tgt,2| (summed over all windows), plus c1 x the
    wrong-way `excess` (m/s, `wrong_way_excess`; 0 without the §III-C constraint), plus the optional
    terms `extra`."""
    return _term(_speed_error(v_avg, v_tgt) + C1 * excess + extra)  # paper Eq. (3b)


def wrong_way_excess(v_wrong, v_wrong_max):
    """m/s: sum_k max(0, v_wrong,k - v_wrong_max), the violation of the §III-C constraint."""
    return jnp.sum(jnp.clip(v_wrong - v_wrong_max, 0.0, None))


# ---------------------------------------------------------------- inputs, branch selection
def _finite(m):
    """() bool: every measure the costs read is finite."""
    parts = (m.x_fall, m.t_ds, m.v_avg, m.cost_of_transport, m.d_steady)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(jnp.asarray(p))) for p in parts]))


def _clean(x):
    """x with non-finite entries set to 0 (only reached through a branch that is not selected)."""
    x = jnp.asarray(x, jnp.float32)
    return jnp.where(jnp.isfinite(x), x, 0.0)


def branch_w(m, th: Thresholds = Thresholds()):
    """() int32 branch code of Eq. (2): fall, else non-steady, else double stance, else steady."""
    fell = jnp.asarray(m.fallen, bool) | ~_finite(m)
    unsteady = (jnp.max(_clean(m.d_steady)) > th.d_steady_max) | (m.n_steps < th.min_steps)
    ds = jnp.max(_clean(m.t_ds)) > th.t_ds_max
    code = jnp.where(ds, DOUBLE, STEADY)
    code = jnp.where(unsteady, NONSTEADY, code)
    return jnp.where(fell, FALL, code).astype(jnp.int32)


def branch_change(m, sc, th: Thresholds = Thresholds()):
    """() int32 branch code of Eq. (3): SUCCESS when steady and every window within v_tol."""
    b = branch_w(m, th)
    hit = jnp.all(jnp.abs(_clean(m.v_avg) - sc.v_tgt) < th.v_tol)
    hit = hit & (_excess(m, th) <= 0.0)
    return jnp.where((b == STEADY) & hit, SUCCESS, b).astype(jnp.int32)


def _excess(m, th: Thresholds):
    """Wrong-way excess of `m` (0 when the constraint is off; `m.v_wrong` is read only when on)."""
    if not th.constrained:
        return jnp.zeros((), jnp.float32)
    v = jnp.asarray(m.v_wrong, jnp.float32)
    # a non-finite excursion counts as unbounded (never success; Eq. (3b) clips it to SPAN)
    return wrong_way_excess(jnp.where(jnp.isfinite(v), v, jnp.inf), th.v_wrong_max)


def reach_time(m, sc):
    """() s: Delta t of Eq. (3a), the time to reach the target of every segment after the first.

    Delta t_k = t_reach[k] - seg_start[k] (t_reach is absolute). CHOICE: a target never reached
    (non-finite or negative Delta t) counts the whole segment (win_end[k] - seg_start[k]). For two
    segments this is the time to reach the second target, as in the paper.
    """
    t = (jnp.asarray(m.t_reach, jnp.float32) - sc.seg_start)[1:]
    dur = (sc.win_end - sc.seg_start)[1:]
    ok = jnp.isfinite(t) & (t >= 0.0)
    return jnp.sum(jnp.where(ok, t, dur))


def _fall_value(m):
    """Eq. (2d) with x_fall = 0 when any measure is non-finite."""
    x = jnp.where(_finite(m), _clean(m.x_fall), 0.0)
    return fall(x)


def _upper_branches(m, sc):
    """Eq. (2b), (2c), (2d) values (the shared tail of Eq. (2) and Eq. (3c))."""
    v_avg = _clean(m.v_avg)
    return (double_stance(_clean(m.t_ds), v_avg, sc.v_tgt), non_steady(_clean(m.d_steady)),
            _fall_value(m))


# ---------------------------------------------------------------- the costs
def joint_stop_term(m, th: Thresholds):
    """The optional joint-stop term (Thresholds.limit_weight), 0 when off (static: no trace of it)."""
    if th.limit_weight == 0.0:
        return 0.0
    return th.limit_weight * _clean(m.lim_mean)


def ground_force_term(m, th: Thresholds):
    """The optional ground-force term (Thresholds.grf_weight), 0 when off (static: no trace of it)."""
    if th.grf_weight == 0.0:
        return 0.0
    return th.grf_weight * _clean(m.grf_exc_mean)


def human_terms(m, th: Thresholds):
    """The optional cadence and trunk terms (Thresholds.cadence_weight, lean_weight, lean_sd_weight), 0 when
    all are off (static: no trace of them)."""
    out = 0.0
    if th.cadence_weight != 0.0:
        out = out + th.cadence_weight * jnp.abs(_clean(m.step_freq) - th.cadence_target)
    if th.lean_weight != 0.0:
        out = out + th.lean_weight * jnp.abs(_clean(m.trunk_mean) - th.lean_target)
    if th.lean_sd_weight != 0.0:
        out = out + th.lean_sd_weight * _clean(m.trunk_sd)
    return out


def optional_terms(m, th: Thresholds):
    """The optional terms of a running branch, (2a), (3a) and (3b): joint stops, ground force, cadence and
    trunk (0, and not traced, when every weight is 0: the paper's cost)."""
    return joint_stop_term(m, th) + ground_force_term(m, th) + human_terms(m, th)


def speed_hold_term(m, sc, th: Thresholds):
    """The optional speed-hold term of Eq. (2a) (Thresholds.speed_weight), 0 when off (static: no trace)."""
    if th.speed_weight == 0.0:
        return 0.0
    return th.speed_weight * _speed_error(_clean(m.v_avg), sc.v_tgt)


def J_w(m, sc, th: Thresholds = Thresholds()):
    """() cost of Eq. (2) for one rollout; finite for every input."""
    extra = optional_terms(m, th) + speed_hold_term(m, sc, th)
    a = steady_run(_clean(m.v_avg), sc.v_tgt, _clean(m.cost_of_transport) + extra)
    values = jnp.stack((a, a) + _upper_branches(m, sc))  # slot SUCCESS unused by Eq. (2)
    return values[branch_w(m, th)]


def J_change(m, sc, th: Thresholds = Thresholds()):
    """() cost of Eq. (3) for one speed-change rollout; (3c) is Eq. (2b-d) on all windows.

    `sc.v_tgt` holds the schedule (v_tgt,1, v_tgt,2, ...); Delta t is `reach_time`.
    """
    extra = optional_terms(m, th)
    a = speed_change(reach_time(m, sc), extra)
    b = steady_windows(_clean(m.v_avg), sc.v_tgt, _excess(m, th), extra)
    values = jnp.stack((a, b) + _upper_branches(m, sc))
    return values[branch_change(m, sc, th)]


J_acc = J_change  # paper Eq. (3) on the acceleration rollout (v_tgt = (2.4, 3.9))
J_dec = J_change  # the same equation on the deceleration rollout (v_tgt = (3.9, 2.4))


def cost_and_branch(kind: str, m, sc, th: Thresholds = Thresholds()):
    """(J (), branch ()) for one rollout; kind "w" -> Eq. (2), "change" -> Eq. (3)."""
    if kind == "w":
        return J_w(m, sc, th), branch_w(m, th)
    if kind == "change":
        return J_change(m, sc, th), branch_change(m, sc, th)
    raise ValueError(f"cost kind must be 'w' or 'change', got {kind!r}")
