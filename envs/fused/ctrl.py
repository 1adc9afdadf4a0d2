"""Scalar device functions of the fused step, part 2: the reflex controller and the metabolic power.

`control` is `neuromech.reflex.control` for one member, legs in a loop (0 right, 1 left), muscles by
index in `body.MUSCLES` order; `met_power` is `envs.step._met_power` (Umberger 2003 with the heat floor,
or Wang 2012, basal as the env says). Same conventions as `envs.fused.body`.
"""
from __future__ import annotations

import math

import numpy as np

from envs.fused.body import ACT, FCE, FMTU, LCN, VCE, WI_BODY, WK_BODY
from envs.fused.muscles import (
    F0, F1, F_ACT, F_FCE, F_LCN, F_MET, F_STIM, F_VCN, FM_AL, FM_HAM, FM_LOPT_M, FM_MASS, FM_SFT, FM_SST, FM_VST,
    NF, exp_neg, log_pos)
from envs.fused.layout import (
    C_BODY_MASS, C_CTRL, C_CTRL_FMAX, C_LOGC_MET, C_MET, C_W_MET, CT_ALPHA_REF_HAM, CT_ALPHA_REF_RF, CT_K_BFSH,
    CT_K_GLU, CT_K_HAM, CT_K_HFL, CT_K_RF, CT_L_SH, CT_L_TH, CT_PHI_REF_BFSH, CT_PHI_REF_GLU, CT_PHI_REF_HFL,
    I_ADD_BASAL, I_ENERGY, SI_PHASE, SI_SELECTED, SI_STANCE_PREV, SI_SW1, SI_SW2, SI_SW3, SI_SW4, W_PRE_ST,
    W_PRE_SW, alloc_scratch)
from envs.fused.layout import (  # noqa: F401  (the w entries the laws read)
    W_C_d, W_C_v, W_G_BFSH, W_G_BFSH_VAS, W_G_GAS_st, W_G_GLU_st, W_G_GLU_sw, W_G_HAM_BFSH, W_G_HAM_GAS,
    W_G_HAM_GLU, W_G_HAM_st, W_G_HAM_sw, W_G_HFL_sw, W_G_RF_HFL, W_G_SOL_TA, W_G_SOL_st, W_G_TA_st, W_G_TA_sw,
    W_G_VAS_st, W_G_VAS_sw, W_Gv_BFSH, W_Gv_HAM_GLU, W_Gv_RF_BFSH, W_Gv_RF_HFL, W_Gv_VAS_RF, W_S_thr, W_T_st,
    W_T_sw, W_alpha_0, W_d_alpha, W_g_GLUc_HFL, W_g_HAMc_HFL, W_g_HFLc_GLU, W_g_RFc_GLU, W_k_GLU_HAM, W_kd_GLU,
    W_kd_HFL, W_kp_GLU, W_kp_HFL, W_l_clr, W_loff_BFSH, W_loff_BFSH_VAS, W_loff_TA_st, W_loff_TA_sw,
    W_loff_VAS_sw, W_theta_ref)

HFL, GLU, HAM, RF, VAS, BFSH, GAS, SOL, TA = range(9)
# packed sensor offsets (sensors.LAYOUT)
SG_F, SG_L, SG_V, SG_LOAD, SG_CONTACT, SG_THETA, SG_DTHETA, SG_PHI_H, SG_PHI_K, SG_D_ANK, SG_V_ANK = (
    0, 18, 36, 54, 56, 58, 59, 60, 62, 64, 66)

_s = alloc_scratch()
_s("(body)", WK_BODY)
SAMPLE = _s("SAMPLE", 68)
SENS = _s("SENS", 68)
STIM = _s("STIM", 18)
STIMM = _s("STIMM", 18)
ATGT = _s("ATGT", 2)  # alpha_tgt in the trunk frame
ATRUNK = _s("ATRUNK", 2)
SWO = _s("SWO", 8)  # (leg, [HFL, GLU, HAM, RF]) swing-module outputs (M4's inputs)
TSW = _s("TSW", 12)  # (leg, [BFSH7, BFSH8, BFSH9, GAS9, VAS10, spare])
GATE = _s("GATE", 12)  # (leg, [st, k_st, k6, k7, g2, g3, g4, spare...])
WK_CTRL = _s.size
_w = alloc_scratch()
_w("(body)", WI_BODY)
STN = _w("STN", 2)  # stance flags of this step
WI_CTRL = _w.size


