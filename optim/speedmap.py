"""A monotone speed map f: v_tgt -> v_cmd for the K policy, w = K [1, f(v_tgt)] (paper §III-B).

The paper's K policy runs an S-shaped actual-vs-commanded speed curve (Fig. 4a, black line) and
suggests w = K [1, f(v_tgt)] with a nonlinear f. Here f is fitted so that the speed actually run
equals the wanted one: the policy is evaluated at f(v_tgt) instead of v_tgt (`MappedPolicy`).

The map. `SpeedMap(knots, values)`: piecewise-linear interpolation of strictly increasing values
at strictly increasing knots, extrapolated linearly with the end slopes. CHOICE: piecewise linear
(not a cubic) because it is monotone for any increasing values, its inverse is again a
piecewise-linear map (knots and values swapped, exact), and between 0.25 m/s knots its
interpolation error on an S-curve like Fig. 4a is about 0.01 m/s, below the 0.05 m/s target.
For fitting, the values are parametrised by an offset and log-increments,
    values[0] = y0,  values[k+1] - values[k] = exp(theta[k]),
so every parameter vector gives a strictly increasing (monotone) map by construction.

The fit (CHOICE: fit the forward relation, then invert). Measured pairs (c_i, a_i): command c_i,
speed actually run a_i. `fit_monotone` fits a monotone g ~ actual(c) with optax (adam, cosine
decay, full batch) on  mean_i (g(c_i) - a_i)^2 + smooth * sum_k (s_{k+1} - s_k)^2  (s_k the
slopes between knots: the small penalty only matters where no data constrains g and continues it
linearly there). Then f = g^{-1} exactly (`SpeedMap.inverse`), resampled at the knots and, in the
loop, at every wanted speed too (`resample`: exact there, so f(v_j) = g^{-1}(v_j) at each target).
NaN actual speeds (a fall, no steady run) are left out of the fit.

The loop (`calibrate`): f_0 = identity; evaluate a_j = actual(f_i(v_j)) at the wanted speeds v_j;
stop when every |a_j - v_j| <= tol (0.05 m/s, the Eq. (3a) threshold); otherwise add the pairs
(f_i(v_j), a_j) to all pairs measured so far, refit g, invert, repeat until the budget of
evaluations is spent. The returned map is the best one *measured* (smallest max error), never an
unevaluated one. `evaluate_speeds(v_cmd (n,)) -> v_actual (n,)` is injected: a stand-in S-curve in
the tests, `experiments.runs.policies.env_speed_evaluator` (a stored K result in the real environment)
for real runs.

The CMA-ES refinement of K and f together (`KFMap`, `refine_problem`; `experiments.runs.policies.refine`) runs through
`optim.search.Search` like the K search: z = [offset of K (2n), offset of f's (y0, theta)],
scored by Eq. (3) on the K search's acc/dec schedules plus constant-speed "hold" schedules at a few
speeds (where f matters most). JSON form: `to_dict` / `save` / `load` (named: kind, form, knots,
values, meta).
"""
from __future__ import annotations

import dataclasses
import functools
import json
import math
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from optim import checkpoint, costs, maps
from optim.search import Problem

DEFAULT_KNOTS = tuple(round(2.0 + 0.25 * k, 6) for k in range(11))  # m/s, 2.0 ... 4.5
DEFAULT_TARGETS = tuple(round(2.4 + 0.1 * k, 6) for k in range(16))  # m/s, 2.4 ... 3.9 (the K range)
TOL = 0.05  # m/s, |actual - wanted| that counts as calibrated (paper Eq. (3a) threshold)
CMD_RANGE = (1.0, 6.0)  # m/s, commands are clipped to this range (a runaway inverse near a plateau)
FIT_STEPS = 3000
FIT_LR = 0.03
FIT_SMOOTH = 1e-5
MIN_INCREMENT = 1e-6  # m/s, smallest value increment accepted from a file (strictly increasing)
FORM = ("v_cmd = piecewise-linear interpolation of (knots, values) at v_tgt, extrapolated linearly with "
        "the end slopes; knots and values strictly increasing (optim/speedmap.py)")


