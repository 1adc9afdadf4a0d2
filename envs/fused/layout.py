"""Flat layouts of the fused kernel: constants, per-member state, measures, and their host-side packing.

The kernel (`envs.fused.body`, `envs.fused.loop`) reads everything from flat arrays at the integer
offsets defined here (module constants, compiled in). `consts(ec)` builds the constant arrays from the
JAX environment constants (the float32 values the JAX step uses, widened to float64), `pack_state` /
`unpack_state` move an `envs.step.EnvState` batch in and out, so the kernel starts from the JAX reset
and its results read as the JAX step's.
"""
from __future__ import annotations

import numpy as np

from neuromech import terrain, wparams
from neuromech.body import G, MUSCLES

F_GUARD = 1e-6  # muscles.F_GUARD
SPACING_C = float(terrain.SPACING)
N_KNOTS_C = int(terrain.N_KNOTS)
N_SIG = 68  # sensors.N_SIG (checked in `consts`)


def alloc_scratch():
    """A bump allocator of named offsets: `o = alloc(name, n)` returns the next free offset."""
    box = {"next": 0}

    def alloc(name: str, n: int) -> int:
        o = box["next"]
        box["next"] += n
        alloc.size = box["next"]
        return o
    alloc.size = 0
    return alloc


# ------------------------------------------------------------------ float constants cf
_c = alloc_scratch()
C_DT = _c("dt", 1)
C_WEIGHT = _c("weight", 1)  # N
C_BODY_MASS = _c("body_mass", 1)  # kg
C_G = _c("g", 1)
C_SEG = _c("seg", 10)
SEG_HAT_COM, SEG_L_TH, SEG_L_SH, SEG_TH_COM, SEG_SH_COM, SEG_FCX, SEG_FCZ, SEG_HEEL_X, SEG_BALL_X, SEG_ANK_H = range(10)
C_MASS = _c("mass", 7)  # trunk, thigh_r, shank_r, foot_r, thigh_l, shank_l, foot_l
C_INER = _c("inertia", 7)
C_MTU = _c("mtu", 6 * 9)  # per muscle (9,): f_max, l_opt, v_max, l_slack, metabolic mass, fast-twitch fraction
MTU_FMAX, MTU_LOPT, MTU_VMAX, MTU_LSLACK, MTU_MET_MASS, MTU_FT = range(6)
C_MTU_A = _c("mtu_a", 27)  # (9, 3)
C_MTU_RMAX = _c("mtu_rmax", 27)
C_MTU_S = _c("mtu_s", 27)
C_MTU_PMAX = _c("mtu_phi_max", 27)
C_MTU_PREF = _c("mtu_phi_ref", 27)
C_MTU_RHO = _c("mtu_rho", 27)
C_MET = _c("met_table", 4 * 9)  # metabolics' own float32 table: mass, ft_frac, v_max, l_opt
C_MUS_W = _c("w", 1)
C_MUS_C = _c("c", 1)
C_MUS_LOGC = _c("log_c", 1)  # ln c, once on the host
C_MUS_N = _c("N", 1)
C_MUS_K = _c("K", 1)
C_MUS_EPS = _c("eps_ref", 1)
C_ACT_COEF = _c("act_coef", 1)  # 1 - exp(-h_muscle / tau_act)
C_A_MIN = _c("a_min", 1)
C_K_N = _c("k_n", 1)
C_V_N_MAX = _c("v_n_max", 1)
C_K_T = _c("k_t", 1)
C_V_T_MAX = _c("v_t_max", 1)
C_MU_SLIDE = _c("mu_slide", 1)
C_MU_STICK = _c("mu_stick", 1)
C_V_LIMIT = _c("v_limit", 1)
C_B_SLIDE = _c("b_slide", 1)
C_LIM_LO = _c("lim_lo", 3)
C_LIM_HI = _c("lim_hi", 3)
C_LIM_HAS_LO = _c("lim_has_lo", 3)
C_LIM_HAS_HI = _c("lim_has_hi", 3)
C_LIM_C = _c("lim_c", 1)
C_LIM_WMAX = _c("lim_wmax", 1)
C_CTRL = _c("ctrl", 12)  # reflex.CtrlConsts scalars, in the order of CTRL_FIELDS
CTRL_FIELDS = ("k_BFSH", "phi_ref_BFSH", "k_RF", "alpha_ref_RF", "k_HAM", "alpha_ref_HAM", "k_HFL",
               "phi_ref_HFL", "k_GLU", "phi_ref_GLU", "l_thigh", "l_shank")
(CT_K_BFSH, CT_PHI_REF_BFSH, CT_K_RF, CT_ALPHA_REF_RF, CT_K_HAM, CT_ALPHA_REF_HAM, CT_K_HFL, CT_PHI_REF_HFL,
 CT_K_GLU, CT_PHI_REF_GLU, CT_L_TH, CT_L_SH) = range(12)
C_CTRL_FMAX = _c("ctrl_f_max", 9)
C_LOGC_MET = _c("log_c_met", 1)  # metabolics.force_length uses the default body's c and w
C_W_MET = _c("w_met", 1)
N_CF = _c.size

