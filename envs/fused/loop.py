"""Scalar device functions of the fused step, part 4: `envs.step.step` for one member, and its rollout.

Order as the JAX step (`envs.step`): sense at s_t (kinematics, contact law, muscle state), the sensor
sample into the afferent ring and the delayed read, the controller, the efferent ring, the speed-change
torques and the push, the muscles with their substeps, the planar skeleton with the one-sided implicit
solve, the metabolic power, the measures, fall and freeze. A frozen (fallen) member is left as it is:
its state and measures no longer change, and nothing reads its rings, so the rollout skips it.
"""
from __future__ import annotations

import math

import numpy as np

from envs.fused.body import (
    ACT, ANCH, FMTU, FN, FSUM, FT, JHX, LCE, LCN, P, PHI, PV, RR, SL, STICK_N, TAU, TOUCH_N, VCN, VN, BIAS,
    chain_angles, contact_law, inner, limit_law, points, terrain_height)
from envs.fused.muscles import N_WF, advance_muscles, joint_torques, mtu_geometry, muscle_consts, observe_state
from envs.fused.solve import build_rows, implicit_step, mass_bias
from envs.fused.ctrl import SAMPLE, SENS, STIM, STIMM, STN, control, met_power, WK_CTRL, WI_CTRL
from envs.fused.layout import (
    C_DT, C_WEIGHT, I_AFF, I_EFF, I_N_AFF, I_N_EFF, I_N_MUS_SUB, M_V_STEP, MI_FALLEN, N_SIG, S_ACT,
    S_ANCHOR, S_GRF, S_LCE, S_Q, S_TAU_LIM, S_V, SI_DONE, SI_STICK, SI_T, SI_TOUCH, alloc_scratch)
from envs.fused.meas import meas_update

_s = alloc_scratch()
_s("(body, ctrl)", WK_CTRL)
TAUQ = _s("TAUQ", 9)
TAUX = _s("TAUX", 6)
N_WK = _s.size
N_WI = WI_CTRL
N_ITER = 4  # implicit.N_ITER (checked in `envs.fused.host`)


def _ring_row(r0, d, n):
    """The ring row of step t - d, (t - d) mod n, from r0 = t mod n, for 0 <= d <= n (`delay.read`:
    every delay is below the ring's length): one subtraction instead of a modulo per signal."""
    r = r0 - d
    return r + n if r < 0 else r