# ---------------------------------------------------------------- the map
@struct.dataclass
class SpeedMap:
    """Monotone piecewise-linear map: knots (m,) strictly increasing, values (m,) strictly increasing."""

    knots: jax.Array
    values: jax.Array

    @staticmethod
    def identity(knots: Sequence[float] = DEFAULT_KNOTS) -> "SpeedMap":
        k = jnp.asarray(np.asarray(knots, np.float32))
        return SpeedMap(knots=k, values=k)

    @staticmethod
    def from_params(knots, y0, theta) -> "SpeedMap":
        """values[0] = y0, increments exp(theta) (m - 1,): strictly increasing for any finite input."""
        theta = jnp.asarray(theta)
        inc = jnp.exp(theta)
        values = jnp.asarray(y0, inc.dtype) + jnp.concatenate([jnp.zeros((1,), inc.dtype), jnp.cumsum(inc)])
        return SpeedMap(knots=jnp.asarray(knots, inc.dtype), values=values)

    def params(self):
        """(y0 (), theta (m - 1,)): the inverse of `from_params`."""
        return self.values[0], jnp.log(jnp.diff(self.values))

    @property
    def n(self) -> int:
        return self.knots.shape[-1]

    def __call__(self, v):
        """f(v), any shape (m/s); linear extrapolation beyond the end knots."""
        x, y = self.knots, self.values
        v = jnp.asarray(v, y.dtype)
        i = jnp.clip(jnp.searchsorted(x, v, side="right") - 1, 0, x.shape[-1] - 2)
        x0, x1, y0, y1 = x[i], x[i + 1], y[i], y[i + 1]
        return y0 + (y1 - y0) / (x1 - x0) * (v - x0)

    def inverse(self) -> "SpeedMap":
        """The exact inverse (knots and values swapped): monotone, piecewise linear."""
        return SpeedMap(knots=self.values, values=self.knots)

    def resample(self, knots: Sequence[float]) -> "SpeedMap":
        """The map interpolated at new knots (exact there)."""
        k = jnp.asarray(np.asarray(knots, np.float32))
        return SpeedMap(knots=k, values=self(k))


def check_map(knots, values, where: str = "speed map") -> tuple[np.ndarray, np.ndarray]:
    """Validated float64 knots and values; ValueError naming `where` and the problem."""
    k, v = np.asarray(knots, np.float64).reshape(-1), np.asarray(values, np.float64).reshape(-1)
    if k.size < 2 or k.size != v.size:
        raise ValueError(f"{where}: knots and values need one length >= 2, got {k.size} and {v.size}")
    if not (np.all(np.isfinite(k)) and np.all(np.isfinite(v))):
        raise ValueError(f"{where}: knots and values must be finite")
    if np.any(np.diff(k) <= 0):
        raise ValueError(f"{where}: knots must increase strictly, got {k.tolist()}")
    if np.any(np.diff(v) < MIN_INCREMENT):
        raise ValueError(f"{where}: values must increase strictly (a monotone map), got {v.tolist()}")
    return k, v


def make(knots, values) -> SpeedMap:
    k, v = check_map(knots, values)
    return SpeedMap(knots=jnp.asarray(k, jnp.float32), values=jnp.asarray(v, jnp.float32))


# ---------------------------------------------------------------- the policy at f(v)
@struct.dataclass
class MappedPolicy:
    """w(v) = policy.w(f(v)): the K policy (`optim.maps.KPolicy`) evaluated at the mapped speed."""

    policy: Any
    smap: SpeedMap

    def w(self, v):
        return self.policy.w(self.smap(v))


@struct.dataclass
class ConstantW:
    """A w result: the same w at every speed (a one-speed w search has no policy)."""

    w0: jax.Array

    def w(self, v):
        return self.w0


@struct.dataclass
class PerSpeedW:
    """A w result of several speeds (one search each): at target v, the w found for the nearest of
    `speeds` (S,) m/s; `ws` (S, 64). Not a policy between the speeds: the lookup is for replaying
    each speed's own w (robustness), which a K policy interpolates instead."""

    speeds: jax.Array
    ws: jax.Array

    def w(self, v):
        return self.ws[jnp.argmin(jnp.abs(self.speeds - v))]


