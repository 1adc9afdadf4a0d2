"""Scalar device functions of the fused step, part 1: kinematics, ground contact, joint stops, muscles.

Plain Python over flat arrays, no allocation, no NumPy calls beyond scalars: `envs.fused.compile`
compiles the same source with numba for the CPU (`@njit`) and for NVIDIA GPUs (`@cuda.jit(device=True)`),
so there is one copy of the physics per implementation (the JAX modules in `neuromech/` are the
definition; this is the same model written per member). Every function mirrors one JAX function, named
in its docstring; arithmetic is float64 on values read from float32 state (the kernel stores the state
in float32 after every step, as the JAX plant does).

Layouts (flat, row-major): consts `cf` (float64) and `ci` (int64) at the offsets of `envs.fused.layout`;
the member's scratch `wk` (float64) and `wi` (int64) at the offsets below.
"""
from __future__ import annotations

import math

from envs.fused.layout import (
    C_ACT_COEF, C_B_SLIDE, C_K_N, C_K_T, C_LIM_C, C_LIM_HAS_HI, C_LIM_HAS_LO, C_LIM_HI, C_LIM_LO, C_LIM_WMAX,
    C_MU_SLIDE, C_MU_STICK, C_MUS_LOGC, C_MUS_EPS, C_MUS_K, C_MUS_N, C_MUS_W, C_V_LIMIT, C_V_N_MAX, C_V_T_MAX,
    C_SEG, C_MTU, C_MTU_A, C_MTU_RMAX, C_MTU_S, C_MTU_PMAX, C_MTU_PREF, C_MTU_RHO, SEG_HAT_COM, SEG_L_TH,
    SEG_L_SH, SEG_HEEL_X, SEG_BALL_X, SEG_ANK_H, MTU_FMAX, MTU_LOPT, MTU_VMAX, MTU_LSLACK, N_KNOTS_C,
    SPACING_C, F_GUARD, alloc_scratch)

