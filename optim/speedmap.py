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
the tests, `env_speed_evaluator` (a stored K result in the real environment) for real runs.

The CMA-ES refinement of K and f together (`KFMap`, `refine_problem`, `refine`) runs through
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
    from optim import checkpoint
    checkpoint.write_json(Path(path), to_dict(smap, meta))
    return Path(path)


def load(path: str | Path) -> SpeedMap:
    p = Path(path)
    try:
        d = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: not JSON ({e})") from None
    return from_dict(d, str(p))


# ---------------------------------------------------------------- a stored result as a policy
@dataclasses.dataclass
class FinalPolicy:
    """What a result folder holds as the final controller (host side).

    kind: "w" (one speed, ConstantW), "K" or "dc" (K policy; dc: with the stored Δc);
    base: an object with `.w(v)`; dc_si (5,) SI; smap: a speed map or None; v_speeds: the speeds the
    result was made for (w: its v_tgt; K, dc: its schedules' targets); cfg: the result's Config.
    """

    kind: str
    base: Any
    dc_si: np.ndarray
    smap: SpeedMap | None
    v_speeds: tuple[float, ...]
    cfg: Any
    source: str

    @property
    def policy(self):
        """`.w(v)`: the controller's w at target speed v (at f(v) with a speed map)."""
        return self.base if self.smap is None else MappedPolicy(policy=self.base, smap=self.smap)

    def describe(self) -> dict:
        from optim import maps
        return {"result": self.source, "kind": self.kind, "speedmap": self.smap is not None,
                "dc": maps.dc_to_dict(self.dc_si, [])["dc"]}


def load_policy(result: str | Path, speedmap: str | Path | None | bool = None, dc: str | Path | None = None,
                use_dc: bool = True) -> FinalPolicy:
    """The final policy of a result folder of `neuromech run`.

    w result (one speed): best_w.json; K result: best_K.json; dc result: the K of its init.K with
    best_dc.json. speedmap: a path, None (RESULT/speedmap.json if present) or False (none);
    dc: a best_dc.json to use instead (K results); use_dc=False drops Δc. ValueError for what
    cannot be a final policy (a sweep of several speeds, a missing file).
    """
    from experiments import config as config_mod
    from experiments import runner
    from optim import maps

    res = Path(result)
    res = res.parent if res.is_file() else res
    resolved = res / "config.resolved.json"
    if not resolved.is_file():
        raise ValueError(f"{res} holds no config.resolved.json (not a result folder of `neuromech run`)")
    cfg = config_mod.validate(json.loads(resolved.read_text()), resolved)
    space, names = runner.w_table()
    dc_si = np.zeros(5, np.float32)
    if cfg.search == "w":
        if cfg.n_search != 1:
            raise ValueError(f"{res}: a w result of {cfg.n_search} speeds has no single final policy; use one "
                             "speed's folder, or a K result")
        if speedmap not in (None, False):
            raise ValueError("a speed map applies to a K policy, not to a one-speed w result")
        base, speeds, smap = ConstantW(w0=jnp.asarray(runner.load_w(res / "best_w.json"))), cfg.speeds, None
    else:
        kfile = res / "best_K.json" if cfg.search == "K" else Path(cfg.init.K)
        if not kfile.is_file():
            raise ValueError(f"{res}: the K policy file {kfile} is missing")
        base = maps.k_from_dict(json.loads(kfile.read_text()), space, names)
        speeds = tuple(sorted({v for s in cfg.schedule for v in s.v_tgt}))
        dfile = Path(dc) if dc is not None else (res / "best_dc.json" if cfg.search == "dc" else None)
        if dfile is not None and use_dc:
            dc_si = maps.dc_from_dict(json.loads(dfile.read_text()))
        if speedmap is False:
            smap = None
        elif speedmap is None:
            smap = load(res / "speedmap.json") if (res / "speedmap.json").is_file() else None
        else:
            smap = load(speedmap)
    return FinalPolicy(kind=cfg.search, base=base, dc_si=np.asarray(dc_si, np.float32), smap=smap,
                       v_speeds=tuple(speeds), cfg=cfg, source=str(res))