# ---------------------------------------------------------------- fitting (optax)
def fit_monotone(x, y, knots: Sequence[float] = DEFAULT_KNOTS, *, steps: int = FIT_STEPS, lr: float = FIT_LR,
                 smooth: float = FIT_SMOOTH, init: SpeedMap | None = None) -> SpeedMap:
    """Monotone g with g(x_i) ~ y_i (least squares; NaN pairs ignored), knots in the x domain.

    Start: `init` or the least-squares line (slope floored at 0.05). optax adam with cosine decay of
    the learning rate over `steps` full-batch steps, one jitted lax.scan. ValueError with fewer than
    2 finite pairs at distinct x.
    """
    x, y = np.asarray(x, np.float64).reshape(-1), np.asarray(y, np.float64).reshape(-1)
    if x.size != y.size:
        raise ValueError(f"x and y need one length, got {x.size} and {y.size}")
    ok = np.isfinite(x) & np.isfinite(y)
    if np.unique(x[ok]).size < 2:
        raise ValueError(f"need at least 2 finite pairs at distinct commands to fit, got {int(ok.sum())}")
    k = np.asarray(knots, np.float64)
    if init is None:
        slope, icpt = np.polyfit(x[ok], y[ok], 1)
        slope = max(float(slope), 0.05)
        init = SpeedMap(knots=jnp.asarray(k, jnp.float32), values=jnp.asarray(icpt + slope * k, jnp.float32))
    else:
        init = init.resample(k)
    y0, th = init.params()
    pad = -x.size % 64  # a few fixed shapes: the loop's growing data does not recompile every time
    x, y, ok = np.pad(x, (0, pad)), np.pad(y, (0, pad)), np.pad(ok, (0, pad))
    xs, ys = jnp.asarray(np.where(ok, x, 0.0), jnp.float32), jnp.asarray(np.where(ok, y, 0.0), jnp.float32)
    mask = jnp.asarray(ok, jnp.float32)
    dk = jnp.asarray(np.diff(k), jnp.float32)
    kn = jnp.asarray(k, jnp.float32)
    return _fit(kn, dk, xs, ys, mask, jnp.asarray(y0, jnp.float32), jnp.asarray(th, jnp.float32),
                int(steps), float(lr), float(smooth))


@functools.partial(jax.jit, static_argnums=(7, 8, 9))
def _fit(kn, dk, xs, ys, mask, y0, th, steps, lr, smooth):
    def loss(p):
        g = SpeedMap.from_params(kn, p["y0"], p["th"])
        r = (g(xs) - ys) * mask
        slopes = jnp.exp(p["th"]) / dk
        return jnp.sum(r * r) / jnp.sum(mask) + smooth * jnp.sum(jnp.diff(slopes) ** 2)

    opt = optax.adam(optax.cosine_decay_schedule(lr, steps, alpha=0.01))
    p0 = {"y0": y0, "th": th}

    def body(carry, _):
        p, s = carry
        grads = jax.grad(loss)(p)
        upd, s = opt.update(grads, s, p)
        return (optax.apply_updates(p, upd), s), None

    (p, _), _ = jax.lax.scan(body, (p0, opt.init(p0)), None, length=steps)
    return SpeedMap.from_params(kn, p["y0"], p["th"])


def inverse_map(g: SpeedMap, knots: Sequence[float] = DEFAULT_KNOTS) -> SpeedMap:
    """f = g^{-1} at the target knots: the speed to command so that g says `knots` is run."""
    return g.inverse().resample(knots)


# ---------------------------------------------------------------- the loop
@dataclasses.dataclass
class Iteration:
    """One evaluation of the loop: commands, actual speeds (NaN = no steady run), errors (m/s)."""

    v_tgt: list[float]
    v_cmd: list[float]
    v_actual: list[float]
    max_abs_error: float  # inf if any actual speed is NaN

    def as_dict(self) -> dict:
        f = lambda a: [x if math.isfinite(x) else None for x in a]
        return {"v_tgt": self.v_tgt, "v_cmd": self.v_cmd, "v_actual": f(self.v_actual),
                "max_abs_error": self.max_abs_error if math.isfinite(self.max_abs_error) else None}


