"""Parameter maps: from the CMA-ES search vector z to the controller's w (64,) and the strategies' dc (5,).

Normalised coordinates. Each entry of w has bounds [lo, hi] and a log flag (`neuromech.wparams`).
Its *unit position* u in [0, 1] is linear in w (u = (w - lo) / (hi - lo)) or, for log entries, linear
in log|w| (u = log(w / lo) / log(hi / lo); lo and hi of one sign). One unit of z is the whole range,
so sigma0 = 0.05 means 5 % of every range (in log space for log entries).

- w search:   w = g(fold(u0 + z)), u0 the unit position of the initial w, so z = 0 gives the initial
  w exactly. `fold` reflects u back into [0, 1] (a triangle wave): CHOICE, mirror boundary handling
  instead of clipping, so no plateau exists outside the bounds and every w in range is reachable.
- K search (paper Eq. (1), w = K [1, v_tgt]): CHOICE, the policy is linear in the unit position,
      u_i(v) = clip(fold(K_i0) + K_i1 (v - v_ref), 0, 1),   w_i(v) = g_i(u_i(v)),
  which is exactly Eq. (1) for the linearly scaled entries inside their bounds and w = exp(a + b v)
  (sign kept) for the log-scaled gains. z (128,) is the offset from the initial K (z[2i], z[2i+1] ->
  K[i, 0], K[i, 1]). `paper_K` gives the Eq. (1) matrix in w units (value and slope at v_ref).
- dc search: dc = dc0 + z * DC_SCALE on the searched entries (others stay at dc0), SI units:
  C1-C3 N m/(m/s), C4-C5 rad/(m/s); one unit of z is DC_SCALE (10 N m/(m/s) or 10 deg/(m/s)).

Every map has `n_z` and `apply(z (n_z,), v_seg (n_seg,)) -> (w (n_seg, 64), dc (5,))`: one w per
scenario segment (the target speed changes between segments, and with it w under the K policy).
"""
from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

CHECK_RTOL = 1e-6  # relative slack of `WSpace.check` (a float32 w at a bound vs float64 bounds)
DC_NAMES = ("C1", "C2", "C3", "C4", "C5")
DC_UNITS = ("N m/(m/s)", "N m/(m/s)", "N m/(m/s)", "rad/(m/s)", "rad/(m/s)")  # SI, as envs.step takes
DC_IO_UNITS = ("N m/(m/s)", "N m/(m/s)", "N m/(m/s)", "deg/(m/s)", "deg/(m/s)")  # configs and JSON
DC_ANGLE = np.array([False, False, False, True, True])  # C4 alpha_tgt, C5 theta_tgt
DC_SCALE = np.array([10.0, 10.0, 10.0, np.deg2rad(10.0), np.deg2rad(10.0)], np.float32)  # SI per z unit


def fold(u):
    """Reflect u into [0, 1] (triangle wave of period 2, identity on [0, 1])."""
    r = jnp.mod(u, 2.0)
    return jnp.where(r > 1.0, 2.0 - r, r)