# ---------------------------------------------------------------- the real environment
def constant_speed_rollouts(targets: Sequence[float], *, dt: float = 5e-4, t_sim: float = 10.0,
                            settle: float = 4.0, terrain: str = "flat", seeds: Sequence[int] = (0,),
                            rough_start: float = 10.0, name: str = "speeds", backend: str | None = None):
    """(run, cfg): run(w (S, 64), dc (S, 5)) -> Measures (S, n_seeds), jitted, compiled once.

    One constant-target rollout per target speed and terrain seed (`experiments.runner.build_evaluate`
    of a one-segment config with these targets); scenario S has v_tgt = targets[S] (what Δc and the
    measures compare with); the w rows are the caller's (e.g. the K policy at f(v)). backend: the
    config's physics backend (None: the config default; pass the result's own).
    """
    from experiments import config as config_mod
    from experiments import runner

    data = {"name": name, "search": "w", "generations": 0, "v_tgt": [float(v) for v in targets], "dt": dt,
            "t_sim": t_sim, "settle": settle,
            "terrain": {"kind": terrain, "seeds": [int(s) for s in seeds], "rough_start": rough_start}}
    if backend is not None:
        data["backend"] = backend
    cfg = config_mod.validate(data, f"<{name}>")
    ev, C, _ = runner.build_evaluate(cfg)
    S = len(cfg.speeds)
    n_per = C // S

    @jax.jit
    def run(w, dc):
        wc = jnp.repeat(jnp.asarray(w, jnp.float32), n_per, axis=0)[None, :, None, :]
        dcc = jnp.repeat(jnp.asarray(dc, jnp.float32), n_per, axis=0)[None]
        m = ev(wc, dcc)
        return jax.tree.map(lambda x: x[0].reshape((S, n_per) + x.shape[2:]), m)

    return run, cfg


def steady_speed(m, th=None) -> np.ndarray:
    """(S,) mean v_avg over the seeds of each row of Measures (S, n_seeds); NaN unless every seed ran
    steadily (Eq. (2) branch success/steady under thresholds `th`)."""
    from optim import costs
    th = th or costs.Thresholds()
    branch = np.asarray(jax.vmap(jax.vmap(lambda mm: costs.branch_w(mm, th)))(m))
    v = np.asarray(m.v_avg)[..., 0].astype(np.float64)
    ok = np.all(branch <= costs.STEADY, axis=1)
    return np.where(ok, v.mean(axis=1), np.nan)


def env_speed_evaluator(result: str | Path, targets: Sequence[float] = DEFAULT_TARGETS, *, t_sim: float = 10.0,
                        settle: float = 4.0, terrain: str = "flat", seeds: Sequence[int] = (0,),
                        use_dc: bool = False, log: Callable[[str], None] | None = None):
    """(evaluate_speeds, FinalPolicy) for `calibrate` from a stored K (or dc) result.

    evaluate_speeds(v_cmd (n,)) runs w = K(v_cmd[j]) (the stored policy WITHOUT its speed map) on a
    constant-target rollout per targets[j] and seed, returns the steady speed (NaN: no steady run on
    some seed). CHOICE: Δc is left out by default (use_dc=False): the map corrects the policy's
    steady speeds, which is what Fig. 4a shows; with Δc the strategies also act on v_tgt - v_step.
    """
    from optim import costs
    fp = load_policy(result, speedmap=False, use_dc=use_dc)
    if fp.kind == "w":
        raise ValueError("a speed map needs a K policy (a K or dc result), not a one-speed w result")
    cfg = fp.cfg
    th = costs.Thresholds(d_steady_max=cfg.d_steady_max, min_steps=cfg.min_steps, t_ds_max=cfg.t_ds_max,
                          v_tol=cfg.v_tol)
    run, _ = constant_speed_rollouts(targets, dt=cfg.dt, t_sim=t_sim, settle=settle, terrain=terrain, seeds=seeds,
                                     rough_start=cfg.terrain.rough_start, name="speedmap",
                                     backend=getattr(cfg, "backend", None))
    wv = jax.jit(jax.vmap(fp.base.w))
    n = len(targets)
    dc = np.broadcast_to(fp.dc_si, (n, 5))

    def evaluate_speeds(v_cmd):
        c = np.asarray(v_cmd, np.float32).reshape(-1)
        if c.size != n:
            raise ValueError(f"this evaluator runs {n} speeds, got {c.size} commands")
        return steady_speed(run(wv(jnp.asarray(c)), dc), th)

    return evaluate_speeds, fp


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


