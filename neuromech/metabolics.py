"""Muscle metabolic power: Umberger et al. (2003) and Wang et al. (2012), per muscle, in W.

Both models are written out in `shared/reference/model_facts.md` §6 (facts §6); the muscle inputs
(fast-twitch fraction, mass = rho l_opt F_max / sigma) are facts §2.1, read from `MuscleTable`.
Every function is pure and elementwise over the (2, 9) = (leg, muscle) arrays, so it runs inside
the jitted, vmapped step unchanged.

CHOICES (also listed in `docs/measures.md`):
- C_E uses `umberger2003` (facts §6 GUESS: Song's SA11 inputs are exactly Umberger's).
- F_iso, the isometric force-length factor that scales the heat terms for l_CE > l_opt, is the
  model's own Geyer-Herr force-length law f_L = exp(ln c |(l - 1)/w|^3) (facts §2.4), so the energy
  model and the muscle model agree. NT-lib uses the Gaussian exp(-(l - 1)^2/w^2) instead; pass
  `f_iso=` to override.
- Mechanical work is -F_CE v_CE with negative (eccentric) work counted, as in the 2003 form
  (`negative_work=True`); `negative_work=False` gives the 2010 block's [-v]^+ form.
- The 1.0 W/kg floor on the total heat rate and the "no negative total" clamp are SCONE additions
  (facts §6, "SC adds"), off by default (`heat_floor=False`), so the default is the 2003 model alone.
- Basal power is not added per muscle: `total_power(p, add_basal=...)` adds `basal(body_mass)`
  = 1.2 W/kg x body mass once per body (Umberger's value, as used by SCONE). The env step decides
  through that flag; `envs.measures` integrates whatever total the step reports.
- Wang 2012: lambda (slow-twitch fraction) = 1 - ft_frac; shortening heat uses F_MTU as written in
  facts §6; its basal rate (SCONE: 1.51 W/kg) is `BASAL_WANG`, also only added by `total_power`.
"""
from __future__ import annotations

import jax.numpy as jnp

from neuromech.body import DEFAULT, MuscleShared, MuscleTable

S_AEROBIC = 1.5  # Umberger 2003: S = 1.5 for mostly aerobic activity (facts §6)
BASAL_UMBERGER = 1.2  # W/kg body mass (facts §6, SC)
BASAL_WANG = 1.51  # W/kg body mass (facts §6, SC "Wang2012")
HEAT_FLOOR = 1.0  # W/kg muscle mass, minimum total heat rate when `heat_floor=True` (facts §6, SC)


def force_length(l_ce_norm: jnp.ndarray, mus: MuscleShared = DEFAULT.mus) -> jnp.ndarray:
    """Geyer-Herr isometric force-length factor f_L(l_CE/l_opt), 1 (facts §2.4)."""
    return jnp.exp(jnp.log(mus.c) * jnp.abs((l_ce_norm - 1.0) / mus.w) ** 3)  # facts §2.4


def _mus(table: MuscleTable, like: jnp.ndarray):
    """Per-muscle constants (mass, ft_frac, v_max, l_opt) broadcast explicitly to `like`'s shape.

    Explicit broadcasting keeps the functions valid under jax_numpy_rank_promotion="raise" for
    (2, 9) as well as one-leg (9,) inputs.
    """
    like = jnp.asarray(like)
    f = jnp.result_type(like.dtype, jnp.float32)
    return tuple(jnp.broadcast_to(jnp.asarray(v, f), like.shape)
                 for v in (table.mass, table.ft_frac, table.v_max, table.l_opt))


def umberger2003(table: MuscleTable, stim: jnp.ndarray, act: jnp.ndarray, l_ce_norm: jnp.ndarray,
                 v_ce_norm: jnp.ndarray, f_ce: jnp.ndarray, *, s: float = S_AEROBIC,
                 f_iso: jnp.ndarray | None = None, negative_work: bool = True,
                 heat_floor: bool = False) -> jnp.ndarray:
    """Umberger, Gerritsen & Martin (2003) metabolic power of each muscle (facts §6).

    Args (all (2, 9) = (leg, muscle)):
      table:     MuscleTable (ft_frac, mass kg, v_max l_opt/s, l_opt m), (9,) each.
      stim:      excitation u, 1.
      act:       activation a, 1.
      l_ce_norm: l_CE / l_opt, 1.
      v_ce_norm: v_CE / l_opt in l_opt/s, positive = lengthening.
      f_ce:      contractile-element force A f_L f_V F_max, N.
      s:         aerobic scaling factor S (1.5).
      f_iso:     isometric force-length factor for l > 1; None = Geyer f_L(l_ce_norm) (CHOICE).
      negative_work: count eccentric (negative) CE work, as in the 2003 form.
      heat_floor: clamp the heat rate to >= 1 W/kg and the total to >= 0 (SCONE, off by default).
    Returns:
      (2, 9) W, metabolic power of each muscle (no basal; see `total_power`).
    """
    mass, ft, v_max, l_opt = _mus(table, l_ce_norm)
    ft_pct = 100.0 * ft  # Umberger writes FT in %
    if f_iso is None:
        f_iso = force_length(l_ce_norm)
    v = v_ce_norm
    long = l_ce_norm > 1.0

    # Excitation-activation mix: A = u if u > a, else (u + a)/2 (facts §6).
    a_mix = jnp.where(stim > act, stim, 0.5 * (stim + act))  # Umberger 2003

    # Activation-maintenance heat, W/kg; beyond l_opt only 40 % is length independent (facts §6).
    h_am = 1.28 * ft_pct + 25.0  # Umberger 2003
    a06 = jnp.power(jnp.maximum(a_mix, 0.0), 0.6)
    am = jnp.where(long, 0.4 * h_am + 0.6 * h_am * f_iso, h_am) * a06 * s  # Umberger 2003

    # Shortening / lengthening heat, W/kg. v_max,FT = v_max, v_max,ST = v_max / 2.5 (facts §6).
    v_max_st = v_max / 2.5
    alpha_s_ft = 153.0 / v_max  # Umberger 2003
    alpha_s_st = 100.0 / v_max_st  # Umberger 2003 (4 x 25 / v_max,ST)
    alpha_l = 4.0 * alpha_s_st  # Umberger 2003 lengthening coefficient
    v_sat = jnp.clip(v, -v_max_st, v_max_st)  # the ST term saturates at v_max,ST
    sh = (-alpha_s_ft * v * (ft_pct / 100.0) - alpha_s_st * v_sat * (1.0 - ft_pct / 100.0)) * a_mix**2 * s
    lh = alpha_l * v * a_mix * s  # Umberger 2003, v > 0
    sl = jnp.where(v <= 0.0, sh, lh)
    sl = jnp.where(long, sl * f_iso, sl)  # heat scaled by F_iso for l > l_opt (Umberger 2003)

    # Mechanical power of the CE per kg: -F_CE v_CE / m, v_CE in m/s (positive when shortening).
    v_ce = v * l_opt
    w_dot = -f_ce * v_ce / mass  # Umberger 2003
    if not negative_work:
        w_dot = jnp.maximum(w_dot, 0.0)  # 2010 form: only shortening work

    heat = am + sl
    if heat_floor:
        heat = jnp.maximum(heat, HEAT_FLOOR)  # SCONE: total heat >= 1 W/kg
    e_dot = heat + w_dot
    if heat_floor:
        e_dot = jnp.maximum(e_dot, 0.0)  # SCONE: no instantaneous negative total
    return e_dot * mass


