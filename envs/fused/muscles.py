"""Scalar device functions of the fused step, part 1b: the 18 MTUs (`neuromech.muscles`): geometry, the
velocity law, the substeps, the joint torques.

Same conventions as `envs.fused.body`, whose scratch offsets they use. The muscle loops run over the
NL lanes of contiguous per-muscle rows (`body.NL`, a whole number of 4-wide float64 vectors) with no
data-dependent branch around arithmetic, so that the CPU build turns them into SIMD code
(`envs.fused.compile.INLINE_CPU` inlines the law into them); the GPU build runs the same loops in a thread.
"""
from __future__ import annotations

import math

from envs.fused.body import (
    ACT, FCE, FMTU, FSUM, LCE, LCN, LDOT, LMS, LMTU, MK_FMAX, MK_LMIN, MK_LOPT, MK_RLOPT, MK_RLSL, MK_SCALE,
    MSTIM, NL, OBA, OBL, PHI, RARM, RATE, SREF, TAU, VCE, VCN)
from envs.fused.layout import (
    C_ACT_COEF, C_MTU, C_MTU_A, C_MTU_PMAX, C_MTU_PREF, C_MTU_RHO, C_MTU_RMAX, C_MTU_S, C_MUS_EPS, C_MUS_K,
    C_MUS_LOGC, C_MUS_N, C_MUS_W, F_GUARD, MTU_FMAX, MTU_LOPT, MTU_LSLACK, MTU_VMAX)


# ------------------------------------------------------------------ muscles (neuromech.muscles)
def _arm(cf, m, j, phi, wk):
    """Moment arm r (m) and the length integral of muscle m (0..8) at joint j (`muscles._arm_and_dl`);
    sin(s (phi_ref - phi_max)) from wk[SREF] (`muscle_consts`)."""
    o = 3 * m + j
    rmax = cf[C_MTU_RMAX + o]
    s = cf[C_MTU_S + o]
    if s != 0.0:
        pm = cf[C_MTU_PMAX + o]
        r = rmax * math.cos(s * (phi - pm))
        integ = (rmax / s) * (math.sin(s * (phi - pm)) - wk[SREF + o])
    else:
        r = rmax
        integ = rmax * (phi - cf[C_MTU_PREF + o])
    return r, integ


def mtu_geometry(cf, wk):
    """l_MTU (2, 9) m into wk[LMTU] and its rate along the joint rates into wk[LDOT] (`mtu_length` and
    its jvp: d l / d phi = -a rho r); the moment arms into wk[RARM] for `joint_torques` (same angles)."""
    for leg in range(2):
        for m in range(9):
            lm = cf[C_MTU + MTU_LOPT * 9 + m] + cf[C_MTU + MTU_LSLACK * 9 + m]
            dl = 0.0
            ld = 0.0
            for j in range(3):
                o = 3 * m + j
                a = cf[C_MTU_A + o]
                if a != 0.0:
                    r, integ = _arm(cf, m, j, wk[PHI + 3 * leg + j], wk)
                    wk[RARM + 27 * leg + o] = r
                    dl += -a * cf[C_MTU_RHO + o] * integ
                    ld += -a * cf[C_MTU_RHO + o] * r * wk[RATE + 3 * leg + j]
            wk[LMTU + 9 * leg + m] = lm + dl
            wk[LDOT + 9 * leg + m] = ld


def joint_torques(cf, f_off, wk):
    """`muscles.joint_torques` of the forces wk[f_off:] (2, 9) into wk[TAU] (2, 3) N m, with the moment
    arms of `mtu_geometry` (the same angles wk[PHI])."""
    for leg in range(2):
        for j in range(3):
            t = 0.0
            for m in range(9):
                a = cf[C_MTU_A + 3 * m + j]
                if a != 0.0:
                    t += a * wk[RARM + 27 * leg + 3 * m + j] * wk[f_off + 9 * leg + m]
            wk[TAU + 3 * leg + j] = t


def _sq_pos(x):
    return x * x if x > 0.0 else 0.0


EXP_FLOOR = -40.0  # exp_neg(x) = exp(max(x, EXP_FLOOR)): f_L below e^-40 = 4e-18 changes no force (see exp_neg)