def refine_config(cfg, hold_speeds: Sequence[float] = (2.4, 2.7, 3.0, 3.3, 3.6, 3.9), name: str | None = None):
    """A K-search config: `cfg`'s schedules (acc, dec) plus one constant "hold" schedule [v, v] per
    hold speed (same switch time), so Eq. (3) also scores the steady speed at each of them."""
    from experiments import config as config_mod
    if cfg.search == "w" or not cfg.schedule:
        raise ValueError("refinement needs a K or dc result (its schedules)")
    n_seg = len(cfg.schedule[0].v_tgt)
    t_sw = list(cfg.schedule[0].t_switch)
    holds = [{"label": f"hold{v:.2f}", "v_tgt": [float(v)] * n_seg, "t_switch": t_sw} for v in hold_speeds]
    d = cfg.model_dump(mode="json")
    d.update(name=name or f"{cfg.name}_Kf", search="K", dc=None, init={**d["init"], "dc": None},
             schedule=list(d["schedule"]) + holds)
    return config_mod.validate(d, "<refine>")


def refine_problem(fp: FinalPolicy, sc, cfg):
    """The Problem of a joint K + f search from the final policy `fp` (its K, its speed map or the
    identity, its Δc), on the scenarios `sc` of `refine_config(...)` with its weights and thresholds."""
    from optim import costs, maps
    from optim.search import Problem
    smap = fp.smap if fp.smap is not None else SpeedMap.identity()
    pm = maps.stack([KFMap(base=fp.base, smap=smap, dc=jnp.asarray(fp.dc_si))])
    th = costs.Thresholds(d_steady_max=cfg.d_steady_max, min_steps=cfg.min_steps, t_ds_max=cfg.t_ds_max,
                          v_tol=cfg.v_tol)
    return Problem(pmap=pm, sc=sc, weight=jnp.asarray(cfg.cost_weights(), jnp.float32), kind="change",
                   th=th).check()


def refine(result: str | Path, out: str | Path, *, generations: int, speedmap: str | Path | None | bool = None,
           population: int = 16, sigma0: float = 0.01,
           seed: int = 0, hold_speeds: Sequence[float] = (2.4, 2.7, 3.0, 3.3, 3.6, 3.9),
           log: Callable[[str], None] | None = None) -> dict:
    """CMA-ES over K and f together (real environment); writes out/best_K.json, out/speedmap.json."""
    from experiments import runner
    from optim import checkpoint, costs, maps
    from optim.search import Search

    fp = load_policy(result, speedmap=speedmap)
    if fp.kind == "w":
        raise ValueError("refinement needs a K or dc result")
    cfg = refine_config(fp.cfg, hold_speeds)
    evaluate, _, sc = runner.build_evaluate(cfg)
    problem = refine_problem(fp, sc, cfg)
    search = Search(problem, evaluate, population=population, sigma0=sigma0, seed=seed,
                    algorithm="Sep_CMA_ES")

    def on_gen(g, st, lg, s):
        if log is not None:
            log(f"[refine] gen {g + 1}/{generations} best {float(lg.best[0]):.4g} "
                f"best-so-far {float(lg.best_so_far[0]):.4g} ({s:.0f}s)")

    st = jax.device_get(search.run(search.init(), 0, generations, on_gen))
    km = maps.unstack(problem.pmap, 0)
    z = jnp.asarray(st.best_z[0])
    _, names = runner.w_table()
    meta = {"refined_from": fp.source, "generations": generations, "best_J": float(st.best_J[0]),
            "branch": costs.BRANCH_NAMES[int(st.best_branch[0])]}
    out = Path(out)
    checkpoint.write_atomic(out / "config.resolved.json", cfg.model_dump_json(indent=2) + "\n")
    checkpoint.write_json(out / "best_K.json", {**maps.k_to_dict(km.policy(z), names), "meta": meta})
    save(out / "speedmap.json", km.speedmap(z), meta)
    return meta