@dataclasses.dataclass
class Calibration:
    """`smap`: the best measured f; `g`: the last fit of actual(c) (None if none was made);
    `converged`: its max error <= tol; `iterations`: every evaluation in order; `best`: its index."""

    smap: SpeedMap
    g: SpeedMap | None
    converged: bool
    iterations: list[Iteration]
    best: int
    tol: float

    def as_dict(self) -> dict:
        return {"converged": self.converged, "tol": self.tol, "best_iteration": self.best,
                "iterations": [it.as_dict() for it in self.iterations]}


def calibrate(evaluate_speeds: Callable[[np.ndarray], np.ndarray], targets: Sequence[float] = DEFAULT_TARGETS,
              *, knots: Sequence[float] = DEFAULT_KNOTS, tol: float = TOL, max_evals: int = 5,
              f0: SpeedMap | None = None, cmd_range: tuple[float, float] = CMD_RANGE,
              fit_kwargs: dict | None = None, log: Callable[[str], None] | None = None) -> Calibration:
    """Evaluate -> fit -> re-evaluate until every |actual(f(v)) - v| <= tol or `max_evals` evaluations.

    evaluate_speeds(v_cmd (n,)) -> v_actual (n,) with v_cmd[j] the command for targets[j]
    (NaN: no steady run at that command). Commands are clipped to `cmd_range`.
    """
    v = np.asarray(targets, np.float64).reshape(-1)
    if v.size < 2 or np.any(np.diff(v) <= 0):
        raise ValueError(f"targets must be >= 2 increasing speeds, got {v.tolist()}")
    if max_evals < 1:
        raise ValueError(f"max_evals must be >= 1, got {max_evals}")
    f_knots = np.union1d(np.round(np.asarray(knots, np.float64), 6), np.round(v, 6))  # f exact at every target
    f = f0 if f0 is not None else SpeedMap.identity(knots)
    X, Y, its, fs = [], [], [], []
    g = None
    for i in range(max_evals):
        c = np.clip(np.asarray(f(jnp.asarray(v, jnp.float32)), np.float64), *cmd_range)
        a = np.asarray(evaluate_speeds(c), np.float64).reshape(-1)
        if a.shape != v.shape:
            raise ValueError(f"evaluate_speeds returned {a.shape[0]} speeds for {v.size} commands")
        err = np.abs(a - v)
        mx = float(np.max(err)) if np.all(np.isfinite(a)) else math.inf
        its.append(Iteration(v.tolist(), c.tolist(), a.tolist(), mx))
        fs.append(f)
        if log is not None:
            log(f"speedmap eval {i + 1}/{max_evals}: max |actual - target| = {mx:.4f} m/s "
                f"({int(np.sum(~np.isfinite(a)))} without a steady run)")
        if mx <= tol or i == max_evals - 1:
            break
        X.extend(c.tolist())
        Y.extend(a.tolist())
        try:
            g = fit_monotone(X, Y, knots, init=g, **(fit_kwargs or {}))
        except ValueError as e:  # too few steady runs to fit: stop, report what was measured
            if log is not None:
                log(f"speedmap: cannot fit ({e}); stopping")
            break
        f = inverse_map(g, f_knots)
    best = int(np.argmin([it.max_abs_error for it in its]))
    return Calibration(smap=fs[best], g=g, converged=its[best].max_abs_error <= tol, iterations=its, best=best,
                       tol=tol)


# ---------------------------------------------------------------- JSON
def to_dict(smap: SpeedMap, meta: dict | None = None) -> dict:
    k, v = check_map(smap.knots, smap.values)
    d = {"kind": "speedmap", "form": FORM, "units": "m/s", "knots": k.tolist(), "values": v.tolist()}
    if meta:
        d["meta"] = meta
    return d


def from_dict(d: dict, where: str = "speed map") -> SpeedMap:
    if not isinstance(d, dict) or d.get("kind") != "speedmap" or "knots" not in d or "values" not in d:
        raise ValueError(f"{where}: not a speed map file (needs kind = 'speedmap', knots, values)")
    k, v = check_map(d["knots"], d["values"], where)
    return SpeedMap(knots=jnp.asarray(k, jnp.float32), values=jnp.asarray(v, jnp.float32))


