"""Host side of the fused backend: the constant arrays from `EnvConsts`, and moving `EnvState` batches
and `Measures` in and out of the kernel's flat rows.

Everything the kernel computes on is built here from the JAX objects themselves (the float32 arrays
the JAX step compiles in), so the two implementations read the same numbers; what the kernel does not
implement is refused here with a one-line error.
"""
from __future__ import annotations

import math

import jax
import numpy as np

from envs import measures as meas_mod
from envs.fused import layout as L
from envs.fused import meas as fmeas
from envs.fused.loop import N_ITER
from neuromech import contact, implicit, muscles, sensors
from neuromech.body import DEFAULT

_PHYS_FIELDS = ("qpos", "qvel", "l_ce", "act", "anchor", "grf", "tau_lim")


def check(ec) -> None:
    """ValueError naming what the fused kernel does not implement for these constants."""
    pc = ec.phys
    problems = []
    if pc.backend != "planar":
        problems.append(f"backend {pc.backend!r} (the fused kernel implements the planar skeleton)")
    if pc.substeps != 1:
        problems.append(f"substeps = {pc.substeps} (the fused kernel takes one plant step per dt)")
    if pc.ce_velocity != "end_state":
        problems.append(f"ce_velocity = {pc.ce_velocity!r} (the kernel's muscles report the end-state velocity)")
    if ec.sensor_noise:
        problems.append("sensor noise (its draws are JAX's PRNG)")
    if ec.ctrl.swing_alpha != "muscle":
        problems.append(f"swing_leg_angle = {ec.ctrl.swing_alpha!r} (the kernel's swing modules read the muscle "
                        "lengths; run it with backend = 'planar')")
    if np.dtype(pc.mtu.l_opt.dtype) != np.float32:
        problems.append(f"dtype {pc.mtu.l_opt.dtype} (the fused kernel stores float32 state)")
    if problems:
        raise ValueError("env.backend = 'fused' does not implement: " + "; ".join(problems))
    # the constants the kernel has compiled in must be the JAX modules' own
    same = (implicit.N_ITER == N_ITER and muscles.F_GUARD == L.F_GUARD and sensors.N_SIG == L.N_SIG
            and meas_mod.Z_FALL == fmeas.Z_FALL and meas_mod.THETA_FALL == fmeas.THETA_FALL
            and meas_mod.T_DEBOUNCE == fmeas.T_DEBOUNCE and meas_mod.V_REACH_TOL == fmeas.V_REACH_TOL
            and meas_mod.GRF_CAP_BW == fmeas.GRF_CAP_BW and meas_mod.TIME_EPS_FRAC == fmeas.TIME_EPS_FRAC
            and tuple(meas_mod.D_STEADY_SCALE) == (fmeas.SC_Z, fmeas.SC_VX, fmeas.SC_TH, fmeas.SC_OWN, fmeas.SC_OTHER))
    if not same:
        raise ValueError("envs/fused: a constant of the JAX step changed; update envs/fused/ to match")