# ------------------------------------------------------------------ member scratch (float64 wk, int64 wi)
_s = alloc_scratch()
P = _s("P", 18)  # (9 points, [x, z]) m: heel_r, ball_r, heel_l, ball_l, hat, ankle_r, ankle_l, knee_r, knee_l
PV = _s("PV", 18)  # their velocities m/s
JC = _s("JC", 72)  # (4 contact points, [x, z], 9) jacobians
JHX = _s("JHX", 9)  # d(hat x)/dq (the push's pullback)
PHI = _s("PHI", 6)  # (2, 3) inner angles rad
RATE = _s("RATE", 6)
AN = _s("AN", 10)  # one-sided rows: 4 ground normals, 6 stops
BN = _s("BN", 10)
AT = _s("AT", 4)  # tangential rows
BT = _s("BT", 4)
MU = _s("MU", 4)
SL = _s("SL", 6)  # stop signs
ANCH = _s("ANCH", 4)  # latched anchors
# Per-muscle rows k = 9 leg + m hold NL >= 18 lanes: the muscle loops run over all NL (a whole number of
# 4-wide float64 SIMD vectors, no scalar remainder); lanes 18.. repeat muscles 0.. (`_pad`) and are unused.
NL = 20
LMTU = _s("LMTU", NL)
LDOT = _s("LDOT", NL)
FMTU = _s("FMTU", NL)  # MuscleOut of the last muscle update
FCE = _s("FCE", NL)
LCN = _s("LCN", NL)
VCN = _s("VCN", NL)
VCE = _s("VCE", NL)
FSUM = _s("FSUM", NL)
LCE = _s("LCE", NL)  # muscle state during the substeps
ACT = _s("ACT", NL)
MK = _s("MK", 6 * NL)  # per-muscle constants (`muscle_consts`): l_opt, 1/l_opt, 1/l_slack, f_max, v_max l_opt, 0.05 l_opt
MK_LOPT, MK_RLOPT, MK_RLSL, MK_FMAX, MK_SCALE, MK_LMIN = (MK + NL * i for i in range(6))
LMS = _s("LMS", NL)  # the substep's MTU length
MSTIM = _s("MSTIM", NL)  # the stimulations the muscles advance under (at a fixed offset: SIMD needs it)
OBL = _s("OBL", NL)  # l_ce and act of a state to observe
RARM = _s("RARM", 54)  # (leg, muscle, joint) moment arms of this step's angles (`mtu_geometry`)
SREF = _s("SREF", 27)  # (muscle, joint) sin(s (phi_ref - phi_max)), a constant of the length integral
OBA = _s("OBA", NL)
MM = _s("MM", 81)  # mass matrix
BIAS = _s("BIAS", 9)
JB = _s("JB", 126)  # (7 bodies, [x, z], 9) CoM jacobians
ACC = _s("ACC", 14)  # (7, 2) J-dot q-dot
PITCH = _s("PITCH", 63)  # (7 bodies, 9) 1.0 where coordinate i enters body b's pitch (planar._E)
JJ = _s("JJ", 126)  # (14 rows, 9) = [normals; tangentials]
GJ = _s("GJ", 126)
AA = _s("AA", 90)  # (9, 10) augmented system
XX = _s("XX", 9)
PFREE = _s("PFREE", 9)
FF = _s("FF", 14)
UU = _s("UU", 14)
RR = _s("RR", 9)
CC = _s("CC", 14)
GG = _s("GG", 14)
CAP = _s("CAP", 4)
TAU = _s("TAU", 6)
TAUC = _s("TAUC", 6)
VN = _s("VN", 9)  # new qvel
FN = _s("FN", 10)  # applied one-sided forces
FT = _s("FT", 4)
TERM = _s("TERM", 6)  # chain accumulator: px, pz, vx, vz, ax, az
ANG = _s("ANG", 21)  # (7 segment angles, [cos, sin, rate]): trunk, then per leg thigh, shank, foot (`chain_angles`)
_w = alloc_scratch()
ON = _w("ON", 10)
STICK_N = _w("STICK_N", 4)  # latched contact state
TOUCH_N = _w("TOUCH_N", 4)
GJNZ = _w("GJNZ", 14)  # 1 where a row of wk[GJ] has a nonzero entry (`envs.fused.solve._solve_modes`)


def terrain_height(ter, x):
    """`neuromech.terrain.height` at one x (m): linear between knots SPACING apart."""
    u = min(max(x / SPACING_C, 0.0), N_KNOTS_C - 1.0)
    i = int(math.floor(u))
    i = min(max(i, 0), N_KNOTS_C - 2)
    frac = u - i
    return ter[i] * (1.0 - frac) + ter[i + 1] * frac


# ------------------------------------------------------------------ kinematics (skeleton.points, planar)
def chain_angles(q, qd, wk):
    """cos, sin and rate of the 7 segment angles (pitch + the first nlev joint angles of a leg) into
    wk[ANG], once per step: every kinematic chain of the step (`points`, `envs.fused.solve.mass_bias`)
    reads them from there (the same sums, so the same values as computing them at each use)."""
    for i in range(7):
        leg = 0 if i == 0 else (i - 1) // 3
        nlev = 0 if i == 0 else (i - 1) % 3 + 1
        a = q[2]
        ad = qd[2]
        for k in range(nlev):
            a += q[3 + 3 * leg + k]
            ad += qd[3 + 3 * leg + k]
        wk[ANG + 3 * i] = math.cos(a)
        wk[ANG + 3 * i + 1] = math.sin(a)
        wk[ANG + 3 * i + 2] = ad