def exp_neg(x):
    """exp(x) for x <= 0 in plain arithmetic (a loop of these becomes SIMD code; a libm call does not):
    exp(x / 64) by its Taylor series to degree 14 (in Estrin's form: a short dependency chain), squared
    six times; relative error below 1e-13 on [EXP_FLOOR, 0]. Used for the force-length factor
    f_L = exp(ln c |u|^3), ln c = -3.0: the floor is reached only where |u| > (40 / 3.0)^(1/3) = 2.37
    widths, and only on the long side (l_ce >= 0.05 l_opt keeps u >= -1.7); there f_PE = u^2 >= 5.6
    exceeds A f_L (< 4.3e-18) by 1e18, and A f_L f_V F_max is below 1e-14 N per unit of f_V."""
    y = max(x, EXP_FLOOR) * (1.0 / 64.0)
    y2 = y * y
    y4 = y2 * y2
    y8 = y4 * y4
    q0 = (1.0 + y) + (1.0 / 2.0 + y * (1.0 / 6.0)) * y2
    q1 = (1.0 / 24.0 + y * (1.0 / 120.0)) + (1.0 / 720.0 + y * (1.0 / 5040.0)) * y2
    q2 = (1.0 / 40320.0 + y * (1.0 / 362880.0)) + (1.0 / 3628800.0 + y * (1.0 / 39916800.0)) * y2
    q3 = (1.0 / 479001600.0 + y * (1.0 / 6227020800.0)) + (1.0 / 87178291200.0) * y2
    p = (q0 + q1 * y4) + (q2 + q3 * y4) * y8
    p = p * p
    p = p * p
    p = p * p
    p = p * p
    p = p * p
    return p * p


def f_se(l, l_mtu, rlsl, reps):
    """`muscles.f_se` at CE length l (m) and MTU length l_mtu (m), normalised; rlsl = 1 / l_slack,
    reps = 1 / eps_ref."""
    x = ((l_mtu - l) * rlsl - 1.0) * reps
    return x * x if x > 0.0 else 0.0


def _pad(wk, off):
    """Fills the unused lanes 18..NL-1 of the row wk[off:] with muscles 0.. (finite, typical values)."""
    for k in range(18, NL):
        wk[off + k] = wk[off + k - 18]


def muscle_consts(cf, wk):
    """The per-muscle constants as rows of NL lanes in wk[MK:] (`MK_*`), so that the muscle loops run over
    k on contiguous data (SIMD lanes on the CPU) with no k % 9 and no division by a constant, and the
    geometry's constant wk[SREF]. Once per member, before its first step (`envs.fused.loop.rollout_member`)."""
    for k in range(NL):
        m = k % 9
        lopt = cf[C_MTU + MTU_LOPT * 9 + m]
        wk[MK_LOPT + k] = lopt
        wk[MK_RLOPT + k] = 1.0 / lopt
        wk[MK_RLSL + k] = 1.0 / cf[C_MTU + MTU_LSLACK * 9 + m]
        wk[MK_FMAX + k] = cf[C_MTU + MTU_FMAX * 9 + m]
        wk[MK_SCALE + k] = cf[C_MTU + MTU_VMAX * 9 + m] * lopt
        wk[MK_LMIN + k] = 0.05 * lopt
    for o in range(27):
        s = cf[C_MTU_S + o]
        wk[SREF + o] = math.sin(s * (cf[C_MTU_PREF + o] - cf[C_MTU_PMAX + o])) if s != 0.0 else 0.0


def velocity(l, l_mtu, act, rlopt, rlsl, scale, w, rw, rw2, reps, logc, K, N):
    """`muscles._velocity` of one muscle and its derivative in l_ce: (v m/s, dv/dl 1/s, f_se, f_l, f_v).

    l, l_mtu m, act 1; rlopt = 1 / l_opt, rlsl = 1 / l_slack (1/m), scale = v_max l_opt (m/s); the shape
    constants w, 1/w, 2/w, 1/eps_ref, ln c, K, N. Written without data-dependent branches (each case
    computed, one selected) and with one division per branch-free case, so that a loop over muscles
    becomes SIMD code; the same arithmetic as the JAX law up to the rounding of x / c against x (1/c)."""
    # every `x if c else y` below selects between two computed values (no branch around arithmetic)
    l_n = l * rlopt
    xse = ((l_mtu - l) * rlsl - 1.0) * reps
    xs = xse if xse > 0.0 else 0.0  # f_se = x^2 for x > 0
    fse = xs * xs
    dfse = -2.0 * xs * rlsl * reps
    u = (l_n - 1.0) * rw
    au = abs(u)
    fl = exp_neg(logc * au * au * au)
    dfl = fl * logc * 3.0 * au * u * rw * rlopt  # |u| u = |u|^2 sign(u)
    up = u if u > 0.0 else 0.0  # f_pe = u^2 for u > 0
    fpe = up * up
    dfpe = 2.0 * up * rw * rlopt
    xbe = ((1.0 - w) - l_n) * rw2
    xb = xbe if xbe > 0.0 else 0.0  # f_be = x^2 for x > 0
    fbe = xb * xb
    dfbe = -2.0 * xb * rw2 * rlopt
    den0 = act * fl + fpe
    dden0 = act * dfl + dfpe
    guard = den0 > F_GUARD
    den = den0 if guard else F_GUARD
    dden = dden0 if guard else 0.0
    rden = 1.0 / den
    fv = (fse + fbe) * rden
    dfv = ((dfse + dfbe) - fv * dden) * rden
    # inverse force-velocity: shortening (fv <= 1), lengthening (1 < fv <= N), the linear tail (fv > N)
    low = fv <= 1.0
    d1 = 1.0 + K * fv
    d2 = (N - 1.0) + 7.56 * K * (N - fv)
    d = d1 if low else d2
    rd = 1.0 / d
    inv0 = (fv - 1.0) * rd
    n2 = d2 + 7.56 * K * (fv - 1.0)
    num = (1.0 + K) if low else n2
    dinv0 = num * rd * rd
    tail = fv > N
    inv1 = 1.0 + 0.01 * (fv - N)
    inv = inv1 if tail else inv0
    dinv = 0.01 if tail else dinv0
    return inv * scale, dinv * dfv * scale, fse, fl, fv