@struct.dataclass
class WSpace:
    """Bounds of w: lo, hi (n,) in w's units; log (n,) bool, True for log-scaled entries."""

    lo: jax.Array
    hi: jax.Array
    log: jax.Array

    @staticmethod
    def from_arrays(lo, hi, log, names: Sequence[str] | None = None) -> "WSpace":
        """Validated bounds; ValueError names the entry and its bad bounds."""
        lo, hi, log = (np.asarray(lo, np.float64).reshape(-1), np.asarray(hi, np.float64).reshape(-1),
                       np.asarray(log, bool).reshape(-1))
        names = list(names) if names is not None else [f"w[{i}]" for i in range(lo.size)]
        if not (lo.size == hi.size == log.size == len(names)):
            raise ValueError(f"lo, hi, log, names need one length, got {lo.size}, {hi.size}, {log.size}, "
                             f"{len(names)}")
        for i, n in enumerate(names):
            if not (np.isfinite(lo[i]) and np.isfinite(hi[i]) and lo[i] < hi[i]):
                raise ValueError(f"{n}: bounds must be finite with lo < hi, got [{lo[i]}, {hi[i]}]")
            if log[i] and not lo[i] * hi[i] > 0:
                raise ValueError(f"{n}: a log-scaled entry needs lo, hi nonzero and of one sign, got "
                                 f"[{lo[i]}, {hi[i]}]")
        return WSpace(lo=jnp.asarray(lo, jnp.float32), hi=jnp.asarray(hi, jnp.float32),
                      log=jnp.asarray(log))

    @staticmethod
    def from_wparams() -> "WSpace":
        """The bounds of `neuromech.wparams.TABLE`."""
        from neuromech import wparams
        return WSpace.from_arrays(wparams.lower(), wparams.upper(), wparams.is_log(), names=wparams.NAMES)

    @property
    def n(self) -> int:
        return self.lo.shape[-1]

    def _ends(self):
        a = jnp.where(self.log, jnp.log(jnp.abs(self.lo)), self.lo)
        b = jnp.where(self.log, jnp.log(jnp.abs(self.hi)), self.hi)
        return a, b

    def to_unit(self, w):
        """(n,) unit position of w (0 at lo, 1 at hi; linear or log). Not clipped."""
        a, b = self._ends()
        safe = jnp.where(self.log, jnp.abs(w) + (w == 0), 1.0)  # no log(0) in unselected entries
        x = jnp.where(self.log, jnp.log(safe), w)
        return (x - a) / (b - a)

    def from_unit(self, u):
        """(n,) w at unit position u (clipped to [0, 1])."""
        a, b = self._ends()
        x = a + jnp.clip(u, 0.0, 1.0) * (b - a)
        return jnp.where(self.log, jnp.sign(self.lo) * jnp.exp(jnp.where(self.log, x, 0.0)), x)

    def check(self, w, names: Sequence[str] | None = None) -> np.ndarray:
        """w as float32 numpy, clipped to the bounds after checking it lies within them up to
        CHECK_RTOL (host side, ValueError)."""
        w = np.asarray(w, np.float32).reshape(-1)
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        if w.size != lo.size:
            raise ValueError(f"w has {w.size} entries, the bounds have {lo.size}")
        slack = CHECK_RTOL * np.maximum(np.abs(lo), np.abs(hi))  # float32 vs float64 bounds
        bad = np.flatnonzero(~((w >= lo - slack) & (w <= hi + slack)))
        if bad.size:
            i = int(bad[0])
            n = names[i] if names is not None else f"w[{i}]"
            raise ValueError(f"{n} = {w[i]} lies outside its bounds [{lo[i]}, {hi[i]}] "
                             f"({bad.size} entries out of bounds)")
        return np.clip(w, lo, hi)


# ---------------------------------------------------------------- w search
@struct.dataclass
class WMap:
    """z (n,) -> w (n,) = g(fold(u0 + z)); z = 0 gives w0 exactly."""

    space: WSpace
    w0: jax.Array  # (n,) initial w
    u0: jax.Array  # (n,) its unit position

    @staticmethod
    def centred(space: WSpace, w0) -> "WMap":
        w0 = space.check(w0)
        return WMap(space=space, w0=jnp.asarray(w0), u0=space.to_unit(jnp.asarray(w0)))

    @property
    def n_z(self) -> int:
        return self.u0.shape[-1]

    def w(self, z):
        """(n,) w at search point z (n,)."""
        return jnp.where(z == 0.0, self.w0, self.space.from_unit(fold(self.u0 + z)))

    def z_of(self, w):
        """(n,) search point of w (inverse of `w` inside the bounds)."""
        return self.space.to_unit(w) - self.u0

    def apply(self, z, v_seg):
        w = self.w(z)
        return jnp.broadcast_to(w, v_seg.shape + w.shape), jnp.zeros(5, jnp.float32)


# ---------------------------------------------------------------- K policy, paper Eq. (1)
@struct.dataclass
class KPolicy:
    """w(v) of Eq. (1) in unit coordinates: u(v) = clip(fold(K[:, 0]) + K[:, 1] (v - v_ref), 0, 1).

    K (n, 2): column 0 the unit position at v_ref, column 1 its slope in 1/(m/s); v_ref () m/s.
    """

    space: WSpace
    K: jax.Array
    v_ref: jax.Array

    def w(self, v):
        """(n,) w at target speed v () m/s."""
        u = fold(self.K[:, 0]) + self.K[:, 1] * (v - self.v_ref)
        return self.space.from_unit(jnp.clip(u, 0.0, 1.0))

    def paper_K(self):
        """(n, 2) Eq. (1) in w units: w(v) ~ K[:, 0] + K[:, 1] v, tangent at v_ref (exact for linear entries)."""
        w_ref, slope = jax.jvp(self.w, (self.v_ref,), (jnp.ones_like(self.v_ref),))
        return jnp.stack([w_ref - slope * self.v_ref, slope], axis=-1)