def consts(ec) -> tuple[np.ndarray, np.ndarray]:
    """(cf float64 (N_CF,), ci int64 (N_CI,)) of the environment constants `ec`."""
    check(ec)
    pc, body = ec.phys, ec.body
    seg, mc = body.seg, pc.mtu
    cf = np.zeros(L.N_CF)
    ci = np.zeros(L.N_CI, np.int64)
    f32 = lambda x: np.asarray(x, np.float32).astype(np.float64)  # noqa: E731  (the JAX step's float32 values)
    cf[L.C_DT] = pc.dt
    cf[L.C_WEIGHT] = pc.weight
    cf[L.C_BODY_MASS] = seg.mass
    cf[L.C_G] = 9.81
    cf[L.C_SEG:L.C_SEG + 10] = [seg.hat_com, seg.l_thigh, seg.l_shank, seg.l_thigh - seg.thigh_com_from_distal,
                                seg.l_shank - seg.shank_com_from_distal, seg.foot_com_x, seg.foot_com_z,
                                seg.heel_x, seg.ball_x, seg.ankle_height]
    cf[L.C_MASS:L.C_MASS + 7] = [seg.m_hat] + [seg.m_thigh, seg.m_shank, seg.m_foot] * 2
    cf[L.C_INER:L.C_INER + 7] = [seg.i_hat] + [seg.i_thigh, seg.i_shank, seg.i_foot] * 2
    per = (mc.f_max, mc.l_opt, mc.v_max, mc.l_slack)
    for k, a in enumerate(per):
        cf[L.C_MTU + 9 * k:L.C_MTU + 9 * k + 9] = f32(a)[0]
    for off, a in ((L.C_MTU_A, mc.a), (L.C_MTU_RMAX, mc.r_max), (L.C_MTU_S, mc.s), (L.C_MTU_PMAX, mc.phi_max),
                   (L.C_MTU_PREF, mc.phi_ref), (L.C_MTU_RHO, mc.rho)):
        cf[off:off + 27] = f32(a)[0].reshape(-1)
    t = body.mtu
    for k, a in enumerate((t.mass, t.ft_frac, t.v_max, t.l_opt)):  # metabolics._mus: float32 of the table
        cf[L.C_MET + 9 * k:L.C_MET + 9 * k + 9] = f32(a)
    cf[L.C_MUS_W], cf[L.C_MUS_C], cf[L.C_MUS_N], cf[L.C_MUS_K], cf[L.C_MUS_EPS] = mc.w, mc.c, mc.N, mc.K, mc.eps_ref
    cf[L.C_MUS_LOGC] = math.log(mc.c)
    h_mus = pc.dt / pc.substeps / pc.muscle_substeps
    cf[L.C_ACT_COEF] = 1.0 - np.exp(-h_mus / mc.tau_act)
    cf[L.C_A_MIN] = mc.a_min
    cc = pc.contact
    cf[L.C_K_N], cf[L.C_V_N_MAX], cf[L.C_K_T], cf[L.C_V_T_MAX] = cc.k_n, cc.v_n_max, cc.k_t, cc.v_t_max
    cf[L.C_MU_SLIDE], cf[L.C_MU_STICK], cf[L.C_V_LIMIT], cf[L.C_B_SLIDE] = cc.mu_slide, cc.mu_stick, cc.v_limit, contact.B_SLIDE
    lo, hi = f32(pc.limits.lo), f32(pc.limits.hi)
    cf[L.C_LIM_LO:L.C_LIM_LO + 3] = np.where(np.isfinite(lo), lo, 0.0)
    cf[L.C_LIM_HI:L.C_LIM_HI + 3] = np.where(np.isfinite(hi), hi, 0.0)
    cf[L.C_LIM_HAS_LO:L.C_LIM_HAS_LO + 3] = np.isfinite(lo)
    cf[L.C_LIM_HAS_HI:L.C_LIM_HAS_HI + 3] = np.isfinite(hi)
    cf[L.C_LIM_C], cf[L.C_LIM_WMAX] = pc.limits.c, pc.limits.w_max
    cf[L.C_CTRL:L.C_CTRL + 12] = [float(np.float32(getattr(ec.ctrl, n))) for n in L.CTRL_FIELDS]
    cf[L.C_CTRL_FMAX:L.C_CTRL_FMAX + 9] = f32(ec.ctrl.f_max)
    cf[L.C_LOGC_MET] = math.log(DEFAULT.mus.c)  # metabolics.force_length: the default body's c and w
    cf[L.C_W_MET] = DEFAULT.mus.w
    ci[L.I_AFF:L.I_AFF + L.N_SIG] = np.asarray(ec.aff_steps)
    ci[L.I_EFF:L.I_EFF + 18] = np.asarray(ec.eff_steps)
    ci[L.I_N_AFF], ci[L.I_N_EFF] = ec.n_aff, ec.n_eff
    ci[L.I_N_MUS_SUB] = pc.muscle_substeps
    ci[L.I_ENERGY] = 0 if ec.energy == "umberger2003" else 1
    ci[L.I_ADD_BASAL] = int(ec.add_basal)
    return cf, ci


def _np(x):
    return np.asarray(jax.device_get(x))


def pack_state(s):
    """EnvState batch (B,) -> (SF float32 (B, N_SF), SI int32 (B, N_SI), RA float32 (B, n_aff N_SIG),
    RE float32 (B, n_eff 18), MF float32, MI int32 (B, n_meas))."""
    ps = s.phys
    B = _np(ps.qpos).shape[0]
    flat = lambda x: _np(x).reshape(B, -1)  # noqa: E731
    sf = np.concatenate([flat(ps.qpos), flat(ps.qvel), flat(ps.mus.l_ce), flat(ps.mus.act), flat(ps.con.anchor),
                         flat(ps.grf), flat(ps.tau_lim)], axis=1).astype(np.float32)
    c = s.ctrl
    si = np.concatenate([flat(ps.con.stick), flat(ps.con.touching), flat(c.stance_prev), flat(c.selected),
                         flat(c.sw1_end), flat(c.sw2_end), flat(c.sw3), flat(c.sw4), flat(s.phase), flat(s.t),
                         flat(s.done)], axis=1).astype(np.int32)
    assert sf.shape[1] == L.N_SF and si.shape[1] == L.N_SI
    mf, mi = pack_measures(s.meas, B)
    return (np.ascontiguousarray(sf), np.ascontiguousarray(si), flat(s.ring_aff).astype(np.float32).copy(),
            flat(s.ring_eff).astype(np.float32).copy(), mf, mi)