def observe_all(cf, l_off, a_off, lm_off, wk):
    """`muscles.observe` of all muscles from l_ce wk[l_off:] m and activations wk[a_off:] at the MTU
    lengths wk[lm_off:] (rows of NL lanes, padded) into the MuscleOut rows of wk (FMTU, FCE, LCN, VCN, VCE)."""
    w = cf[C_MUS_W]
    rw, rw2, reps = 1.0 / w, 2.0 / w, 1.0 / cf[C_MUS_EPS]
    logc, K, N = cf[C_MUS_LOGC], cf[C_MUS_K], cf[C_MUS_N]
    for k in range(NL):
        l = wk[l_off + k]
        a = wk[a_off + k]
        rlopt = wk[MK_RLOPT + k]
        v, _, fse, fl, fv = velocity(l, wk[lm_off + k], a, rlopt, wk[MK_RLSL + k], wk[MK_SCALE + k],
                                     w, rw, rw2, reps, logc, K, N)
        fmax = wk[MK_FMAX + k]
        wk[FMTU + k] = fse * fmax
        wk[FCE + k] = a * fl * fv * fmax
        wk[LCN + k] = l * rlopt
        wk[VCN + k] = v * rlopt
        wk[VCE + k] = v


def observe_state(cf, l_ce, act, wk):
    """`muscles.observe` of the stored state l_ce (18,) m, act (18,) (float32 rows) at wk[LMTU]."""
    for k in range(18):
        wk[OBL + k] = l_ce[k]
        wk[OBA + k] = act[k]
    _pad(wk, OBL)
    _pad(wk, OBA)
    _pad(wk, LMTU)
    observe_all(cf, OBL, OBA, LMTU, wk)


def advance_muscles(cf, n_sub, h, stim_off, wk):
    """`physics._advance_muscles` (n_sub >= 2) or `muscles.advance` (n_sub = 1) from wk[LCE], wk[ACT]
    under the stimulations wk[stim_off:]: the activation lag exact over h/n, l_ce by the linearly implicit
    Euler step at the MTU length predicted for the substep's end. Leaves the state in wk[LCE], wk[ACT],
    the last MuscleOut in its rows and the mean tendon force in wk[FSUM]. The substeps are the outer
    loop and the NL lanes of independent muscles the inner one (SIMD on the CPU); `muscle_consts` first."""
    coef = cf[C_ACT_COEF]
    dts = h / n_sub
    w = cf[C_MUS_W]
    rw, rw2, reps = 1.0 / w, 2.0 / w, 1.0 / cf[C_MUS_EPS]
    logc, K, N = cf[C_MUS_LOGC], cf[C_MUS_K], cf[C_MUS_N]
    for k in range(18):
        wk[MSTIM + k] = wk[stim_off + k]
    for off in (MSTIM, LCE, ACT, LMTU, LDOT):
        _pad(wk, off)
    for k in range(NL):
        wk[FSUM + k] = 0.0
        wk[LMS + k] = wk[LMTU + k]
    for s in range(n_sub):
        fr = ((s + 1) * h / n_sub) if n_sub > 1 else 0.0
        for k in range(NL):
            lm = wk[LMTU + k] + fr * wk[LDOT + k]  # n_sub = 1: fr = 0, the start-of-step length (physics)
            a = wk[ACT + k]
            a = a + (wk[MSTIM + k] - a) * coef
            l = wk[LCE + k]
            rlsl = wk[MK_RLSL + k]
            v0, dvdl, _, _, _ = velocity(l, lm, a, wk[MK_RLOPT + k], rlsl, wk[MK_SCALE + k],
                                         w, rw, rw2, reps, logc, K, N)
            # min(dv/dl, 0), max(l, 0.05 l_opt) as selects that keep a NaN (jnp.minimum / maximum)
            l = l + dts * v0 / (1.0 - dts * (0.0 if dvdl >= 0.0 else dvdl))
            lmin = wk[MK_LMIN + k]
            l = lmin if l < lmin else l
            wk[LCE + k] = l
            wk[ACT + k] = a
            wk[LMS + k] = lm
            wk[FSUM + k] += f_se(l, lm, rlsl, reps) * wk[MK_FMAX + k]  # the substep's tendon force
    observe_all(cf, LCE, ACT, LMS, wk)  # the full law once, after the last substep
    rn = 1.0 / n_sub
    for k in range(NL):
        wk[FSUM + k] = wk[FSUM + k] * rn
