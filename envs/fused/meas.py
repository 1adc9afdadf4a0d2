"""Scalar device functions of the fused step, part 3: `envs.measures.update` for one member.

The measures live in a float32 row `mf` and an int32 row `mi` (`envs.fused.layout`: fixed fields first,
then the (n_seg,) fields as blocks of n_seg). Every new value is computed from the old row before any
is written, as the JAX update computes `new` from `m` and then selects it where the member is upright.
Times are float32, as in the JAX measures: the scenario's window times are compared with a float32 step
time, so a window is entered on the same step.
"""
from __future__ import annotations

import math

import numpy as np

from envs.fused.layout import (
    M_D_SQ_SUM, M_E_MET, M_GRF_EXC, M_GRF_PEAK, M_LIM_IMP, M_S_TD, M_SEG, M_STEP_LEN_LAST, M_T_DS,
    M_T_FALL, M_T_FLIGHT, M_T_LIVE, M_T_LO, M_T_TD, M_T_WIN, M_TD_FIRST, M_TD_LAST, M_TH_INT, M_TH_SQ_INT,
    M_V_STEP, M_X_ANKLE_TD, M_X_LIVE, M_X_TD, MI_CONTACT, MI_FALLEN, MI_K_TD, MI_N_D, MI_N_TD, MI_N_TD_WIN,
    MI_SEG, MIS_N_STEPS_WIN, MIS_REACHED_WE, MIS_REACHED_WS, MS_STEP_LEN_SUM, MS_T_REACH, MS_V_AVG,
    MS_V_REF, MS_V_WRONG, MS_X_WS)

Z_FALL = 0.6  # measures.Z_FALL etc. (checked against envs.measures in `envs.fused.host`)
THETA_FALL = 45.0 * math.pi / 180.0
T_DEBOUNCE = 0.05
V_REACH_TOL = 0.05
GRF_CAP_BW = 3.0
TIME_EPS_FRAC = 0.01
SC_Z, SC_VX, SC_TH, SC_OWN, SC_OTHER = 0.02, 0.1, 3.0 * math.pi / 180.0, 0.05, 0.05  # D_STEADY_SCALE


def _fin(x):
    return not (math.isinf(x) or math.isnan(x))


