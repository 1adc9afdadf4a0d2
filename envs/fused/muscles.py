"""Scalar device functions of the fused step, part 1b: the 18 MTUs (`neuromech.muscles`): geometry, the
velocity law, the substeps, the joint torques.

Same conventions as `envs.fused.body`, whose scratch offsets they use. The geometry and the joint
torques are float64 on wk; the muscle law and the substeps run in float32, the JAX plant's precision, over
the NF lanes of contiguous per-muscle rows of the float32 scratch wf (`F_*` below: a whole number of
8-wide float32 AVX2 vectors) with no data-dependent branch around arithmetic, so that the CPU build turns
them into SIMD code (`envs.fused.compile.INLINE_CPU` inlines the law into them); the GPU build runs the
same loops in a thread.
"""
from __future__ import annotations

import math

import numpy as np

from envs.fused.body import ACT, FCE, FMTU, FSUM, LCE, LCN, LDOT, LMTU, PHI, RARM, RATE, SREF, TAU, VCE, VCN
from envs.fused.layout import (
    C_ACT_COEF, C_MTU, C_MTU_A, C_MTU_PMAX, C_MTU_PREF, C_MTU_RHO, C_MTU_RMAX, C_MTU_S, C_MUS_EPS, C_MUS_K,
    C_MET, C_MUS_LOGC, C_MUS_N, C_MUS_W, F_GUARD, MTU_FMAX, MTU_LOPT, MTU_LSLACK, MTU_VMAX, alloc_scratch)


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


# ------------------------------------------------------------------ the muscle law in float32 lanes
# The law runs on float32 rows of NF lanes in the member's float32 scratch wf (3 whole 8-wide AVX2 vectors;
# lanes 18.. repeat muscles 0..): the JAX plant's own precision (its state and arithmetic are float32),
# twice the lanes of float64. Every constant of the law is a float32 (`F1` ...): numba types a float
# literal as float64, and one float64 operand would widen the loop back to 4 lanes.
NF = 24
_f = alloc_scratch()
F_LMTU = _f("LMTU", NF)  # MTU length at the step's start, its rate, the stimulations
F_LDOT = _f("LDOT", NF)
F_STIM = _f("STIM", NF)
F_LCE = _f("LCE", NF)  # the state during the substeps
F_ACT = _f("ACT", NF)
F_LMS = _f("LMS", NF)  # the substep's MTU length
F_FSUM = _f("FSUM", NF)
F_FMTU = _f("FMTU", NF)  # MuscleOut of the last observe
F_FCE = _f("FCE", NF)
F_LCN = _f("LCN", NF)
F_VCN = _f("VCN", NF)
F_VCE = _f("VCE", NF)
F_MET = _f("MET", NF)  # each muscle's metabolic power (`ctrl.met_power`)
FK = _f("K", 5 * NF)  # per-muscle constants (`muscle_consts`): 1/l_opt, 1/l_slack, f_max, v_max l_opt, 0.05 l_opt
FK_RLOPT, FK_RLSL, FK_FMAX, FK_SCALE, FK_LMIN = (FK + NF * i for i in range(5))
# the metabolic table's constants per muscle (`ctrl.met_power`, Umberger 2003): mass, l_opt / mass,
# h_am = 1.28 ft% + 25, alpha_S,FT ft, alpha_S,ST (1 - ft), alpha_L, v_max,ST
FM = _f("M", 7 * NF)
FM_MASS, FM_LOPT_M, FM_HAM, FM_SFT, FM_SST, FM_AL, FM_VST = (FM + NF * i for i in range(7))
N_WF = _f.size