def _term(q, qd, leg, nlev, vx, vz, jac, jo, wk):
    """Adds r = rot(A, (vx, vz)) to the chain accumulator wk[TERM:], A = pitch + the first nlev joint
    angles of leg (its cos, sin and rate from `chain_angles`); jac[jo + 9 c + i] += dr_c/dq_i (jo < 0:
    no jacobian). Rotation as `skeleton._rot`."""
    i = 0 if nlev == 0 else 1 + 3 * leg + nlev - 1
    c = wk[ANG + 3 * i]
    s = wk[ANG + 3 * i + 1]
    ad = wk[ANG + 3 * i + 2]
    rx = c * vx + s * vz
    rz = -s * vx + c * vz
    wk[TERM] += rx
    wk[TERM + 1] += rz
    wk[TERM + 2] += ad * rz
    wk[TERM + 3] -= ad * rx
    wk[TERM + 4] -= ad * ad * rx
    wk[TERM + 5] -= ad * ad * rz
    if jo >= 0:
        jac[jo + 2] += rz
        jac[jo + 9 + 2] -= rx
        for k in range(nlev):
            jac[jo + 3 + 3 * leg + k] += rz
            jac[jo + 9 + 3 + 3 * leg + k] -= rx


def _start(q, qd, jac, jo, wk):
    """Chain accumulator at the hip (trunk origin); the root slides' jacobian columns."""
    wk[TERM] = q[0]
    wk[TERM + 1] = q[1]
    wk[TERM + 2] = qd[0]
    wk[TERM + 3] = qd[1]
    wk[TERM + 4] = 0.0
    wk[TERM + 5] = 0.0
    if jo >= 0:
        for i in range(18):
            jac[jo + i] = 0.0
        jac[jo] = 1.0
        jac[jo + 9 + 1] = 1.0


def _leg_rods(cf, q, qd, leg, nrod, jac, jo, wk):
    if nrod >= 1:
        _term(q, qd, leg, 1, 0.0, -cf[C_SEG + SEG_L_TH], jac, jo, wk)
    if nrod >= 2:
        _term(q, qd, leg, 2, 0.0, -cf[C_SEG + SEG_L_SH], jac, jo, wk)


def _store_point(wk, i):
    wk[P + 2 * i] = wk[TERM]
    wk[P + 2 * i + 1] = wk[TERM + 1]
    wk[PV + 2 * i] = wk[TERM + 2]
    wk[PV + 2 * i + 1] = wk[TERM + 3]


def points(cf, q, qd, wk):
    """`skeleton.points` and their velocities into wk[P], wk[PV]; the 4 contact-point jacobians into
    wk[JC] and the HAT CoM's x row into wk[JHX] (`point_jacobian`, the pullback of a push).
    `chain_angles` of the same q, qd first."""
    for leg in range(2):
        for pt in range(2):
            i = 2 * leg + pt
            jo = JC + 18 * i
            _start(q, qd, wk, jo, wk)
            _leg_rods(cf, q, qd, leg, 2, wk, jo, wk)
            xf = cf[C_SEG + SEG_HEEL_X] if pt == 0 else cf[C_SEG + SEG_BALL_X]
            _term(q, qd, leg, 3, xf, -cf[C_SEG + SEG_ANK_H], wk, jo, wk)
            _store_point(wk, i)
        _start(q, qd, wk, -1, wk)
        _leg_rods(cf, q, qd, leg, 1, wk, -1, wk)
        _store_point(wk, 7 + leg)  # knee
        _term(q, qd, leg, 2, 0.0, -cf[C_SEG + SEG_L_SH], wk, -1, wk)
        _store_point(wk, 5 + leg)  # ankle
    # HAT CoM: its jacobian goes to JB's trunk block, its x row copied to JHX
    _start(q, qd, wk, JB, wk)
    _term(q, qd, 0, 0, 0.0, cf[C_SEG + SEG_HAT_COM], wk, JB, wk)
    _store_point(wk, 4)
    for j in range(9):
        wk[JHX + j] = wk[JB + j]