def save(path: str | Path, smap: SpeedMap, meta: dict | None = None) -> Path:
    checkpoint.write_json(Path(path), to_dict(smap, meta))
    return Path(path)


def load(path: str | Path) -> SpeedMap:
    p = Path(path)
    try:
        d = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: not JSON ({e})") from None
    return from_dict(d, str(p))


# ---------------------------------------------------------------- steady speed of measured rollouts
ACCEPT = ("steady", "running")


def steady_speed(m, th=None, accept: str = "steady") -> np.ndarray:
    """(S,) mean v_avg over the seeds of each row of Measures (S, n_seeds); NaN unless every seed ran
    as `accept` asks: "steady" = Eq. (2) branch success/steady under thresholds `th`; "running" = also
    non-steady (2c), i.e. upright and without double stance, its stride-to-stride variation above
    `th.d_steady_max` (a speed is still well defined over the window; CHOICE, docs/beyond.md)."""
    if accept not in ACCEPT:
        raise ValueError(f"accept must be one of {ACCEPT}, got {accept!r}")
    th = th or costs.Thresholds()
    branch = np.asarray(jax.vmap(jax.vmap(lambda mm: costs.branch_w(mm, th)))(m))
    v = np.asarray(m.v_avg)[..., 0].astype(np.float64)
    if accept == "running":  # Eq. (2) with the steadiness test alone switched off (min_steps, t_ds stay)
        loose = dataclasses.replace(th, d_steady_max=math.inf)
        branch = np.asarray(jax.vmap(jax.vmap(lambda mm: costs.branch_w(mm, loose)))(m))
    ok = np.all(branch <= costs.STEADY, axis=1)
    return np.where(ok, v.mean(axis=1), np.nan)


# ---------------------------------------------------------------- CMA-ES over K and f together
@struct.dataclass
class KFMap:
    """z = [dK (2n), dy0, dtheta (m - 1)] -> the policy base.K + dK at f(v), f = base f shifted by dy0
    (m/s per z unit) with increments scaled by exp(dtheta); dc fixed. z = 0 gives the base exactly."""

    base: Any  # optim.maps.KPolicy
    smap: SpeedMap
    dc: jax.Array

    @property
    def n_k(self) -> int:
        return self.base.K.shape[-2] * 2

    @property
    def n_z(self) -> int:
        return self.n_k + self.smap.knots.shape[-1]

    def policy(self, z):
        return self.base.replace(K=self.base.K + z[:self.n_k].reshape(self.base.K.shape).astype(self.base.K.dtype))

    def speedmap(self, z) -> SpeedMap:
        zf = z[self.n_k:].astype(self.smap.values.dtype)
        inc = jnp.diff(self.smap.values) * jnp.exp(zf[1:])
        vals = self.smap.values[0] + zf[0] + jnp.concatenate([jnp.zeros((1,), inc.dtype), jnp.cumsum(inc)])
        return self.smap.replace(values=jnp.where(jnp.all(zf == 0), self.smap.values, vals))

    def apply(self, z, v_seg):
        pol, f = self.policy(z), self.speedmap(z)
        return jax.vmap(lambda v: pol.w(f(v)))(v_seg), self.dc


def refine_problem(base, smap: SpeedMap | None, dc, weight, th, n_members: int = 1) -> Problem:
    """The Problem of a joint K + f search around a K policy.

    base: the `optim.maps.KPolicy`; smap: its speed map (None: the identity); dc (5,) SI, the fixed
    Δc; weight (n_per,): the cost weight of each scenario; th: the `optim.costs.Thresholds`;
    n_members: ensemble members per scenario."""
    smap = smap if smap is not None else SpeedMap.identity()
    pm = maps.stack([KFMap(base=base, smap=smap, dc=jnp.asarray(dc, jnp.float32))])
    return Problem(pmap=pm, weight=jnp.asarray(weight, jnp.float32), kind="change", th=th,
                   n_members=n_members).check()