F0 = np.float32(0.0)
F1 = np.float32(1.0)
F2 = np.float32(2.0)
F3 = np.float32(3.0)
F_GUARD32 = np.float32(F_GUARD)
FV_K2 = np.float32(7.56)  # the lengthening branch's slope factor (muscles.inverse_fv)
FV_TAIL = np.float32(0.01)  # the slope of the linear tail beyond N
EXP_FLOOR = np.float32(-40.0)  # exp_neg(x) = exp(max(x, EXP_FLOOR)): f_L below e^-40 = 4e-18 changes no force
LOG2E = np.float32(1.0 / math.log(2.0))
LN2_HI = np.float32(0.693359375)  # ln 2 = LN2_HI + LN2_LO, LN2_HI exact in 9 bits: n LN2_HI is exact
LN2_LO = np.float32(math.log(2.0) - 0.693359375)
ROUND32 = np.float32(12582912.0)  # 1.5 * 2^23: (y + ROUND32) - ROUND32 is y rounded to an integer (|y| < 2^22)
EXP_C = tuple(np.float32(1.0 / math.factorial(i)) for i in range(8))
P2_32, P2_16, P2_8, P2_4, P2_2, P2_1 = (np.float32(2.0 ** -b) for b in (32, 16, 8, 4, 2, 1))
B32, B16, B8, B4, B2 = (np.float32(b) for b in (32, 16, 8, 4, 2))


def exp_neg(x):
    """exp(x) in float32 for x <= 0 in plain float32 arithmetic (a loop of these becomes SIMD code; a
    libm call does not): x = n ln 2 + r with n = round(x / ln 2) <= 0 and |r| <= ln 2 / 2 (the
    subtraction in two parts, exact), exp(r) by its Taylor series to degree 7 (truncation below 8e-9
    relative, under float32's rounding 6e-8), and 2^n from the 6 binary digits of -n (0 <= -n <= 58:
    products of exact powers of two, compares and selects, no bit access to the float). Within a few
    float32 ulp on [EXP_FLOOR, 0]. Used for the force-length factor f_L = exp(ln c |u|^3), ln c = -3.0:
    the floor is reached only where |u| > (40 / 3.0)^(1/3) = 2.37 widths, and only on the long side
    (l_ce >= 0.05 l_opt keeps u >= -1.7); there f_PE = u^2 >= 5.6 exceeds A f_L (< 4.3e-18) by 1e18,
    and A f_L f_V F_max is below 1e-14 N per unit of f_V."""
    x = max(x, EXP_FLOOR)
    n = (x * LOG2E + ROUND32) - ROUND32
    r = (x - n * LN2_HI) - n * LN2_LO
    r2 = r * r
    p = ((EXP_C[0] + r) + (EXP_C[2] + r * EXP_C[3]) * r2) + ((EXP_C[4] + r * EXP_C[5]) + (EXP_C[6] + r * EXP_C[7]) * r2) * (r2 * r2)
    m = -n
    t = m >= B32
    m = m - B32 if t else m
    p = p * P2_32 if t else p
    t = m >= B16
    m = m - B16 if t else m
    p = p * P2_16 if t else p
    t = m >= B8
    m = m - B8 if t else m
    p = p * P2_8 if t else p
    t = m >= B4
    m = m - B4 if t else m
    p = p * P2_4 if t else p
    t = m >= B2
    m = m - B2 if t else m
    p = p * P2_2 if t else p
    return p * P2_1 if m >= F1 else p


SQRT_HALF = np.float32(math.sqrt(0.5))
LN2 = np.float32(math.log(2.0))
P2_64, P2_64U, B64 = np.float32(2.0 ** -64), np.float32(2.0 ** 64), np.float32(64)
P2_32U, P2_16U, P2_8U, P2_4U, P2_2U, P2_1U = (np.float32(2.0 ** b) for b in (32, 16, 8, 4, 2, 1))
B1 = np.float32(1)
LOG_C = tuple(np.float32(2.0 / (2 * i + 1)) for i in range(5))