def _meas_names(m) -> set:
    return {f for f in m.__dataclass_fields__ if f != "body_mass"}


def pack_measures(m, B: int):
    names = set(n for n, _ in L.MEAS_FLOAT) | set(L.MEAS_FLOAT_SEG) | set(n for n, _ in L.MEAS_INT) | set(L.MEAS_INT_SEG)
    if _meas_names(m) != names:
        raise ValueError(f"envs/fused/layout.py: the measures differ from envs.measures.Measures: "
                         f"{sorted(_meas_names(m) ^ names)}; update the fused kernel")
    flat = lambda x: _np(x).reshape(B, -1)  # noqa: E731
    mf = np.concatenate([flat(getattr(m, n)) for n, _ in L.MEAS_FLOAT] + [flat(getattr(m, n)) for n in L.MEAS_FLOAT_SEG],
                        axis=1).astype(np.float32)
    mi = np.concatenate([flat(getattr(m, n)) for n, _ in L.MEAS_INT] + [flat(getattr(m, n)) for n in L.MEAS_INT_SEG],
                        axis=1).astype(np.int32)
    return np.ascontiguousarray(mf), np.ascontiguousarray(mi)


def unpack_measures(mf: np.ndarray, mi: np.ndarray, like, lead: tuple):
    """Measures with leading axes `lead` from the rows, shaped and typed as `like` (one member's measures)."""
    import jax.numpy as jnp
    S = np.shape(like.v_avg)[-1]
    out = {}
    for rows, fixed, per_seg in ((mf, L.MEAS_FLOAT, L.MEAS_FLOAT_SEG), (mi, L.MEAS_INT, L.MEAS_INT_SEG)):
        o = 0
        for n, k in (*fixed, *((n, S) for n in per_seg)):  # fixed widths, then one column per segment
            out[n] = rows[:, o:o + k]
            o += k
    vals = {}
    for n, a in out.items():
        ref = getattr(like, n)
        vals[n] = jnp.asarray(a.reshape(lead + np.shape(ref)).astype(np.asarray(ref).dtype))
    return type(like)(**vals, body_mass=like.body_mass)


def unpack_state(sf, si, ra, re, mf, mi, like):
    """EnvState batch (B,) from the rows, shaped and typed as the batch `like`."""
    import jax.numpy as jnp
    B = sf.shape[0]
    lp = like.phys
    cut = lambda a, o, shape, dt: jnp.asarray(a[:, o:o + int(np.prod(shape))].reshape((B,) + shape).astype(dt))  # noqa: E731
    f, i = np.float32, np.int32
    phys = lp.replace(qpos=cut(sf, L.S_Q, (9,), f), qvel=cut(sf, L.S_V, (9,), f),
                      mus=lp.mus.replace(l_ce=cut(sf, L.S_LCE, (2, 9), f), act=cut(sf, L.S_ACT, (2, 9), f)),
                      con=lp.con.replace(anchor=cut(sf, L.S_ANCHOR, (2, 2), f), stick=cut(si, L.SI_STICK, (2, 2), bool),
                                         touching=cut(si, L.SI_TOUCH, (2, 2), bool)),
                      grf=cut(sf, L.S_GRF, (2, 2, 2), f), tau_lim=cut(sf, L.S_TAU_LIM, (2, 3), f))
    ctrl = like.ctrl.replace(**{n: cut(si, getattr(L, "SI_" + k), (2,), bool) for n, k in (
        ("stance_prev", "STANCE_PREV"), ("selected", "SELECTED"), ("sw1_end", "SW1"), ("sw2_end", "SW2"),
        ("sw3", "SW3"), ("sw4", "SW4"))})
    one = jax.tree_util.tree_map(lambda x: x[0], like.meas)
    return like.replace(phys=phys, ctrl=ctrl, ring_aff=jnp.asarray(ra.reshape(np.shape(like.ring_aff))),
                        ring_eff=jnp.asarray(re.reshape(np.shape(like.ring_eff))),
                        meas=unpack_measures(mf, mi, one, (B,)), phase=cut(si, L.SI_PHASE, (2,), i),
                        t=jnp.asarray(si[:, L.SI_T].astype(i)), done=jnp.asarray(si[:, L.SI_DONE].astype(bool)))
