"""Scalar device functions of the fused step, part 2: the planar skeleton's mass matrix and bias, the small
dense solves, and the one-sided implicit step (`neuromech.planar`, `neuromech.dense`, `neuromech.implicit`).
Same conventions as `envs.fused.body`, whose scratch offsets they use.
"""
from __future__ import annotations

import math

from envs.fused.body import (
    AA, ACC, AN, AT, BIAS, BN, BT, CAP, CC, FF, FN, FT, GG, GJ, GJNZ, JB, JC, JJ, MM, MU, ON, PFREE, RR, SL,
    TERM, UU,
    VN, XX, _start, _term)
from envs.fused.layout import C_G, C_INER, C_MASS, C_SEG, SEG_FCX, SEG_FCZ, SEG_HAT_COM, SEG_L_SH, SEG_L_TH, SEG_SH_COM, SEG_TH_COM


# ------------------------------------------------------------------ planar.mass_and_bias
def _body_chain(cf, q, qd, b, wk):
    """CoM of body b (trunk, thigh_r, shank_r, foot_r, thigh_l, ...) with its jacobian in wk[JB + 18 b]
    and J-dot q-dot in wk[ACC + 2 b] (`planar.com_positions` and its derivatives)."""
    jo = JB + 18 * b
    _start(q, qd, wk, jo, wk)
    if b == 0:
        _term(q, qd, 0, 0, 0.0, cf[C_SEG + SEG_HAT_COM], wk, jo, wk)
    else:
        leg = (b - 1) // 3
        lev = (b - 1) % 3 + 1
        if lev == 1:
            _term(q, qd, leg, 1, 0.0, -cf[C_SEG + SEG_TH_COM], wk, jo, wk)
        else:
            _term(q, qd, leg, 1, 0.0, -cf[C_SEG + SEG_L_TH], wk, jo, wk)
            if lev == 2:
                _term(q, qd, leg, 2, 0.0, -cf[C_SEG + SEG_SH_COM], wk, jo, wk)
            else:
                _term(q, qd, leg, 2, 0.0, -cf[C_SEG + SEG_L_SH], wk, jo, wk)
                _term(q, qd, leg, 3, cf[C_SEG + SEG_FCX], cf[C_SEG + SEG_FCZ], wk, jo, wk)
    wk[ACC + 2 * b] = wk[TERM + 4]
    wk[ACC + 2 * b + 1] = wk[TERM + 5]


def mass_bias(cf, q, qd, wk):
    """`planar.mass_and_bias`: M (9, 9) into wk[MM], the bias (9,) into wk[BIAS] (`body.chain_angles` of
    the same q, qd first). Body b (trunk, thigh_r, shank_r, foot_r, thigh_l, ...) moves with the root
    slides, the pitch and the first lev joints of its leg: its terms are summed over those columns only
    (its jacobian's other columns are exact zeros), and its inertia over the pitch columns (`planar._E`),
    in the order of the bodies as the full sums."""
    for i in range(81):
        wk[MM + i] = 0.0
    for i in range(9):
        wk[BIAS + i] = 0.0
    g = cf[C_G]
    for b in range(7):
        _body_chain(cf, q, qd, b, wk)
        leg = 0 if b == 0 else (b - 1) // 3
        n = 3 if b == 0 else 4 + (b - 1) % 3  # columns 0, 1, 2 and 3 + 3 leg ... 3 + 3 leg + lev - 1
        jo = JB + 18 * b
        m = cf[C_MASS + b]
        ib = cf[C_INER + b]
        ax = wk[ACC + 2 * b]
        az = wk[ACC + 2 * b + 1] + g
        for ci in range(n):
            i = ci if ci < 3 else 3 * leg + ci
            wk[BIAS + i] += m * (wk[jo + i] * ax + wk[jo + 9 + i] * az)
            pi = 1.0 if ci >= 2 else 0.0
            for cj in range(ci, n):
                j = cj if cj < 3 else 3 * leg + cj
                pj = 1.0 if cj >= 2 else 0.0
                o = MM + 9 * i + j
                wk[o] += m * (wk[jo + i] * wk[jo + j] + wk[jo + 9 + i] * wk[jo + 9 + j])
                wk[o] += ib * pi * pj
    for i in range(9):
        for j in range(i + 1, 9):
            wk[MM + 9 * j + i] = wk[MM + 9 * i + j]