def k_through(policy: KPolicy, v: Sequence[float], v_cmd: Sequence[float]) -> KPolicy:
    """The linear policy v -> policy.w(a + b v) whose commands a + b v[i] = v_cmd[i] (two speeds, m/s).

    K stays of the paper's form (Eq. 1, linear in v_tgt): e.g. a K that runs slow at its fast end, run at
    the commands its speed map f wants at 2.4 and 3.9 m/s (`optim.speedmap`). ValueError if a unit
    position at v_ref leaves [0, 1] (fold would reflect it) or the speeds coincide.
    """
    (v0, v1), (c0, c1) = (float(x) for x in v), (float(x) for x in v_cmd)
    if v1 == v0:
        raise ValueError(f"k_through needs two different speeds, got {v0} and {v1}")
    b = (c1 - c0) / (v1 - v0)
    a = c0 - b * v0
    K = np.asarray(policy.K, np.float64)
    ref = float(policy.v_ref)
    u_ref = np.asarray(fold(jnp.asarray(K[:, 0]))) + K[:, 1] * (a + (b - 1.0) * ref)
    if np.any(u_ref < 0.0) or np.any(u_ref > 1.0):
        raise ValueError(f"k_through: unit positions at v_ref leave [0, 1] for entries {np.flatnonzero((u_ref < 0) | (u_ref > 1)).tolist()}")
    return KPolicy(space=policy.space, K=jnp.asarray(np.stack([u_ref, b * K[:, 1]], -1), jnp.float32),
                   v_ref=policy.v_ref)


def k_from_w(space: WSpace, v_tgt: Sequence[float], ws, v_ref: float) -> KPolicy:
    """K fitted by least squares to per-speed results (v_tgt[j], ws[j] (n,)), in unit coordinates.

    One speed gives slope 0 (w constant). ValueError for empty input or a w out of bounds.
    """
    v = np.asarray(v_tgt, np.float64).reshape(-1)
    if v.size == 0:
        raise ValueError("k_from_w needs at least one (v_tgt, w) pair")
    U = np.stack([np.asarray(space.to_unit(jnp.asarray(space.check(w)))) for w in ws]).astype(np.float64)
    if U.shape[0] != v.size:
        raise ValueError(f"{v.size} speeds but {U.shape[0]} parameter vectors")
    if np.unique(v).size < 2:
        K = np.stack([U.mean(axis=0), np.zeros(U.shape[1])], axis=-1)
    else:
        A = np.stack([np.ones_like(v), v - v_ref], axis=-1)  # (m, 2)
        K = np.linalg.lstsq(A, U, rcond=None)[0].T  # (n, 2); least squares per entry
    return KPolicy(space=space, K=jnp.asarray(K, jnp.float32), v_ref=jnp.asarray(v_ref, jnp.float32))


@struct.dataclass
class KMap:
    """z (2n,) -> the policy base.K + z.reshape(n, 2); dc fixed at `dc` (5,) SI (zeros for the K search)."""

    base: KPolicy
    dc: jax.Array

    @staticmethod
    def around(base: KPolicy) -> "KMap":
        return KMap(base=base, dc=jnp.zeros(5, jnp.float32))

    @property
    def n_z(self) -> int:
        return self.base.K.shape[-2] * 2

    def policy(self, z) -> KPolicy:
        return self.base.replace(K=self.base.K + z.reshape(self.base.K.shape))

    def apply(self, z, v_seg):
        return jax.vmap(self.policy(z).w)(v_seg), self.dc


# ---------------------------------------------------------------- speed-change strategies C1..C5
def dc_from_io(dc_io) -> np.ndarray:
    """(5,) SI from config units (C4, C5 in deg/(m/s))."""
    d = np.asarray(dc_io, np.float64).reshape(5)
    return np.where(DC_ANGLE, np.deg2rad(d), d).astype(np.float32)


def dc_to_io(dc) -> np.ndarray:
    """(5,) config units (C4, C5 in deg/(m/s)) from SI."""
    d = np.asarray(dc, np.float64).reshape(5)
    return np.where(DC_ANGLE, np.rad2deg(d), d)