# ------------------------------------------------------------------ int constants ci
_i = alloc_scratch()
I_AFF = _i("aff_steps", N_SIG)
I_EFF = _i("eff_steps", 18)
I_N_AFF = _i("n_aff", 1)
I_N_EFF = _i("n_eff", 1)
I_N_MUS_SUB = _i("muscle_substeps", 1)
I_ENERGY = _i("energy", 1)  # 0 umberger2003, 1 wang2012
I_ADD_BASAL = _i("add_basal", 1)
N_CI = _i.size

# ------------------------------------------------------------------ per-member state: float32 sf, int32 si
_f = alloc_scratch()
S_Q = _f("qpos", 9)
S_V = _f("qvel", 9)
S_LCE = _f("l_ce", 18)
S_ACT = _f("act", 18)
S_ANCHOR = _f("anchor", 4)
S_GRF = _f("grf", 8)  # (leg, point, [F_t, F_n])
S_TAU_LIM = _f("tau_lim", 6)
N_SF = _f.size
_n = alloc_scratch()
SI_STICK = _n("stick", 4)
SI_TOUCH = _n("touching", 4)
SI_STANCE_PREV = _n("stance_prev", 2)
SI_SELECTED = _n("selected", 2)
SI_SW1 = _n("sw1_end", 2)
SI_SW2 = _n("sw2_end", 2)
SI_SW3 = _n("sw3", 2)
SI_SW4 = _n("sw4", 2)
SI_PHASE = _n("phase", 2)
SI_T = _n("t", 1)
SI_DONE = _n("done", 1)
N_SI = _n.size

# ------------------------------------------------------------------ measures: float32 mf, int32 mi
# fixed-size fields first; the (n_seg,) fields follow as blocks of n_seg at M_SEG + j n_seg
MEAS_FLOAT = (("t_fall", 1), ("t_live", 1), ("x0", 1), ("x_live", 1), ("t_lo", 2), ("t_td", 1), ("x_td", 1),
              ("x_ankle_td", 2), ("v_step", 1), ("step_len_last", 1), ("t_ds", 1), ("t_flight", 1),
              ("s_td", 10), ("d_sq_sum", 1), ("e_met", 1), ("lim_imp", 1), ("t_win", 1), ("grf_exc", 1),
              ("grf_peak", 1), ("td_first", 1), ("td_last", 1), ("th_int", 1), ("th_sq_int", 1))
MEAS_FLOAT_SEG = ("step_len_sum", "x_ws", "v_avg", "t_reach", "seg_start", "v_ref", "v_wrong")
MEAS_INT = (("fallen", 1), ("contact", 2), ("n_td", 2), ("k_td", 2), ("n_td_win", 2), ("n_d", 1))
MEAS_INT_SEG = ("n_steps_win", "reached_ws", "reached_we")
MEAS_BOOL = {"fallen", "contact", "reached_ws", "reached_we"}


def _offsets(fields):
    out, o = {}, 0
    for name, n in fields:
        out[name] = o
        o += n
    return out, o


_MF, M_SEG = _offsets(MEAS_FLOAT)
_MI, MI_SEG = _offsets(MEAS_INT)
(M_T_FALL, M_T_LIVE, M_X0, M_X_LIVE, M_T_LO, M_T_TD, M_X_TD, M_X_ANKLE_TD, M_V_STEP, M_STEP_LEN_LAST, M_T_DS,
 M_T_FLIGHT, M_S_TD, M_D_SQ_SUM, M_E_MET, M_LIM_IMP, M_T_WIN, M_GRF_EXC, M_GRF_PEAK, M_TD_FIRST, M_TD_LAST,
 M_TH_INT, M_TH_SQ_INT) = (_MF[n] for n, _ in MEAS_FLOAT)
(MS_STEP_LEN_SUM, MS_X_WS, MS_V_AVG, MS_T_REACH, MS_SEG_START, MS_V_REF, MS_V_WRONG) = range(7)
MI_FALLEN, MI_CONTACT, MI_N_TD, MI_K_TD, MI_N_TD_WIN, MI_N_D = (_MI[n] for n, _ in MEAS_INT)
MIS_N_STEPS_WIN, MIS_REACHED_WS, MIS_REACHED_WE = range(3)

# wparams indices the controller reads (compiled in)
for _name, _k in wparams.INDEX.items():  # W_<name>: the index of entry <name> in w
    globals()["W_" + _name] = _k
W_PRE_ST = wparams.INDEX["pre_st_HFL"]
W_PRE_SW = wparams.INDEX["pre_sw_HFL"]
if [wparams.NAMES[W_PRE_ST + m] for m in range(9)] != [f"pre_st_{m}" for m in MUSCLES] or \
        [wparams.NAMES[W_PRE_SW + m] for m in range(9)] != [f"pre_sw_{m}" for m in MUSCLES]:
    raise ValueError("wparams: the prestimulations must be consecutive in body.MUSCLES order")


def n_meas(n_seg: int) -> tuple[int, int]:
    """Lengths of the float and int measure rows for n_seg segments."""
    return M_SEG + len(MEAS_FLOAT_SEG) * n_seg, MI_SEG + len(MEAS_INT_SEG) * n_seg


def g_const() -> float:
    return float(G)