# ------------------------------------------------------------------ dense solves (neuromech.dense)
def lu_solve_aug(wk, n):
    """Solves the augmented (n, n + 1) system in wk[AA] by Gaussian elimination with partial pivoting
    (LAPACK's `gesv`, as `jnp.linalg.solve` on the CPU); the solution into wk[XX]. Leaves the pivots'
    reciprocals on the diagonal."""
    w = n + 1
    for k in range(n):
        p = k
        best = abs(wk[AA + w * k + k])
        for r in range(k + 1, n):
            v = abs(wk[AA + w * r + k])
            if v > best:
                best = v
                p = r
        if p != k:
            for c in range(k, w):
                t = wk[AA + w * k + c]
                wk[AA + w * k + c] = wk[AA + w * p + c]
                wk[AA + w * p + c] = t
        # the pivot's reciprocal, as LAPACK's getf2 scales the column by it: one division per column
        # instead of one per row, and the multipliers and back substitution wait on a product, not a
        # division; kept in the pivot's place (no later step of the elimination reads it)
        rp = 1.0 / wk[AA + w * k + k]
        wk[AA + w * k + k] = rp
        for r in range(k + 1, n):
            a_rk = wk[AA + w * r + k]
            if a_rk != 0.0:
                f = a_rk * rp
                for c in range(k + 1, w):
                    wk[AA + w * r + c] -= f * wk[AA + w * k + c]
    for k in range(n - 1, -1, -1):
        s = wk[AA + w * k + n]
        for c in range(k + 1, n):
            s -= wk[AA + w * k + c] * wk[XX + c]
        wk[XX + k] = s * wk[AA + w * k + k]


def chol_solve_aug(wk, n):
    """The same for a symmetric positive definite system (Cholesky, as `dense.solve_spd` on the CPU)."""
    w = n + 1
    for j in range(n):
        s = wk[AA + w * j + j]
        for k in range(j):
            s -= wk[AA + w * j + k] * wk[AA + w * j + k]
        d = math.sqrt(s)
        wk[AA + w * j + j] = d
        for i in range(j + 1, n):
            s = wk[AA + w * i + j]
            for k in range(j):
                s -= wk[AA + w * i + k] * wk[AA + w * j + k]
            wk[AA + w * i + j] = s / d
    for i in range(n):  # L y = b
        s = wk[AA + w * i + n]
        for k in range(i):
            s -= wk[AA + w * i + k] * wk[XX + k]
        wk[XX + i] = s / wk[AA + w * i + i]
    for i in range(n - 1, -1, -1):  # L^T x = y
        s = wk[XX + i]
        for k in range(i + 1, n):
            s -= wk[AA + w * k + i] * wk[XX + k]
        wk[XX + i] = s / wk[AA + w * i + i]


# ------------------------------------------------------------------ implicit.step
def build_rows(wk):
    """The 14 rows' jacobians wk[JJ] (`physics._rows`): 4 ground normals (the points' z rows), 6 stops
    (sign s * INNER_SIGN on the joint's column), 4 ground tangentials (x rows)."""
    for r in range(14):
        for j in range(9):
            wk[JJ + 9 * r + j] = 0.0
    for i in range(4):
        for j in range(9):
            wk[JJ + 9 * i + j] = wk[JC + 18 * i + 9 + j]
            wk[JJ + 9 * (10 + i) + j] = wk[JC + 18 * i + j]
    for k in range(6):
        sg = -1.0 if k % 3 == 1 else 1.0
        wk[JJ + 9 * (4 + k) + 3 + k] = wk[SL + k] * sg


