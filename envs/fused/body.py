"""Scalar device functions of the fused step, part 1: kinematics, ground contact, joint stops, and the
member's scratch layout (the muscles' functions are `envs.fused.muscles`).

Plain Python over flat arrays, no allocation, no NumPy calls beyond scalars: `envs.fused.compile`
compiles the same source with numba for the CPU (`@njit`) and for NVIDIA GPUs (`@cuda.jit(device=True)`),
so there is one copy of the physics per implementation (the JAX modules in `neuromech/` are the
definition; this is the same model written per member). Every function mirrors one JAX function, named
in its docstring; arithmetic is float64 (the muscle law float32, `envs.fused.muscles`) on values read
from float32 state (the kernel stores the state in float32 after every step, as the JAX plant does).

Layouts (flat, row-major): consts `cf` (float64) and `ci` (int64) at the offsets of `envs.fused.layout`;
the member's scratch `wk` (float64) and `wi` (int64) at the offsets below, and the muscle law's float32
scratch `wf` at those of `envs.fused.muscles`.
"""
from __future__ import annotations

import math

from envs.fused.layout import (
    C_B_SLIDE, C_K_N, C_K_T, C_LIM_C, C_LIM_HAS_HI, C_LIM_HAS_LO, C_LIM_HI, C_LIM_LO, C_LIM_WMAX, C_MU_SLIDE,
    C_MU_STICK, C_V_LIMIT, C_V_N_MAX, C_V_T_MAX, C_SEG, SEG_HAT_COM, SEG_L_TH, SEG_L_SH, SEG_HEEL_X, SEG_BALL_X,
    SEG_ANK_H, N_KNOTS_C, SPACING_C, alloc_scratch)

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
# Per-muscle rows k = 9 leg + m (18,), float64 as the rest of wk; the muscle law itself runs on float32
# rows of SIMD lanes in the member's float32 scratch wf (`envs.fused.muscles`, `F_*`).
LMTU = _s("LMTU", 18)
LDOT = _s("LDOT", 18)
FMTU = _s("FMTU", 18)  # MuscleOut of the last muscle update
FCE = _s("FCE", 18)
LCN = _s("LCN", 18)
VCN = _s("VCN", 18)
VCE = _s("VCE", 18)
FSUM = _s("FSUM", 18)
LCE = _s("LCE", 18)  # muscle state before and after the substeps
ACT = _s("ACT", 18)
RARM = _s("RARM", 54)  # (leg, muscle, joint) moment arms of this step's angles (`mtu_geometry`)
SREF = _s("SREF", 27)  # (muscle, joint) sin(s (phi_ref - phi_max)), a constant of the length integral
MM = _s("MM", 81)  # mass matrix
BIAS = _s("BIAS", 9)
JB = _s("JB", 126)  # (7 bodies, [x, z], 9) CoM jacobians
ACC = _s("ACC", 14)  # (7, 2) J-dot q-dot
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


WK_BODY = _s.size  # scratch used so far: the other device modules allocate after it
WI_BODY = _w.size