def _pos(x):
    return x if x > 0.0 else 0.0


def _neg(x):
    return x if x < 0.0 else 0.0


def _clip(x, lo, hi):
    return min(max(x, lo), hi)


def control(cf, w, d_alpha, d_theta, si, wk, wi):
    """`reflex.control` on the delayed sensors wk[SENS]: stimulations (2, 9) into wk[STIM], the new
    controller state and swing phase into si, stance flags into wi[STN]. d_alpha, d_theta: C4, C5 (rad)."""
    sn = SENS
    ct = C_CTRL
    theta = wk[sn + SG_THETA]
    dtheta = wk[sn + SG_DTHETA]
    for leg in range(2):
        o = 1 - leg
        atl = w[W_alpha_0] - w[W_C_d] * wk[sn + SG_D_ANK + o] - w[W_C_v] * wk[sn + SG_V_ANK + o] + d_alpha
        wk[ATGT + leg] = atl - theta
        wk[ATRUNK + leg] = wk[sn + SG_PHI_H + leg] - 0.5 * wk[sn + SG_PHI_K + leg]
        wi[STN + leg] = 1 if wk[sn + SG_CONTACT + leg] > 0.5 else 0
    theta_ref = w[W_theta_ref] + d_theta
    ds = wi[STN] != 0 and wi[STN + 1] != 0
    dev0 = abs(wk[ATRUNK] - wk[ATGT])
    dev1 = abs(wk[ATRUNK + 1] - wk[ATGT + 1])
    ds_onset = ds and not (si[SI_STANCE_PREV] != 0 and si[SI_STANCE_PREV + 1] != 0)
    lt = cf[ct + CT_L_TH]
    ls = cf[ct + CT_L_SH]
    cos_clr = (lt * lt + ls * ls - w[W_l_clr] * w[W_l_clr]) / (2.0 * lt * ls)
    phi_clr = math.acos(_clip(cos_clr, -1.0, 1.0))
    for leg in range(2):
        lo = sn + SG_L + 9 * leg
        vo = sn + SG_V + 9 * leg
        stance = wi[STN + leg] != 0
        swing = not stance
        pick = (dev0 >= dev1) if leg == 0 else (dev0 < dev1)
        sel = ds and (pick if ds_onset else si[SI_SELECTED + leg] != 0)
        a_tgt = wk[ATGT + leg]
        c1 = wk[lo + BFSH] <= 1.0 + cf[ct + CT_K_BFSH] * (phi_clr - cf[ct + CT_PHI_REF_BFSH])
        c2 = wk[lo + RF] <= 1.0 + cf[ct + CT_K_RF] * (a_tgt - cf[ct + CT_ALPHA_REF_RF])
        c3 = wk[lo + HAM] >= 1.0 - cf[ct + CT_K_HAM] * (a_tgt + w[W_d_alpha] - cf[ct + CT_ALPHA_REF_HAM])
        sw1 = swing and (si[SI_SW1 + leg] != 0 or c1)
        sw2 = swing and (si[SI_SW2 + leg] != 0 or (sw1 and c2))
        sw3 = swing and (si[SI_SW3 + leg] != 0 or (sw1 and c3))
        sw4 = swing and (si[SI_SW4 + leg] != 0 or (sw3 and wk[vo + HAM] <= 0.0))
        in_sw1 = swing and not sw1
        in_sw2 = sw1 and not sw2
        sw0 = stance and sel
        lc = wk[sn + SG_LOAD + 1 - leg]
        st = 1.0 if stance else 0.0
        k_st = st * (_clip(1.0 - w[W_T_st] * lc, 0.0, 1.0) if sw0 else 1.0)
        k_sw0 = w[W_T_sw] * lc if sw0 else 0.0
        k6 = (0.0 if stance else 1.0) + k_sw0
        k7 = (1.0 if in_sw1 else 0.0) + k_sw0
        g2 = 1.0 if in_sw2 else 0.0
        g3 = 1.0 if sw3 else 0.0
        g4 = 1.0 if sw4 else 0.0
        # swing modules M6-M10 (reflex._swing_terms)
        l_rf_tgt = 1.0 + cf[ct + CT_K_RF] * (a_tgt - cf[ct + CT_ALPHA_REF_RF])
        l_ham_tgt = 1.0 - cf[ct + CT_K_HAM] * (a_tgt + w[W_d_alpha] - cf[ct + CT_ALPHA_REF_HAM])
        d_rf = wk[lo + RF] - l_rf_tgt
        hfl6 = w[W_G_RF_HFL] * _pos(d_rf) + w[W_Gv_RF_HFL] * _neg(wk[vo + RF])
        glu6 = w[W_G_HAM_GLU] * _pos(wk[lo + HAM] - l_ham_tgt) + w[W_Gv_HAM_GLU] * _neg(wk[vo + HAM])
        bfsh7 = w[W_Gv_RF_BFSH] * _pos(-wk[vo + RF])
        rf8 = w[W_Gv_VAS_RF] * _pos(wk[vo + VAS])
        bfsh8 = (w[W_Gv_BFSH] * _pos(wk[vo + BFSH])
                 * _pos(wk[vo + BFSH] / cf[ct + CT_K_BFSH] + wk[vo + RF] / cf[ct + CT_K_RF])
                 * _pos(d_rf / cf[ct + CT_K_RF]))
        ham9 = w[W_G_HAM_sw] * _pos(wk[lo + HAM] - l_ham_tgt)
        bfsh9 = w[W_G_HAM_BFSH] * _pos(ham9 - w[W_S_thr])
        gas9 = w[W_G_HAM_GAS] * _pos(ham9 - w[W_S_thr])
        phi_h_tgt = 0.5 * math.pi + a_tgt
        hfl10 = w[W_G_HFL_sw] * _pos(wk[lo + HFL] - (1.0 + cf[ct + CT_K_HFL] * (phi_h_tgt - cf[ct + CT_PHI_REF_HFL])))
        glu10 = w[W_G_GLU_sw] * _pos(wk[lo + GLU] - (1.0 - cf[ct + CT_K_GLU] * (phi_h_tgt - cf[ct + CT_PHI_REF_GLU])))
        vas10 = w[W_G_VAS_sw] * _pos(wk[lo + VAS] - w[W_loff_VAS_sw])
        wk[SWO + 4 * leg] = k6 * hfl6 + g4 * hfl10
        wk[SWO + 4 * leg + 1] = k6 * glu6 + g4 * glu10
        wk[SWO + 4 * leg + 2] = g3 * ham9
        wk[SWO + 4 * leg + 3] = g2 * rf8
        t = TSW + 6 * leg
        wk[t] = bfsh7
        wk[t + 1] = bfsh8
        wk[t + 2] = bfsh9
        wk[t + 3] = gas9
        wk[t + 4] = vas10
        g = GATE + 6 * leg
        wk[g] = st
        wk[g + 1] = k_st
        wk[g + 2] = k7
        wk[g + 3] = g2
        wk[g + 4] = g3
        wk[g + 5] = g4
        # the new latches (each leg's reads its own old value only)
        si[SI_SELECTED + leg] = 1 if sel else 0
        si[SI_SW1 + leg] = 1 if sw1 else 0
        si[SI_SW2 + leg] = 1 if sw2 else 0
        si[SI_SW3 + leg] = 1 if sw3 else 0
        si[SI_SW4 + leg] = 1 if sw4 else 0
        si[SI_PHASE + leg] = 0 if stance else (4 if sw4 else (3 if sw3 else (2 if sw1 else 1)))
    e = theta - theta_ref
    for leg in range(2):
        o = 1 - leg
        lo = sn + SG_L + 9 * leg
        fo = sn + SG_F + 9 * leg
        stance = wi[STN + leg] != 0
        g = GATE + 6 * leg
        t = TSW + 6 * leg
        st, k_st, k7, g2, g3, g4 = wk[g], wk[g + 1], wk[g + 2], wk[g + 3], wk[g + 4], wk[g + 5]
        load = wk[sn + SG_LOAD + leg]
        fmax = C_CTRL_FMAX
        F_glu = wk[fo + GLU] / cf[fmax + GLU]
        F_ham = wk[fo + HAM] / cf[fmax + HAM]
        F_vas = wk[fo + VAS] / cf[fmax + VAS]
        F_gas = wk[fo + GAS] / cf[fmax + GAS]
        F_sol = wk[fo + SOL] / cf[fmax + SOL]
        # M3 trunk balance
        hfl3 = load * _pos(-w[W_kp_HFL] * e - w[W_kd_HFL] * dtheta)
        glu3_raw = w[W_kp_GLU] * e + w[W_kd_GLU] * dtheta
        glu3 = load * _pos(glu3_raw)
        ham3 = load * _pos(w[W_k_GLU_HAM] * glu3_raw)
        # M4 from the contralateral swing outputs, clipped as stimulations
        k4 = st * (1.0 if wi[STN + o] == 0 else 0.0)
        hfl_c = _clip(wk[SWO + 4 * o], 0.0, 1.0)
        glu_c = _clip(wk[SWO + 4 * o + 1], 0.0, 1.0)
        ham_c = _clip(wk[SWO + 4 * o + 2], 0.0, 1.0)
        rf_c = _clip(wk[SWO + 4 * o + 3], 0.0, 1.0)
        hfl4 = k4 * (w[W_g_GLUc_HFL] * glu_c + w[W_g_HAMc_HFL] * ham_c)
        glu4 = k4 * (w[W_g_HFLc_GLU] * hfl_c + w[W_g_RFc_GLU] * rf_c)
        ham4 = w[W_k_GLU_HAM] * glu4
        sw = SWO + 4 * leg
        pre = W_PRE_ST if stance else W_PRE_SW
        col_hfl = st * hfl3 + hfl4 + wk[sw]
        col_glu = k_st * w[W_G_GLU_st] * F_glu + st * glu3 + glu4 + wk[sw + 1]
        col_ham = k_st * w[W_G_HAM_st] * F_ham + st * ham3 + ham4 + wk[sw + 2]
        col_rf = wk[sw + 3]
        col_vas = (k_st * (w[W_G_VAS_st] * F_vas - w[W_G_BFSH_VAS] * _pos(wk[lo + BFSH] - w[W_loff_BFSH_VAS]))
                   + g4 * wk[t + 4])
        col_bfsh = (k_st * w[W_G_BFSH] * _pos(wk[lo + BFSH] - w[W_loff_BFSH])
                    + k7 * wk[t] + g2 * wk[t + 1] + g3 * wk[t + 2])
        col_gas = st * w[W_G_GAS_st] * F_gas + g3 * wk[t + 3]
        col_sol = st * w[W_G_SOL_st] * F_sol
        if stance:
            col_ta = w[W_G_TA_st] * _pos(wk[lo + TA] - w[W_loff_TA_st]) - w[W_G_SOL_TA] * F_sol
        else:
            col_ta = w[W_G_TA_sw] * _pos(wk[lo + TA] - w[W_loff_TA_sw])
        so = STIM + 9 * leg
        wk[so + HFL] = _clip(w[pre + HFL] + col_hfl, 0.01, 1.0)
        wk[so + GLU] = _clip(w[pre + GLU] + col_glu, 0.01, 1.0)
        wk[so + HAM] = _clip(w[pre + HAM] + col_ham, 0.01, 1.0)
        wk[so + RF] = _clip(w[pre + RF] + col_rf, 0.01, 1.0)
        wk[so + VAS] = _clip(w[pre + VAS] + col_vas, 0.01, 1.0)
        wk[so + BFSH] = _clip(w[pre + BFSH] + col_bfsh, 0.01, 1.0)
        wk[so + GAS] = _clip(w[pre + GAS] + col_gas, 0.01, 1.0)
        wk[so + SOL] = _clip(w[pre + SOL] + col_sol, 0.01, 1.0)
        wk[so + TA] = _clip(w[pre + TA] + col_ta, 0.01, 1.0)
    for leg in range(2):
        si[SI_STANCE_PREV + leg] = wi[STN + leg]