def _solve_modes(wk, wi, h):
    """`implicit._solve_modes` of the modes wi[ON], wk[CAP]: velocity into wk[XX], forces into wk[FF]."""
    for r in range(10):
        on = wi[ON + r] != 0
        wk[CC + r] = wk[AN + r] if on else 0.0
        wk[GG + r] = -wk[BN + r] if on else 0.0
    for i in range(4):
        free = wk[CAP + i] == 0.0
        wk[CC + 10 + i] = wk[AT + i] if free else 0.0
        wk[GG + 10 + i] = -wk[BT + i] if free else 0.0
    for r in range(14):
        g = wk[GG + r]
        for j in range(9):
            wk[GJ + 9 * r + j] = g * wk[JJ + 9 * r + j]
        if r < 10:
            wk[FF + r] = wk[CC + r]  # hc, (I + h) c
    for i in range(4):
        cpl = wk[CAP + i] * wk[MU + i]
        for j in range(9):
            wk[GJ + 9 * (10 + i) + j] += cpl * wk[GJ + 9 * i + j]
        wk[FF + 10 + i] = wk[CC + 10 + i] + cpl * wk[CC + i]
    # rows whose G J is zero (a mode off, a point in the air) add exactly nothing below: skipped
    for r in range(14):
        nz = 0
        for j in range(9):
            if wk[GJ + 9 * r + j] != 0.0:
                nz = 1
        wi[GJNZ + r] = nz
    # [M - h J^T G J | p_free + h J^T f], row by row of J: each entry gets its rows' terms in the order
    # of r as a sum over r per entry would; a row with f_r = 0 and G J = 0 (a mode off, a point in the
    # air: most of the 14) adds nothing and is skipped whole (instead of testing its 9 entries of J)
    for i in range(9):
        wk[AA + 10 * i + 9] = wk[PFREE + i]
        for j in range(9):
            wk[AA + 10 * i + j] = wk[MM + 9 * i + j]
    for r in range(14):
        fr = wk[FF + r]
        nz = wi[GJNZ + r] != 0
        if fr == 0.0 and not nz:
            continue
        for i in range(9):
            jri = wk[JJ + 9 * r + i]
            if jri != 0.0:
                wk[AA + 10 * i + 9] += h * jri * fr
                if nz:
                    for j in range(9):
                        wk[AA + 10 * i + j] -= h * jri * wk[GJ + 9 * r + j]
    lu_solve_aug(wk, 9)
    for r in range(14):
        if wi[GJNZ + r] != 0:
            s = wk[FF + r]
            for j in range(9):
                s += wk[GJ + 9 * r + j] * wk[XX + j]
            wk[FF + r] = s


def implicit_step(wk, wi, qvel, h, n_iter):
    """`implicit.step` with M in wk[MM], r in wk[RR], the rows in wk[JJ], wk[AN]...: the end-of-step
    velocity into wk[VN], the applied one-sided forces into wk[FN] (10,) and tangential ones into wk[FT]."""
    for i in range(9):
        s = 0.0
        for j in range(9):
            s += wk[MM + 9 * i + j] * qvel[j]
        wk[PFREE + i] = s + h * wk[RR + i]
    for r in range(10):
        wi[ON + r] = 1 if wk[AN + r] > 0.0 else 0
    for i in range(4):
        wk[CAP + i] = 0.0
    for _ in range(n_iter):
        _solve_modes(wk, wi, h)
        for r in range(14):
            s = 0.0
            for j in range(9):
                s += wk[JJ + 9 * r + j] * wk[XX + j]
            wk[UU + r] = s
        changed = False
        for r in range(10):
            ln = wk[AN + r] - wk[BN + r] * wk[UU + r]
            on = 1 if (wk[AN + r] > 0.0 and ln > 0.0) else 0
            changed = changed or on != wi[ON + r]
            wi[ON + r] = on
        for i in range(4):
            fn_c = wk[AN + i] - wk[BN + i] * wk[UU + i] if wi[ON + i] != 0 else 0.0
            lt = wk[AT + i] - wk[BT + i] * wk[UU + 10 + i]
            if abs(lt) > wk[MU + i] * fn_c:
                cap = 1.0 if lt > 0.0 else (-1.0 if lt < 0.0 else 0.0)
            else:
                cap = 0.0
            changed = changed or cap != wk[CAP + i]
            wk[CAP + i] = cap
        # the same modes as this round's solve: every further round repeats it exactly (a fixed point of
        # the active-set map), so stopping here gives the n_iter rounds' result bit for bit
        if not changed:
            break
    clipped = False
    for r in range(10):
        wk[FN + r] = max(wk[FF + r], 0.0)
        clipped = clipped or not (wk[FN + r] == wk[FF + r])  # a NaN counts as clipped
    for i in range(4):
        lim = wk[MU + i] * wk[FN + i]
        wk[FT + i] = min(max(wk[FF + 10 + i], -lim), lim)
        clipped = clipped or not (wk[FT + i] == wk[FF + 10 + i])
    # the last round's solution x solved M x = p_free + h J^T f with f = wk[FF] (its forces come from
    # the same x): where no force is clipped, the applied forces are f and the step's velocity M^-1
    # (p_free + h J^T f) is x itself, up to float64 rounding (1e-13 of it); the solve below is needed
    # only where a force was clipped
    if not clipped:
        for i in range(9):
            wk[VN + i] = wk[XX + i]
        return
    for i in range(9):
        bi = wk[PFREE + i]
        for r in range(14):
            jri = wk[JJ + 9 * r + i]
            if jri != 0.0:
                bi += h * jri * (wk[FN + r] if r < 10 else wk[FT + r - 10])
        wk[AA + 10 * i + 9] = bi
        for j in range(9):
            wk[AA + 10 * i + j] = wk[MM + 9 * i + j]
    chol_solve_aug(wk, 9)
    for i in range(9):
        wk[VN + i] = wk[XX + i]