def log_pos(x):
    """ln x in float32 for normal x > 0 in plain float32 arithmetic (SIMD code in a loop, as `exp_neg`):
    x = 2^e y with y in [sqrt(1/2), sqrt(2)) by exact scalings with powers of two (compares and selects,
    no bit access to the float), ln y = 2 atanh(s), s = (y - 1) / (y + 1), |s| <= 0.172, by its series
    to s^9 (truncation below 1e-9); ln x = e ln 2 + ln y, within a few float32 ulp."""
    # x < 2^-b: x 2^b, for b = 64 ... 1 (x >= 2^-127: all of them bring x to [1/2, 1])
    t = x < P2_64
    x = x * P2_64U if t else x
    e = -B64 if t else F0
    t = x < P2_32
    x = x * P2_32U if t else x
    e = e - B32 if t else e
    t = x < P2_16
    x = x * P2_16U if t else x
    e = e - B16 if t else e
    t = x < P2_8
    x = x * P2_8U if t else x
    e = e - B8 if t else e
    t = x < P2_4
    x = x * P2_4U if t else x
    e = e - B4 if t else e
    t = x < P2_2
    x = x * P2_2U if t else x
    e = e - B2 if t else e
    t = x < P2_1
    x = x * P2_1U if t else x
    e = e - B1 if t else e
    t = x < SQRT_HALF
    x = x + x if t else x
    e = e - F1 if t else e
    s = (x - F1) / (x + F1)
    s2 = s * s
    p = LOG_C[0] + s2 * (LOG_C[1] + s2 * (LOG_C[2] + s2 * (LOG_C[3] + s2 * LOG_C[4])))
    return e * LN2 + s * p


def f_se(l, l_mtu, rlsl, reps):
    """`muscles.f_se` at CE length l (m) and MTU length l_mtu (m), normalised; rlsl = 1 / l_slack,
    reps = 1 / eps_ref (float32)."""
    x = ((l_mtu - l) * rlsl - F1) * reps
    return x * x if x > F0 else F0


def _pad(wf, off):
    """Fills the unused lanes 18..NF-1 of the row wf[off:] with muscles 0.. (finite, typical values)."""
    for k in range(18, NF):
        wf[off + k] = wf[off + k - 18]


def muscle_consts(cf, wk, wf):
    """The per-muscle constants as float32 rows of NF lanes in wf[FK:], wf[FM:] (`FK_*`, `FM_*`), so that the muscle loops
    run over k on contiguous data (SIMD lanes on the CPU) with no k % 9 and no division by a constant,
    and the geometry's constant wk[SREF]. Once per member, before its first step
    (`envs.fused.loop.rollout_member`)."""
    for k in range(NF):
        m = k % 9
        lopt = cf[C_MTU + MTU_LOPT * 9 + m]
        wf[FK_RLOPT + k] = 1.0 / lopt
        wf[FK_RLSL + k] = 1.0 / cf[C_MTU + MTU_LSLACK * 9 + m]
        wf[FK_FMAX + k] = cf[C_MTU + MTU_FMAX * 9 + m]
        wf[FK_SCALE + k] = cf[C_MTU + MTU_VMAX * 9 + m] * lopt
        wf[FK_LMIN + k] = 0.05 * lopt
        mass = cf[C_MET + m]
        ft = cf[C_MET + 9 + m]
        v_max = cf[C_MET + 18 + m]
        v_max_st = v_max / 2.5
        alpha_s_st = 100.0 / v_max_st
        wf[FM_MASS + k] = mass
        wf[FM_LOPT_M + k] = cf[C_MET + 27 + m] / mass
        wf[FM_HAM + k] = 1.28 * (100.0 * ft) + 25.0
        wf[FM_SFT + k] = (153.0 / v_max) * ft
        wf[FM_SST + k] = alpha_s_st * (1.0 - ft)
        wf[FM_AL + k] = 4.0 * alpha_s_st
        wf[FM_VST + k] = v_max_st
    for o in range(27):
        s = cf[C_MTU_S + o]
        wk[SREF + o] = math.sin(s * (cf[C_MTU_PREF + o] - cf[C_MTU_PMAX + o])) if s != 0.0 else 0.0