A06 = np.float32(0.6)  # metabolics.umberger2003's constants, float32 as its arithmetic
A_LONG, A_SHORT = np.float32(0.4), np.float32(0.6)
S_AER = np.float32(1.5)
HALF32 = np.float32(0.5)


def met_power(cf, ci, wk, wf):
    """`envs.step._met_power`: W of all 18 muscles from the stimulations wk[STIMM], the new activations
    wk[ACT] and the last MuscleOut (Umberger 2003 with heat floor, or Wang 2012), basal if the env adds it.
    Umberger 2003 runs in float32 lanes (its arithmetic in JAX) on the muscle law's rows of wf, which
    `muscles.advance_muscles` left there (the same values as wk's), a^0.6 as exp(0.6 ln a) in plain
    arithmetic (`log_pos`, `exp_neg`: a libm pow keeps a loop scalar)."""
    total = 0.0
    if ci[I_ENERGY] == 1:
        for k in range(18):
            m = k % 9
            mass = cf[C_MET + m]
            ft = cf[C_MET + 9 + m]
            u = wk[STIMM + k]
            a = wk[ACT + k]
            lcn = wk[LCN + k]
            lam = 1.0 - ft
            hp = 0.5 * math.pi
            act_heat = mass * (40.0 * lam * math.sin(hp * u) + 133.0 * (1.0 - lam) * (1.0 - math.cos(hp * u)))
            gl = 0.5 if lcn <= 0.5 else (lcn if lcn <= 1.0 else (-2.0 * lcn + 3.0 if lcn <= 1.5 else 0.0))
            maint = mass * gl * (74.0 * lam * math.sin(hp * a) + 111.0 * (1.0 - lam) * (1.0 - math.cos(hp * a)))
            v_sh = max(-wk[VCE + k], 0.0)
            total += act_heat + maint + 0.25 * wk[FMTU + k] * v_sh + wk[FCE + k] * v_sh
    else:
        rw = np.float32(1.0 / cf[C_W_MET])
        logc = np.float32(cf[C_LOGC_MET])
        for k in range(NF):  # every `x if c else y` selects between two computed values (SIMD lanes)
            u = wf[F_STIM + k]
            a = wf[F_ACT + k]
            lcn = wf[F_LCN + k]
            v = wf[F_VCN + k]
            long = lcn > F1
            uu = abs((lcn - F1) * rw)
            f_iso = exp_neg(logc * uu * uu * uu)
            f_iso = f_iso if long else F1
            a_mix = u if u > a else HALF32 * (u + a)
            am0 = max(a_mix, F0)
            a06 = exp_neg(A06 * log_pos(am0))  # a^0.6 (>= 0.01^0.6 here: stimulations and activations >= 0.01)
            a06 = a06 if am0 > F0 else F0
            h_am = wf[FM_HAM + k]
            am = (A_LONG * h_am + A_SHORT * h_am * f_iso if long else h_am) * a06 * S_AER
            vst = wf[FM_VST + k]
            v_sat = min(max(v, -vst), vst)
            sl_sh = (-wf[FM_SFT + k] * v - wf[FM_SST + k] * v_sat) * a_mix * a_mix * S_AER
            sl_le = wf[FM_AL + k] * v * a_mix * S_AER
            sl = sl_sh if v <= F0 else sl_le
            sl = sl * f_iso if long else sl
            w_dot = -wf[F_FCE + k] * (v * wf[FM_LOPT_M + k])
            heat = max(am + sl, F1)
            wf[F_MET + k] = max(heat + w_dot, F0) * wf[FM_MASS + k]
        for k in range(18):
            total += wf[F_MET + k]
    if ci[I_ADD_BASAL] != 0:
        total += 1.2 * cf[C_BODY_MASS]  # metabolics.total_power: BASAL_UMBERGER for either model
    return total