def dc_index(names: Sequence[str]) -> np.ndarray:
    """Indices of the named strategies ("C1".."C5"); ValueError for an unknown or repeated name."""
    bad = [n for n in names if n not in DC_NAMES]
    if bad or len(set(names)) != len(names) or not names:
        raise ValueError(f"dc strategies must be distinct names from {DC_NAMES}, got {list(names)}")
    return np.array([DC_NAMES.index(n) for n in names], np.int32)


@struct.dataclass
class DcMap:
    """z (n_sel,) -> dc (5,) = dc0 + z * DC_SCALE on the searched entries `sel`; w from a fixed policy."""

    policy: KPolicy
    dc0: jax.Array  # (5,) SI
    sel: jax.Array  # (n_sel,) int32, indices into C1..C5

    @staticmethod
    def build(policy: KPolicy, searched: Sequence[str], dc0_si=None) -> "DcMap":
        dc0 = np.zeros(5, np.float32) if dc0_si is None else np.asarray(dc0_si, np.float32).reshape(5)
        return DcMap(policy=policy, dc0=jnp.asarray(dc0), sel=jnp.asarray(dc_index(searched)))

    @property
    def n_z(self) -> int:
        return self.sel.shape[-1]

    def dc(self, z):
        """(5,) SI: C1-C3 N m/(m/s), C4-C5 rad/(m/s)."""
        return self.dc0.at[self.sel].add((z * jnp.asarray(DC_SCALE)[self.sel]).astype(self.dc0.dtype))

    def apply(self, z, v_seg):
        return jax.vmap(self.policy.w)(v_seg), self.dc(z)


def stack(maps: Sequence) -> object:
    """One map pytree with a leading search axis from equal-shaped maps (one per independent search)."""
    return jax.tree.map(lambda *x: jnp.stack(x), *maps)


def unstack(pmap, i: int):
    """The i-th map of a stacked map."""
    return jax.tree.map(lambda x: x[i], pmap)


# ---------------------------------------------------------------- named JSON forms (host side)
def k_to_dict(policy: KPolicy, names: Sequence[str]) -> dict:
    """Named JSON-ready form of a K policy: unit K (exact) and the Eq. (1) tangent in w units."""
    K = np.asarray(policy.K, np.float64)
    Kw = np.asarray(policy.paper_K(), np.float64)
    return {"kind": "K", "v_ref": float(policy.v_ref),
            "form": "u(v) = clip(fold(u_ref) + du_dv (v - v_ref), 0, 1); w = lo + u (hi - lo), or "
                    "sign(lo) exp(log|lo| + u log(hi/lo)) for log entries (optim/maps.py)",
            "params": {n: {"u_ref": float(K[i, 0]), "du_dv": float(K[i, 1]),
                           "K0": float(Kw[i, 0]), "K1": float(Kw[i, 1])} for i, n in enumerate(names)}}


def k_from_dict(d: dict, space: WSpace, names: Sequence[str]) -> KPolicy:
    """Inverse of `k_to_dict`; ValueError names missing or unknown parameters."""
    if d.get("kind") != "K" or "params" not in d or "v_ref" not in d:
        raise ValueError("not a K file: needs kind = 'K', v_ref and params")
    p = d["params"]
    missing, extra = [n for n in names if n not in p], [n for n in p if n not in names]
    if missing or extra:
        raise ValueError(f"K file parameters differ from the table: missing {missing}, unknown {extra}")
    K = np.array([[p[n]["u_ref"], p[n]["du_dv"]] for n in names], np.float32)
    return KPolicy(space=space, K=jnp.asarray(K), v_ref=jnp.asarray(float(d["v_ref"]), jnp.float32))


def dc_to_dict(dc_si, searched: Sequence[str]) -> dict:
    """Named JSON-ready form of dc (config units: C4, C5 in deg/(m/s))."""
    io = dc_to_io(dc_si)
    return {"kind": "dc", "searched": list(searched),
            "dc": {n: float(io[i]) for i, n in enumerate(DC_NAMES)},
            "units": dict(zip(DC_NAMES, DC_IO_UNITS))}


def dc_from_dict(d: dict) -> np.ndarray:
    """(5,) SI from `dc_to_dict` output."""
    if d.get("kind") != "dc" or set(d.get("dc", {})) != set(DC_NAMES):
        raise ValueError(f"not a dc file: needs kind = 'dc' and dc with keys {DC_NAMES}")
    return dc_from_io([d["dc"][n] for n in DC_NAMES])