def velocity(l, l_mtu, act, rlopt, rlsl, scale, w, rw, rw2, reps, logc, K, N):
    """`muscles._velocity` of one muscle and its derivative in l_ce: (v m/s, dv/dl 1/s, f_se, f_l, f_v),
    every argument and result float32.

    l, l_mtu m, act 1; rlopt = 1 / l_opt, rlsl = 1 / l_slack (1/m), scale = v_max l_opt (m/s); the shape
    constants w, 1/w, 2/w, 1/eps_ref, ln c, K, N. Written without data-dependent branches (each case
    computed, one selected) and with one division per branch-free case, so that a loop over muscles
    becomes SIMD code; the same arithmetic as the JAX law up to the rounding of x / c against x (1/c)."""
    # every `x if c else y` below selects between two computed values (no branch around arithmetic)
    l_n = l * rlopt
    xse = ((l_mtu - l) * rlsl - F1) * reps
    xs = xse if xse > F0 else F0  # f_se = x^2 for x > 0
    fse = xs * xs
    dfse = -F2 * xs * rlsl * reps
    u = (l_n - F1) * rw
    au = abs(u)
    fl = exp_neg(logc * au * au * au)
    dfl = fl * logc * F3 * au * u * rw * rlopt  # |u| u = |u|^2 sign(u)
    up = u if u > F0 else F0  # f_pe = u^2 for u > 0
    fpe = up * up
    dfpe = F2 * up * rw * rlopt
    xbe = ((F1 - w) - l_n) * rw2
    xb = xbe if xbe > F0 else F0  # f_be = x^2 for x > 0
    fbe = xb * xb
    dfbe = -F2 * xb * rw2 * rlopt
    den0 = act * fl + fpe
    dden0 = act * dfl + dfpe
    guard = den0 > F_GUARD32
    den = den0 if guard else F_GUARD32
    dden = dden0 if guard else F0
    rden = F1 / den
    fv = (fse + fbe) * rden
    dfv = ((dfse + dfbe) - fv * dden) * rden
    # inverse force-velocity: shortening (fv <= 1), lengthening (1 < fv <= N), the linear tail (fv > N)
    low = fv <= F1
    d1 = F1 + K * fv
    d2 = (N - F1) + FV_K2 * K * (N - fv)
    d = d1 if low else d2
    rd = F1 / d
    inv0 = (fv - F1) * rd
    n2 = d2 + FV_K2 * K * (fv - F1)
    num = (F1 + K) if low else n2
    dinv0 = num * rd * rd
    tail = fv > N
    inv1 = F1 + FV_TAIL * (fv - N)
    inv = inv1 if tail else inv0
    dinv = FV_TAIL if tail else dinv0
    return inv * scale, dinv * dfv * scale, fse, fl, fv


def _law_consts(cf):
    """The law's shape constants as float32: w, 1/w, 2/w, 1/eps_ref, ln c, K, N."""
    w = cf[C_MUS_W]
    return (np.float32(w), np.float32(1.0 / w), np.float32(2.0 / w), np.float32(1.0 / cf[C_MUS_EPS]),
            np.float32(cf[C_MUS_LOGC]), np.float32(cf[C_MUS_K]), np.float32(cf[C_MUS_N]))


def observe_all(cf, l_off, a_off, lm_off, wk, wf):
    """`muscles.observe` of all muscles from l_ce wf[l_off:] m and activations wf[a_off:] at the MTU
    lengths wf[lm_off:] (float32 rows of NF lanes, padded) into the float32 MuscleOut rows of wf
    (F_FMTU, F_FCE, F_LCN, F_VCN, F_VCE), then into the float64 rows of wk (FMTU, FCE, LCN, VCN, VCE)."""
    w, rw, rw2, reps, logc, K, N = _law_consts(cf)
    for k in range(NF):
        l = wf[l_off + k]
        a = wf[a_off + k]
        rlopt = wf[FK_RLOPT + k]
        v, _, fse, fl, fv = velocity(l, wf[lm_off + k], a, rlopt, wf[FK_RLSL + k], wf[FK_SCALE + k],
                                     w, rw, rw2, reps, logc, K, N)
        fmax = wf[FK_FMAX + k]
        wf[F_FMTU + k] = fse * fmax
        wf[F_FCE + k] = a * fl * fv * fmax
        wf[F_LCN + k] = l * rlopt
        wf[F_VCN + k] = v * rlopt
        wf[F_VCE + k] = v
    for k in range(18):
        wk[FMTU + k] = wf[F_FMTU + k]
        wk[FCE + k] = wf[F_FCE + k]
        wk[LCN + k] = wf[F_LCN + k]
        wk[VCN + k] = wf[F_VCN + k]
        wk[VCE + k] = wf[F_VCE + k]