def step(cf, ci, w_all, dc, vt, ss, ws, we, pf, ps, pe, ter, S, sf, si, ra, re, mf, mi, q, v, wk, wi, wf):
    """One closed-loop step of a member that has not fallen (`envs.step.step`). w_all (n_w, 64): one w,
    or one per target segment; dc (5,); the scenario's (S,) arrays and terrain; the member's rows; its
    scratch q, v, wk (float64), wi (int64), wf (float32, the muscle law's)."""
    t = si[SI_T]
    dt = cf[C_DT]
    dt32 = np.float32(dt)
    t_now = np.float32(t) * dt32
    n_start = 0
    for k in range(S):
        if t_now >= ss[k]:
            n_start += 1
    seg = min(max(n_start - 1, 0), S - 1)
    wrow = seg if w_all.shape[0] > 1 else 0
    w = w_all[wrow]
    for i in range(9):
        q[i] = sf[S_Q + i]
        v[i] = sf[S_V + i]

    # sense at s_t (physics.sense)
    chain_angles(q, v, wk)  # for points and mass_bias (the same q, v)
    points(cf, q, v, wk)
    inner(q, v, wk)
    contact_law(cf, ter, sf[S_ANCHOR:S_ANCHOR + 4], si[SI_STICK:SI_STICK + 4], si[SI_TOUCH:SI_TOUCH + 4],
                sf[S_GRF:S_GRF + 8], wk, wi)
    mtu_geometry(cf, wk)
    observe_state(cf, sf[S_LCE:S_LCE + 18], sf[S_ACT:S_ACT + 18], wk, wf)

    # the sensor sample, the afferent ring (step._sensor_sample, delay.write / read)
    fz0 = sf[S_GRF + 1] + sf[S_GRF + 3]
    fz1 = sf[S_GRF + 5] + sf[S_GRF + 7]
    for k in range(18):
        wk[SAMPLE + k] = wk[FMTU + k]
        wk[SAMPLE + 18 + k] = wk[LCN + k]
        wk[SAMPLE + 36 + k] = wk[VCN + k]
    wk[SAMPLE + 54] = fz0 / cf[C_WEIGHT]
    wk[SAMPLE + 55] = fz1 / cf[C_WEIGHT]
    wk[SAMPLE + 56] = 1.0 if fz0 > 0.0 else 0.0
    wk[SAMPLE + 57] = 1.0 if fz1 > 0.0 else 0.0
    wk[SAMPLE + 58] = q[2]
    wk[SAMPLE + 59] = v[2]
    for leg in range(2):
        wk[SAMPLE + 60 + leg] = wk[PHI + 3 * leg]
        wk[SAMPLE + 62 + leg] = wk[PHI + 3 * leg + 1]
        wk[SAMPLE + 64 + leg] = q[0] - wk[P + 2 * (5 + leg)]
        wk[SAMPLE + 66 + leg] = v[0] - wk[PV + 2 * (5 + leg)]
    n_aff = ci[I_N_AFF]
    row = t % n_aff
    for i in range(N_SIG):
        ra[row * N_SIG + i] = wk[SAMPLE + i]
    for i in range(N_SIG):
        wk[SENS + i] = ra[_ring_row(row, ci[I_AFF + i], n_aff) * N_SIG + i]

    # the controller with C4/C5, the efferent ring
    dv = vt[seg] - mf[M_V_STEP]
    control(cf, w, dc[3] * dv, dc[4] * dv, si, wk, wi)
    n_eff = ci[I_N_EFF]
    row = t % n_eff
    for k in range(18):
        re[row * 18 + k] = wk[STIM + k]
    for k in range(18):
        wk[STIMM + k] = re[_ring_row(row, ci[I_EFF + k], n_eff) * 18 + k]

    # C1-C3 torques and the push at the HAT CoM
    for leg in range(2):
        stance = wi[STN + leg] != 0
        late = stance and q[0] > wk[P + 2 * (5 + leg)]
        wk[TAUX + 3 * leg] = dc[0] * dv if stance else 0.0
        wk[TAUX + 3 * leg + 1] = dc[1] * dv if late else 0.0
        wk[TAUX + 3 * leg + 2] = dc[2] * dv if late else 0.0
    push = 0.0
    for k in range(S):
        if t_now >= ps[k] and t_now < pe[k]:
            push += pf[k]

    # muscles, skeleton, rows, implicit solve (physics.actuate, substeps = 1)
    for k in range(18):
        wk[LCE + k] = sf[S_LCE + k]
        wk[ACT + k] = sf[S_ACT + k]
    advance_muscles(cf, ci[I_N_MUS_SUB], dt, STIMM, wk, wf)
    joint_torques(cf, FSUM, wk)
    for i in range(3):
        wk[TAUQ + i] = 0.0
    for k in range(6):
        sg = -1.0 if k % 3 == 1 else 1.0
        wk[TAUQ + 3 + k] = sg * (wk[TAU + k] + np.float32(wk[TAUX + k]))
    mass_bias(cf, q, v, wk)
    limit_law(cf, wk)
    build_rows(wk)
    for i in range(9):
        wk[RR + i] = wk[TAUQ + i] + push * wk[JHX + i] - wk[BIAS + i]
    implicit_step(wk, wi, v, dt, N_ITER)
    p_met = met_power(cf, ci, wk, wf)

    # the new state, stored in float32 as the JAX plant's
    x_ank0 = wk[P + 10]
    x_ank1 = wk[P + 12]
    for i in range(9):
        sf[S_V + i] = wk[VN + i]
        sf[S_Q + i] = q[i] + dt * wk[VN + i]
    for k in range(18):
        sf[S_LCE + k] = wk[LCE + k]
        sf[S_ACT + k] = wk[ACT + k]
    for i in range(4):
        sf[S_ANCHOR + i] = wk[ANCH + i]
        si[SI_STICK + i] = wi[STICK_N + i]
        si[SI_TOUCH + i] = wi[TOUCH_N + i]
        sf[S_GRF + 2 * i] = wk[FT + i]
        sf[S_GRF + 2 * i + 1] = wk[FN + i]
    tau_lim = 0.0
    for k in range(6):
        sf[S_TAU_LIM + k] = wk[SL + k] * wk[FN + 4 + k]
        tau_lim += abs(sf[S_TAU_LIM + k])
    finite = True
    for i in range(S_TAU_LIM + 6):
        x = sf[i]
        if math.isinf(x) or math.isnan(x):
            finite = False

    x = sf[S_Q]
    z = sf[S_Q + 1] - np.float32(terrain_height(ter, x))
    fn0 = sf[S_GRF + 1] + sf[S_GRF + 3]
    fn1 = sf[S_GRF + 5] + sf[S_GRF + 7]
    meas_update(mf, mi, S, t_now + dt32, x, z, sf[S_V], sf[S_Q + 2], fz0 > 0.0, fz1 > 0.0,
                np.float32(x_ank0), np.float32(x_ank1), np.float32(p_met), np.float32(tau_lim), fn0, fn1, finite,
                vt, ss, ws, we, dt32, cf[C_WEIGHT])
    si[SI_DONE] = 1 if mi[MI_FALLEN] != 0 else 0
    si[SI_T] = t + 1


def rollout_member(cf, ci, w_all, dc, vt, ss, ws, we, pf, ps, pe, ter, S, sf, si, ra, re, mf, mi, n_steps,
                   q, v, wk, wi, wf):
    """n_steps closed-loop steps of one member; a member that is (or falls) down stops, its step count
    still advancing as the JAX scan's."""
    muscle_consts(cf, wk, wf)
    for k in range(n_steps):
        if si[SI_DONE] != 0:
            si[SI_T] += n_steps - k
            return
        step(cf, ci, w_all, dc, vt, ss, ws, we, pf, ps, pe, ter, S, sf, si, ra, re, mf, mi, q, v, wk, wi, wf)