def wang_g(l_ce_norm: jnp.ndarray) -> jnp.ndarray:
    """Wang 2012 maintenance length factor g(l_CE/l_opt), 1 (facts §6)."""
    l = l_ce_norm
    return jnp.where(l <= 0.5, 0.5,
                     jnp.where(l <= 1.0, l,
                               jnp.where(l <= 1.5, -2.0 * l + 3.0, 0.0)))  # Wang 2012


def wang2012(table: MuscleTable, stim: jnp.ndarray, act: jnp.ndarray, l_ce_norm: jnp.ndarray,
             v_ce: jnp.ndarray, f_ce: jnp.ndarray, f_mtu: jnp.ndarray) -> jnp.ndarray:
    """Wang, Hamner, Delp & Koltun (2012) metabolic power of each muscle (facts §6).

    Args (all (2, 9)):
      table: MuscleTable; lambda = 1 - ft_frac is the slow-twitch fraction.
      stim:  excitation u, 1.     act: activation a, 1.     l_ce_norm: l_CE/l_opt, 1.
      v_ce:  CE velocity, m/s, positive = lengthening.
      f_ce:  CE force, N.          f_mtu: MTU force, N.
    Returns:
      (2, 9) W, per muscle, no basal.
    """
    mass, ft, _, _ = _mus(table, l_ce_norm)
    lam = 1.0 - ft
    hp = 0.5 * jnp.pi
    act_heat = mass * (40.0 * lam * jnp.sin(hp * stim) + 133.0 * (1.0 - lam) * (1.0 - jnp.cos(hp * stim)))  # Wang 2012
    maint = mass * wang_g(l_ce_norm) * (74.0 * lam * jnp.sin(hp * act)
                                        + 111.0 * (1.0 - lam) * (1.0 - jnp.cos(hp * act)))  # Wang 2012
    v_sh = jnp.maximum(-v_ce, 0.0)  # shortening speed, m/s
    short = 0.25 * f_mtu * v_sh  # Wang 2012
    work = f_ce * v_sh  # Wang 2012: only positive work
    return act_heat + maint + short + work


MODELS = ("umberger2003", "wang2012")


def power(table: MuscleTable, stim: jnp.ndarray, act: jnp.ndarray, mo, model: str = "umberger2003",
          **kw) -> jnp.ndarray:
    """(2, 9) W from a `muscles.MuscleOut`-like `mo` (fields l_ce_norm, v_ce_norm, v_ce, f_ce, f_mtu,
    docs/CONTRACTS.md); `model` is static, one of MODELS; `kw` go to `umberger2003`."""
    if model == "umberger2003":
        return umberger2003(table, stim, act, mo.l_ce_norm, mo.v_ce_norm, mo.f_ce, **kw)
    if model == "wang2012":
        if kw:
            raise ValueError(f"wang2012 takes no options, got {sorted(kw)}")
        return wang2012(table, stim, act, mo.l_ce_norm, mo.v_ce, mo.f_ce, mo.f_mtu)
    raise ValueError(f"model must be one of {MODELS}, got {model!r}")


def basal(body_mass: float | jnp.ndarray, rate: float = BASAL_UMBERGER) -> jnp.ndarray:
    """Basal (resting) metabolic power of the whole body, W = rate (W/kg) x body mass (kg)."""
    return jnp.asarray(rate * body_mass)


def total_power(p_mus: jnp.ndarray, *, add_basal: bool, body_mass: float = DEFAULT.seg.mass,
                rate: float = BASAL_UMBERGER) -> jnp.ndarray:
    """Whole-body metabolic power, W: the sum over the (2, 9) muscles, plus basal if `add_basal`.

    `add_basal` is a static flag so the env step states explicitly whether the `p_met` it reports
    (and hence `Measures.e_met` and C_E) includes the resting power.
    """
    p = jnp.sum(p_mus)
    if add_basal:
        p = p + jnp.asarray(basal(body_mass, rate), p.dtype)
    return p