def observe_state(cf, l_ce, act, wk, wf):
    """`muscles.observe` of the stored state l_ce (18,) m, act (18,) (float32 rows) at wk[LMTU]."""
    for k in range(18):
        wf[F_LCE + k] = l_ce[k]
        wf[F_ACT + k] = act[k]
        wf[F_LMTU + k] = wk[LMTU + k]
    for off in (F_LCE, F_ACT, F_LMTU):
        _pad(wf, off)
    observe_all(cf, F_LCE, F_ACT, F_LMTU, wk, wf)


def advance_muscles(cf, n_sub, h, stim_off, wk, wf):
    """`physics._advance_muscles` (n_sub >= 2) or `muscles.advance` (n_sub = 1) from wk[LCE], wk[ACT]
    under the stimulations wk[stim_off:]: the activation lag exact over h/n, l_ce by the linearly implicit
    Euler step at the MTU length predicted for the substep's end. Leaves the state in wk[LCE], wk[ACT],
    the last MuscleOut in its rows and the mean tendon force in wk[FSUM]. The law runs in float32 (the
    JAX plant's precision) on the rows of wf: the substeps are the outer loop and the NF lanes of
    independent muscles the inner one (SIMD on the CPU); `muscle_consts` first."""
    coef = np.float32(cf[C_ACT_COEF])
    dts = np.float32(h / n_sub)
    w, rw, rw2, reps, logc, K, N = _law_consts(cf)
    for k in range(18):
        wf[F_STIM + k] = wk[stim_off + k]
        wf[F_LCE + k] = wk[LCE + k]
        wf[F_ACT + k] = wk[ACT + k]
        wf[F_LMTU + k] = wk[LMTU + k]
        wf[F_LDOT + k] = wk[LDOT + k]
    for off in (F_STIM, F_LCE, F_ACT, F_LMTU, F_LDOT):
        _pad(wf, off)
    for k in range(NF):
        wf[F_FSUM + k] = F0
        wf[F_LMS + k] = wf[F_LMTU + k]
    for s in range(n_sub):
        fr = np.float32(((s + 1) * h / n_sub) if n_sub > 1 else 0.0)
        for k in range(NF):
            lm = wf[F_LMTU + k] + fr * wf[F_LDOT + k]  # n_sub = 1: fr = 0, the start-of-step length (physics)
            a = wf[F_ACT + k]
            a = a + (wf[F_STIM + k] - a) * coef
            l = wf[F_LCE + k]
            rlsl = wf[FK_RLSL + k]
            v0, dvdl, _, _, _ = velocity(l, lm, a, wf[FK_RLOPT + k], rlsl, wf[FK_SCALE + k],
                                         w, rw, rw2, reps, logc, K, N)
            # min(dv/dl, 0), max(l, 0.05 l_opt) as selects that keep a NaN (jnp.minimum / maximum)
            l = l + dts * v0 / (F1 - dts * (F0 if dvdl >= F0 else dvdl))
            lmin = wf[FK_LMIN + k]
            l = lmin if l < lmin else l
            wf[F_LCE + k] = l
            wf[F_ACT + k] = a
            wf[F_LMS + k] = lm
            wf[F_FSUM + k] += f_se(l, lm, rlsl, reps) * wf[FK_FMAX + k]  # the substep's tendon force
    observe_all(cf, F_LCE, F_ACT, F_LMS, wk, wf)  # the full law once, after the last substep
    rn = np.float32(1.0 / n_sub)
    for k in range(18):
        wk[FSUM + k] = wf[F_FSUM + k] * rn
        wk[LCE + k] = wf[F_LCE + k]
        wk[ACT + k] = wf[F_ACT + k]