def meas_update(mf, mi, S, t32, x, z, vx, theta, c0, c1, xa0, xa1, p_met, tau_lim, fn0, fn1, finite,
                v_tgt, seg_start, win_start, win_end, dt32, body_weight):
    """Folds one step into the measures (`measures.update`): t32 (float32 s) the step's end, the pelvis
    x, z above ground, vx, theta, the true contacts c0, c1 (bool) and ankles xa0, xa1 reported at the
    step's start, p_met W, tau_lim N m, f_n per leg N, finite (bool); S segments."""
    one = np.float32(1.0)
    eps = np.float32(TIME_EPS_FRAC) * dt32
    fin = finite and _fin(x) and _fin(z) and _fin(vx) and _fin(theta) and _fin(xa0) and _fin(xa1)
    down = (not fin) or z < Z_FALL or abs(theta) > THETA_FALL
    was_fallen = mi[MI_FALLEN] != 0
    if not was_fallen and not down:
        t = t32
        # touch-downs (_touchdowns)
        old_c0 = mi[MI_CONTACT] != 0
        old_c1 = mi[MI_CONTACT + 1] != 0
        td0 = c0 and not old_c0 and (t - mf[M_T_LO]) >= T_DEBOUNCE
        td1 = c1 and not old_c1 and (t - mf[M_T_LO + 1]) >= T_DEBOUNCE
        any_td = td0 or td1
        # window time of [t - dt, t] (_window_time)
        ov = 0.0
        for k in range(S):
            o = min(t, win_end[k]) - max(t - dt32, win_start[k])
            ov += o if o > 0.0 else 0.0
        w_time = min(ov, dt32)
        # v_step (_step_speed)
        dt_td = t - mf[M_T_TD]
        had_td = (mi[MI_N_TD] + mi[MI_N_TD + 1]) > 0
        v_step = mf[M_V_STEP]
        if any_td and had_td and dt_td > 0.0:
            v_step = (x - mf[M_X_TD]) / dt_td
        # step length (_step_length)
        ok0 = td0 and mi[MI_N_TD + 1] > 0
        ok1 = td1 and mi[MI_N_TD] > 0
        n_sl = (1 if ok0 else 0) + (1 if ok1 else 0)
        sl_sum = (xa0 - mf[M_X_ANKLE_TD + 1] if ok0 else 0.0) + (xa1 - mf[M_X_ANKLE_TD] if ok1 else 0.0)
        if n_sl > 0:
            mf[M_STEP_LEN_LAST] = sl_sum / n_sl
        k_now = -1
        for k in range(S):
            in_win = t >= win_start[k] - eps and t <= win_end[k] + eps
            if in_win:
                if k_now < 0:
                    k_now = k
                mf[M_SEG + MS_STEP_LEN_SUM * S + k] += sl_sum
                mi[MI_SEG + MIS_N_STEPS_WIN * S + k] += n_sl
        # double stance and flight (_stance_times)
        if c0 and c1:
            mf[M_T_DS] += w_time
        if not c0 and not c1:
            mf[M_T_FLIGHT] += w_time
        # v_avg (_window_speed), from the old t_live, x_live
        t_live = mf[M_T_LIVE]
        x_live = mf[M_X_LIVE]
        span = t - t_live
        for k in range(S):
            ws = win_start[k]
            we = win_end[k]
            rws = mi[MI_SEG + MIS_REACHED_WS * S + k] != 0
            rwe = mi[MI_SEG + MIS_REACHED_WE * S + k] != 0
            cross_s = not rws and ws <= t + eps
            if cross_s:
                fr = min(max((ws - t_live) / (span if span > 0.0 else one), 0.0), 1.0)
                mf[M_SEG + MS_X_WS * S + k] = x_live + (x - x_live) * fr
                rws = True
                mi[MI_SEG + MIS_REACHED_WS * S + k] = 1
            cross_e = not rwe and rws and we <= t + eps
            length = we - ws
            if cross_e and length > 0.0:
                fr = min(max((we - t_live) / (span if span > 0.0 else one), 0.0), 1.0)
                mf[M_SEG + MS_V_AVG * S + k] = (x_live + (x - x_live) * fr - mf[M_SEG + MS_X_WS * S + k]) / length
            if cross_e:
                mi[MI_SEG + MIS_REACHED_WE * S + k] = 1
        # joint stops, ground force (_joint_stops, _ground_force)
        mf[M_LIM_IMP] += tau_lim * w_time
        mf[M_T_WIN] += w_time
        bw0 = fn0 / body_weight
        bw1 = fn1 / body_weight
        exc = max(bw0 - GRF_CAP_BW, 0.0) + max(bw1 - GRF_CAP_BW, 0.0)
        mf[M_GRF_EXC] += exc * w_time
        if w_time > 0.0:
            mf[M_GRF_PEAK] = max(mf[M_GRF_PEAK], max(bw0, bw1))
        # cadence and trunk (_cadence_trunk), before n_td_win changes
        rec_any = any_td and k_now >= 0
        if rec_any and (mi[MI_N_TD_WIN] + mi[MI_N_TD_WIN + 1]) == 0:
            mf[M_TD_FIRST] = t
        if rec_any:
            mf[M_TD_LAST] = t
        mf[M_TH_INT] += theta * w_time
        mf[M_TH_SQ_INT] += theta * theta * w_time
        # steadiness (_steadiness)
        for leg in range(2):
            td = td0 if leg == 0 else td1
            if td and k_now >= 0:
                xo = xa0 if leg == 0 else xa1
                xc = xa1 if leg == 0 else xa0
                so = M_S_TD + 5 * leg
                # the new state as stored (float32), as the JAX update casts it
                s0 = np.float32(z)
                s1 = np.float32(vx)
                s2 = np.float32(theta)
                s3 = np.float32(xo - x)
                s4 = np.float32(xc - x)
                if mi[MI_K_TD + leg] == k_now:
                    d0 = (s0 - mf[so]) / SC_Z
                    d1 = (s1 - mf[so + 1]) / SC_VX
                    d2 = (s2 - mf[so + 2]) / SC_TH
                    d3 = (s3 - mf[so + 3]) / SC_OWN
                    d4 = (s4 - mf[so + 4]) / SC_OTHER
                    mf[M_D_SQ_SUM] += d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3 + d4 * d4
                    mi[MI_N_D] += 1
                mf[so] = s0
                mf[so + 1] = s1
                mf[so + 2] = s2
                mf[so + 3] = s3
                mf[so + 4] = s4
                mi[MI_K_TD + leg] = k_now
                mi[MI_N_TD_WIN + leg] += 1
        # speed change (_speed_change), with the new v_step and the old t_live
        for k in range(S):
            ss = seg_start[k]
            o = M_SEG + MS_T_REACH * S + k
            if math.isinf(mf[o]) and t >= ss - eps and abs(v_step - v_tgt[k]) <= V_REACH_TOL:
                mf[o] = t
            if t_live < ss - eps and t >= ss - eps:
                mf[M_SEG + MS_V_REF * S + k] = mf[M_V_STEP]
            if k > 0:
                dvt = v_tgt[k] - v_tgt[k - 1]
                sgn = 1.0 if dvt > 0.0 else (-1.0 if dvt < 0.0 else 0.0)
            else:
                sgn = 0.0
            if t >= ss - eps and t <= win_end[k] + eps:
                wrong = sgn * (mf[M_SEG + MS_V_REF * S + k] - v_step)
                ow = M_SEG + MS_V_WRONG * S + k
                mf[ow] = max(mf[ow], wrong)
            else:
                ow = M_SEG + MS_V_WRONG * S + k
                mf[ow] = max(mf[ow], 0.0)
        # the touch-down bookkeeping itself (written last: the terms above read the old values)
        if c0 != old_c0 and not c0:
            mf[M_T_LO] = t
        if c1 != old_c1 and not c1:
            mf[M_T_LO + 1] = t
        mi[MI_CONTACT] = 1 if c0 else 0
        mi[MI_CONTACT + 1] = 1 if c1 else 0
        if td0:
            mi[MI_N_TD] += 1
            mf[M_X_ANKLE_TD] = xa0
        if td1:
            mi[MI_N_TD + 1] += 1
            mf[M_X_ANKLE_TD + 1] = xa1
        if any_td:
            mf[M_T_TD] = t
            mf[M_X_TD] = x
        mf[M_V_STEP] = v_step
        mf[M_T_LIVE] = t
        mf[M_X_LIVE] = x
        mf[M_E_MET] += p_met * dt32
    if not was_fallen and down:
        mf[M_T_FALL] = t32
    if down:
        mi[MI_FALLEN] = 1
    return down