def inner(q, qd, wk):
    """`skeleton.inner_angles` / `inner_rates` into wk[PHI], wk[RATE] (offsets pi, pi, pi/2; signs +, -, +)."""
    for leg in range(2):
        for j in range(3):
            sg = -1.0 if j == 1 else 1.0
            off = math.pi / 2 if j == 2 else math.pi
            wk[PHI + 3 * leg + j] = off + sg * q[3 + 3 * leg + j]
            wk[RATE + 3 * leg + j] = sg * qd[3 + 3 * leg + j]


# ------------------------------------------------------------------ contact.law, limits.law
def contact_law(cf, ter, anchor, stick, touching, grf, wk, wi):
    """`contact.law` of the 4 points: the rows' a_n, b_n, a_t, b_t, mu and the latched state
    (wk[ANCH], wi[STICK_N], wi[TOUCH_N]). grf (8,) = (leg, point, [F_t, F_n]) applied last step."""
    for i in range(4):
        x = wk[P + 2 * i]
        z = wk[P + 2 * i + 1]
        vx = wk[PV + 2 * i]
        depth = terrain_height(ter, x) - z
        tch = depth > 0.0
        landed = tch and not (touching[i] != 0)
        anc = x if landed else anchor[i]
        stk = (stick[i] != 0) or landed
        regain = (not stk) and abs(vx) < cf[C_V_LIMIT]
        if regain:
            anc = x
        stk = stk or regain
        f_t_last = grf[2 * i]
        f_n_last = grf[2 * i + 1]
        at_cap = (f_n_last > 0.0) and abs(f_t_last) >= cf[C_MU_STICK] * f_n_last * (1.0 - 1e-4)
        stk = stk and not (at_cap and not landed and not regain)
        dx = x - anc
        sticking = tch and stk
        wk[AN + i] = cf[C_K_N] * depth if tch else 0.0
        wk[BN + i] = cf[C_K_N] * depth / cf[C_V_N_MAX] if tch else 0.0
        wk[AT + i] = -cf[C_K_T] * dx if sticking else 0.0
        if sticking:
            wk[BT + i] = cf[C_K_T] * abs(dx) / cf[C_V_T_MAX]
        elif tch:
            wk[BT + i] = cf[C_B_SLIDE]
        else:
            wk[BT + i] = 0.0
        wk[MU + i] = cf[C_MU_STICK] if sticking else cf[C_MU_SLIDE]
        wk[ANCH + i] = anc
        wi[STICK_N + i] = 1 if (stk or not tch) else 0
        wi[TOUCH_N + i] = 1 if tch else 0


def limit_law(cf, wk):
    """`limits.law`: stop rows 4..9 of wk[AN], wk[BN] and their signs wk[SL] (2, 3)."""
    for leg in range(2):
        for j in range(3):
            phi = wk[PHI + 3 * leg + j]
            d_up = phi - cf[C_LIM_HI + j] if cf[C_LIM_HAS_HI + j] != 0.0 else -1.0
            d_dn = phi - cf[C_LIM_LO + j] if cf[C_LIM_HAS_LO + j] != 0.0 else 1.0
            up = d_up > 0.0
            dn = d_dn < 0.0
            depth = d_up if up else (-d_dn if dn else 0.0)
            k = 3 * leg + j
            wk[SL + k] = -1.0 if up else 1.0
            wk[AN + 4 + k] = cf[C_LIM_C] * depth
            wk[BN + 4 + k] = cf[C_LIM_C] * depth / cf[C_LIM_WMAX]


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
    f_L = exp(ln c |u|^3): where |u|^3 ln c < -40 the muscle is beyond 3 widths from l_opt, f_PE >= 9
    dominates A f_L + f_PE by 1e18, and f_L's own terms (A f_L f_V F_max) are below 1e-14 N."""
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
            lm = wk[LMTU + k] + fr * wk[LDOT + k]  # n_sub = 1: fr = 0, the step's end length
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


WK_BODY = _s.size  # scratch used so far: the other device modules allocate after it
WI_BODY = _w.size
