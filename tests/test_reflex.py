"""Reflex controller: each module law, the phase machine, stimulation bounds, jit/vmap equivalence.

Expected values are computed by hand in the tests from the laws of facts §5.3 (written out here
again, not by calling the implementation); the measurement constants come from `CtrlConsts`, which
`test_measurement_constants_match_facts_table` checks against the facts §5.1 table.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from neuromech import body, reflex, wparams
from neuromech.body import MUSCLES
from neuromech.sensors import Sensors

# float32 controller: every expected value is a few products/sums of O(1) numbers, so float32
# rounding stays below ~1e-6; 1e-5 leaves margin without hiding a wrong term (terms are >= 0.02).
ATOL = 1e-5
# jit/vmap vs eager: XLA may fuse/reorder float32 ops; a few ulps of O(1) values.
ATOL_JIT = 1e-6
DEG = math.pi / 180
R, L = 0, 1  # leg indices
M = {m: i for i, m in enumerate(MUSCLES)}

@pytest.fixture(autouse=True)
def _strict_rank_promotion():
    """STYLE rule 19: silent broadcasting raises inside these tests."""
    with jax.numpy_rank_promotion("raise"):
        yield


CC = reflex.CtrlConsts.from_body(body.DEFAULT, dt=5e-4)
K = {n: float(getattr(CC, n)) for n in ("k_BFSH", "phi_ref_BFSH", "k_RF", "alpha_ref_RF", "k_HAM",
                                       "alpha_ref_HAM", "k_HFL", "phi_ref_HFL", "k_GLU", "phi_ref_GLU")}
CONTROL = jax.jit(reflex.control)  # one compile for the whole file (all inputs float32, same shapes)
F_MAX = body.DEFAULT.mtu.f_max


def w_with(**vals) -> jnp.ndarray:
    """w = 0 except the named entries (prestims 0 too, so the stim floor 0.01 marks 'no output')."""
    w = np.zeros(wparams.N_W)
    for n, x in vals.items():
        w[wparams.INDEX[n]] = x
    return jnp.asarray(w, dtype=jnp.float32)


def sensors(contact=(1, 0), load=(0, 0), f=None, l=None, v=None, theta=0.0, dtheta=0.0,
            phi_h=(math.pi, math.pi), phi_k=(math.pi, math.pi), d_ank=(0, 0), v_ank=(0, 0)) -> Sensors:
    """A Sensors with neutral values (no force, l_ce = 1, v_ce = 0) and the given overrides.

    f, l, v: dicts {(leg, "MUS"): value}; f in N.
    """
    arrs = {"f": np.zeros((2, 9)), "l": np.ones((2, 9)), "v": np.zeros((2, 9))}
    for key, upd in (("f", f), ("l", l), ("v", v)):
        for (leg, mus), x in (upd or {}).items():
            arrs[key][leg, M[mus]] = x
    a = lambda x: jnp.asarray(np.asarray(x, dtype=np.float32))  # noqa: E731
    return Sensors(f=a(arrs["f"]), l_ce=a(arrs["l"]), v_ce=a(arrs["v"]), load=a(load),
                   contact=a(contact), theta=a(theta), dtheta=a(dtheta), phi_h=a(phi_h),
                   phi_k=a(phi_k), d_ank=a(d_ank), v_ank=a(v_ank))


def state(**flags) -> reflex.CtrlState:
    """A CtrlState with the given (2,) bool latches; the rest False."""
    s = reflex.init_state()
    return s.replace(**{k: jnp.asarray(v, dtype=bool) for k, v in flags.items()})


def mod(d_alpha=0.0, d_theta=0.0) -> reflex.Modulation:
    return reflex.Modulation(d_alpha_tgt=jnp.asarray(np.float32(d_alpha)),
                             d_theta_tgt=jnp.asarray(np.float32(d_theta)))


def run(w, s, cs=None, m=None):
    stim, cs2, info = CONTROL(CC, w, s, cs if cs is not None else reflex.init_state(), m or mod())
    return np.asarray(stim, dtype=np.float64), cs2, info


def expect(stim, leg, want: dict, floor_others=True):
    """stim[leg] equals `want` on the named muscles and the floor 0.01 elsewhere."""
    for mus in MUSCLES:
        target = want.get(mus, 0.01 if floor_others else None)
        if target is not None:
            assert stim[leg, M[mus]] == pytest.approx(target, abs=ATOL), f"leg {leg} {mus}"


# Target lengths of the swing laws at alpha_tgt (trunk frame), facts §5.3 / §5.1.
def l_rf_tgt(a):
    return 1 + K["k_RF"] * (a - K["alpha_ref_RF"])


def l_ham_tgt(a, d_alpha):
    return 1 - K["k_HAM"] * (a + d_alpha - K["alpha_ref_HAM"])


A70 = 70 * DEG


def test_measurement_constants_match_facts_table():
    # facts §5.1 table (rounded there to 4 digits / 0.1 deg)
    assert K["k_BFSH"] == pytest.approx(0.1988, abs=5e-5)
    assert K["k_RF"] == pytest.approx(0.2400, abs=5e-5)
    assert K["k_HAM"] == pytest.approx(0.3271, abs=5e-5)
    assert K["k_HFL"] == pytest.approx(0.3653, abs=5e-5)
    assert K["k_GLU"] == pytest.approx(0.3625, abs=5e-5)
    for n, deg in (("phi_ref_BFSH", 168.9), ("alpha_ref_RF", 135.5), ("alpha_ref_HAM", 43.4),
                   ("phi_ref_HFL", 162.7), ("phi_ref_GLU", 118.5)):
        assert K[n] / DEG == pytest.approx(deg, abs=0.05), n
    np.testing.assert_allclose(np.asarray(CC.f_max), F_MAX, rtol=1e-6)
    cc32 = reflex.CtrlConsts.from_body(body.DEFAULT, dt=5e-4, dtype=jnp.float32)
    assert cc32.k_RF.dtype == jnp.float32 and cc32.f_max.dtype == jnp.float32
    assert cc32.dt == 5e-4


def test_prestimulation_is_stance_set_in_stance_and_swing_set_in_swing():
    vals = {f"pre_st_{m}": 0.02 + 0.01 * i for i, m in enumerate(MUSCLES)}
    vals |= {f"pre_sw_{m}": 0.3 + 0.02 * i for i, m in enumerate(MUSCLES)}
    stim, _, _ = run(w_with(**vals), sensors(contact=(1, 0)))
    np.testing.assert_allclose(stim[R], [0.02 + 0.01 * i for i in range(9)], atol=ATOL)
    np.testing.assert_allclose(stim[L], [0.3 + 0.02 * i for i in range(9)], atol=ATOL)


def test_M1_positive_force_feedback_in_stance_only():
    w = w_with(G_GLU_st=1.0, G_VAS_st=1.2, G_SOL_st=1.2)
    f = {(leg, m): x for leg in (R, L) for m, x in (("GLU", 750.0), ("VAS", 3000.0), ("SOL", 1000.0))}
    stim, _, _ = run(w, sensors(contact=(1, 0), f=f))
    # F/F_max = 750/1500, 3000/6000, 1000/4000
    expect(stim, R, {"GLU": 1.0 * 0.5, "VAS": 1.2 * 0.5, "SOL": 1.2 * 0.25})
    expect(stim, L, {})  # swing leg: M1 off


def test_M2_knee_hyperextension_laws():
    w = w_with(G_HAM_st=1.0, G_VAS_st=1.2, G_BFSH_VAS=0.5, loff_BFSH_VAS=1.0, G_BFSH=2.0,
               loff_BFSH=1.1, G_GAS_st=1.22)
    f = {(R, "HAM"): 1500.0, (R, "VAS"): 3000.0, (R, "GAS"): 750.0}
    stim, _, _ = run(w, sensors(contact=(1, 0), f=f, l={(R, "BFSH"): 1.3}))
    expect(stim, R, {
        "HAM": 1.0 * 1500 / 3000,
        "VAS": 1.2 * 0.5 - 0.5 * (1.3 - 1.0),   # M1 minus G_BFSH->VAS [l_BFSH - l_off]+
        "BFSH": 2.0 * (1.3 - 1.1),
        "GAS": 1.22 * 750 / 1500,
    })


def test_M3_trunk_pd_scaled_by_ipsilateral_load_and_theta_modulation():
    w = w_with(kp_HFL=1.0, kd_HFL=0.3, kp_GLU=0.5, kd_GLU=0.1, k_GLU_HAM=2.0, theta_ref=0.02)
    # forward lean beyond theta_ref: GLU/HAM extend the hip, HFL silent
    stim, _, _ = run(w, sensors(contact=(1, 0), load=(0.8, 0.0), theta=0.1, dtheta=0.2))
    e = 0.1 - 0.02
    expect(stim, R, {"GLU": 0.8 * (0.5 * e + 0.1 * 0.2), "HAM": 0.8 * 2.0 * (0.5 * e + 0.1 * 0.2)})
    # backward lean: HFL = L [-kp e - kd dtheta]+, GLU/HAM clipped to 0
    stim, _, _ = run(w, sensors(contact=(1, 0), load=(0.8, 0.0), theta=-0.1, dtheta=0.2))
    expect(stim, R, {"HFL": 0.8 * (-1.0 * (-0.1 - 0.02) - 0.3 * 0.2)})
    # C5 modulation adds d_theta_tgt to theta_ref
    stim, _, info = run(w, sensors(contact=(1, 0), load=(0.8, 0.0), theta=0.1, dtheta=0.2),
                        m=mod(d_theta=0.05))
    assert float(info.theta_ref) == pytest.approx(0.07, abs=1e-7)
    expect(stim, R, {"GLU": 0.8 * (0.5 * (0.1 - 0.07) + 0.1 * 0.2),
                     "HAM": 0.8 * 2.0 * (0.5 * (0.1 - 0.07) + 0.1 * 0.2)})


def test_M4_adds_contralateral_swing_module_outputs_while_contra_swings():
    d_alpha = 0.1
    w = w_with(alpha_0=A70, d_alpha=d_alpha, l_clr=0.85, G_RF_HFL=2.0, G_HAM_GLU=3.0,
               G_HAM_sw=4.0, Gv_VAS_RF=0.6, g_GLUc_HFL=0.5, g_HAMc_HFL=0.25, g_HFLc_GLU=0.4,
               g_RFc_GLU=0.2, k_GLU_HAM=1.5)
    l = {(L, "RF"): l_rf_tgt(A70) + 0.1, (L, "HAM"): l_ham_tgt(A70, d_alpha) + 0.05}
    # left leg in Sw1: its HFL = M6 = 2*0.1, GLU = M6 = 3*0.05; HAM (M9), RF (M8) off
    stim, _, _ = run(w, sensors(contact=(1, 0), l=l))
    hfl_c, glu_c = 2.0 * 0.1, 3.0 * 0.05
    expect(stim, L, {"HFL": hfl_c, "GLU": glu_c})
    glu4 = 0.4 * hfl_c
    expect(stim, R, {"HFL": 0.5 * glu_c, "GLU": glu4, "HAM": 1.5 * glu4})
    # left leg in Sw2 + Sw3: HAM = M9 = 4*0.05, RF = M8 = 0.6*0.5 also feed M4
    v = {(L, "VAS"): 0.5, (L, "HAM"): 0.1}  # v_HAM > 0 keeps Sw4 off
    stim, _, info = run(w, sensors(contact=(1, 0), l=l, v=v), cs=state(sw1_end=[False, True],
                                                                         sw3=[False, True]))
    assert np.asarray(info.sw)[L].tolist() == [False, True, True, False]
    ham_c, rf_c = 4.0 * 0.05, 0.6 * 0.5
    expect(stim, L, {"HFL": hfl_c, "GLU": glu_c, "HAM": ham_c, "RF": rf_c})
    glu4 = 0.4 * hfl_c + 0.2 * rf_c
    expect(stim, R, {"HFL": 0.5 * glu_c + 0.25 * ham_c, "GLU": glu4, "HAM": 1.5 * glu4})
    # contralateral leg in stance (double support): M4 off
    stim, _, _ = run(w, sensors(contact=(1, 1), l=l))
    expect(stim, R, {})
    # flight: the left leg still swings, but the right leg is not in stance: M4 off. The right
    # leg's own M6 is silenced by lengths below its targets.
    l_fl = {**l, (R, "RF"): l_rf_tgt(A70) - 0.1, (R, "HAM"): l_ham_tgt(A70, d_alpha) - 0.1}
    stim, _, info = run(w, sensors(contact=(0, 0), l=l_fl))
    assert bool(info.flight)
    expect(stim, R, {})
    expect(stim, L, {"HFL": hfl_c, "GLU": glu_c})


def test_M5_ankle_flexion_stance_and_swing_forms():
    w = w_with(G_TA_st=1.1, loff_TA_st=0.6, G_SOL_TA=0.4, G_TA_sw=2.0, loff_TA_sw=0.7)
    f = {(R, "SOL"): 400.0, (L, "SOL"): 400.0}
    stim, _, _ = run(w, sensors(contact=(1, 0), f=f, l={(R, "TA"): 0.9, (L, "TA"): 0.9}))
    expect(stim, R, {"TA": 1.1 * (0.9 - 0.6) - 0.4 * 400 / 4000})
    expect(stim, L, {"TA": 2.0 * (0.9 - 0.7)})   # no SOL->TA inhibition in swing


def test_M6_swing_hip_pd_on_rf_and_ham_with_alpha_tgt_modulation():
    d_alpha = 0.1
    w = w_with(alpha_0=A70, d_alpha=d_alpha, l_clr=0.85, G_RF_HFL=2.0, Gv_RF_HFL=0.5,
               G_HAM_GLU=3.0, Gv_HAM_GLU=0.5)
    l = {(L, "RF"): l_rf_tgt(A70) + 0.1, (L, "HAM"): l_ham_tgt(A70, d_alpha) + 0.1}
    v = {(L, "RF"): -0.2, (L, "HAM"): -0.1}
    stim, _, _ = run(w, sensors(contact=(1, 0), l=l, v=v))
    expect(stim, L, {"HFL": 2.0 * 0.1 + 0.5 * (-0.2), "GLU": 3.0 * 0.1 + 0.5 * (-0.1)})
    expect(stim, R, {})  # stance leg, single support: no M6
    # C4: d_alpha_tgt raises alpha_tgt, so both target lengths move by k * 0.1
    stim, _, _ = run(w, sensors(contact=(1, 0), l=l, v=v), m=mod(d_alpha=0.1))
    expect(stim, L, {"HFL": 2.0 * (0.1 - K["k_RF"] * 0.1) - 0.1,
                     "GLU": 3.0 * (0.1 + K["k_HAM"] * 0.1) - 0.05})
    # trunk lean theta: the swing modules get alpha_tgt - theta
    stim, _, _ = run(w, sensors(contact=(1, 0), l=l, v=v, theta=0.05))
    expect(stim, L, {"HFL": 2.0 * (0.1 + K["k_RF"] * 0.05) - 0.1,
                     "GLU": 3.0 * (0.1 - K["k_HAM"] * 0.05) - 0.05})


def test_supraspinal_alpha_tgt_uses_contralateral_ankle_distance_and_velocity():
    w = w_with(alpha_0=A70, C_d=0.2, C_v=0.1, l_clr=0.85)
    s = sensors(contact=(1, 0), d_ank=(0.3, -0.1), v_ank=(0.5, 2.0), theta=0.04,
                phi_h=(190 * DEG, 160 * DEG), phi_k=(170 * DEG, 150 * DEG))
    _, _, info = run(w, s, m=mod(d_alpha=0.02))
    want_r = A70 - 0.2 * (-0.1) - 0.1 * 2.0 + 0.02   # right leg's target from the left ankle
    want_l = A70 - 0.2 * 0.3 - 0.1 * 0.5 + 0.02
    np.testing.assert_allclose(np.asarray(info.alpha_tgt_leg), [want_r, want_l], atol=1e-6)
    assert float(info.alpha_tgt) == pytest.approx(want_l, abs=1e-6)   # the swing leg's target
    np.testing.assert_allclose(np.asarray(info.alpha),
                               [(190 - 85) * DEG + 0.04, (160 - 75) * DEG + 0.04], atol=1e-6)


def test_M7_knee_flexion_only_in_Sw1():
    w = w_with(Gv_RF_BFSH=1.5, l_clr=0.85)
    s = sensors(contact=(1, 0), v={(L, "RF"): -0.3})
    stim, _, info = run(w, s)
    assert int(info.swing_phase[L]) == 1
    expect(stim, L, {"BFSH": 1.5 * 0.3})
    stim, _, info = run(w, s, cs=state(sw1_end=[False, True]))  # Sw2: M7 off
    assert int(info.swing_phase[L]) == 2
    expect(stim, L, {})


def test_M8_knee_damping_and_hold_in_Sw2():
    w = w_with(alpha_0=A70, l_clr=0.85, Gv_VAS_RF=0.5, Gv_BFSH=2.0)
    # l_RF above the Sw2 end threshold keeps Sw2 on; l_HAM short keeps Sw3 off
    l = {(L, "RF"): l_rf_tgt(A70) + 0.05, (L, "HAM"): 0.7}
    v = {(L, "VAS"): 0.4, (L, "BFSH"): 0.5, (L, "RF"): 0.1}
    stim, _, info = run(w, sensors(contact=(1, 0), l=l, v=v), cs=state(sw1_end=[False, True]))
    assert np.asarray(info.sw)[L].tolist() == [False, True, False, False]
    bfsh = 2.0 * 0.5 * (0.5 / K["k_BFSH"] + 0.1 / K["k_RF"]) * (0.05 / K["k_RF"])
    expect(stim, L, {"RF": 0.5 * 0.4, "BFSH": bfsh})


def test_M9_leg_stop_and_threshold_coupling_in_Sw3():
    d_alpha = 12 * DEG
    w = w_with(alpha_0=A70, d_alpha=d_alpha, l_clr=0.85, G_HAM_sw=5.0, G_HAM_BFSH=2.0,
               G_HAM_GAS=3.0, S_thr=0.65)
    l = {(L, "HAM"): l_ham_tgt(A70, d_alpha) + 0.15}
    cs = state(sw1_end=[False, True], sw2_end=[False, True], sw3=[False, True])
    stim, _, info = run(w, sensors(contact=(1, 0), l=l, v={(L, "HAM"): 0.1}), cs=cs)
    assert int(info.swing_phase[L]) == 3
    ham = 5.0 * 0.15
    expect(stim, L, {"HAM": ham, "BFSH": 2.0 * (ham - 0.65), "GAS": 3.0 * (ham - 0.65)})


def test_M10_stance_preparation_in_Sw4():
    w = w_with(alpha_0=A70, l_clr=0.85, G_HFL_sw=1.0, G_GLU_sw=0.5, G_VAS_sw=0.5, loff_VAS_sw=0.6)
    phi_h_tgt = math.pi / 2 + A70
    l = {(L, "HFL"): 1 + K["k_HFL"] * (phi_h_tgt - K["phi_ref_HFL"]) + 0.2,
         (L, "GLU"): 1 - K["k_GLU"] * (phi_h_tgt - K["phi_ref_GLU"]) + 0.3,
         (L, "VAS"): 1.0}
    cs = state(sw1_end=[False, True], sw2_end=[False, True], sw3=[False, True], sw4=[False, True])
    stim, _, info = run(w, sensors(contact=(1, 0), l=l), cs=cs)
    assert int(info.swing_phase[L]) == 4
    expect(stim, L, {"HFL": 1.0 * 0.2, "GLU": 0.5 * 0.3, "VAS": 0.5 * (1.0 - 0.6)})


def test_transition_scales_stance_reflexes_and_adds_M6_M7_in_double_support():
    w = w_with(alpha_0=A70, l_clr=0.85, G_GLU_st=1.0, G_SOL_st=1.2, T_st=1.5, T_sw=2.0,
               G_RF_HFL=2.0, Gv_RF_BFSH=1.0)
    f = {(leg, m): x for leg in (R, L) for m, x in (("GLU", 750.0), ("SOL", 1000.0))}
    l = {(leg, "RF"): l_rf_tgt(A70) + 0.1 for leg in (R, L)}
    v = {(R, "RF"): -0.2}
    # right leg 50 deg from its target, left leg on it: the right leg is selected to swing
    kw = dict(contact=(1, 1), f=f, l=l, v=v, phi_h=(210 * DEG, 160 * DEG), phi_k=(math.pi,) * 2)
    stim, _, info = run(w, sensors(load=(0.5, 0.4), **kw))
    assert np.asarray(info.selected).tolist() == [True, False]
    assert np.asarray(info.transition).tolist() == [True, False]
    expect(stim, R, {"GLU": 0.5 * (1 - 1.5 * 0.4), "SOL": 1.2 * 0.25,   # SOL not scaled
                     "HFL": 2.0 * 0.4 * 2.0 * 0.1, "BFSH": 2.0 * 0.4 * 1.0 * 0.2})
    expect(stim, L, {"GLU": 0.5, "SOL": 0.3})                            # not selected
    # T_st L_c > 1: the scaling clips at 0
    stim, _, _ = run(w, sensors(load=(0.5, 0.9), **kw))
    assert stim[R, M["GLU"]] == pytest.approx(0.01, abs=ATOL)


def test_phase_machine_on_scripted_contact_sequence():
    w = jnp.asarray(wparams.defaults(), dtype=jnp.float32)   # alpha_0 70 deg, d_alpha 12 deg
    # thresholds at alpha_tgt = 70 deg (d = v = theta = 0), from facts §5.1
    phi_clr = math.acos((2 * 0.46 ** 2 - 0.85 ** 2) / (2 * 0.46 ** 2))
    thr1 = 1 + K["k_BFSH"] * (phi_clr - K["phi_ref_BFSH"])   # ~0.882: Sw1 ends below
    thr2 = l_rf_tgt(A70)                                       # ~0.726: Sw2 ends below
    thr3 = l_ham_tgt(A70, 12 * DEG)                            # ~0.780: Sw3 latches above
    assert 0.85 < thr1 < 1.0 and 0.7 < thr2 < 1.0 and 0.7 < thr3 < 0.85
    base = dict(l={(R, "BFSH"): 1.0, (R, "RF"): 1.0, (R, "HAM"): 0.7},
                v={(R, "HAM"): 0.2})
    # (contact, phi_h deg, length/velocity overrides of the right leg) -> expectations
    script = [
        ((1, 0), (190, 170), {}),
        ((1, 1), (190, 170), {}),                          # DS onset: right 30 deg off, left 10
        ((1, 1), (165, 210), {}),                          # left now deviates more: still right
        ((0, 1), (165, 210), {}),                          # right lifts off: Sw1
        ((0, 1), (165, 210), {"l": {(R, "BFSH"): 0.85}}),  # knee flexed to phi_clr: Sw2
        ((0, 1), (165, 210), {}),                          # BFSH long again: stays latched
        ((0, 1), (165, 210), {"l": {(R, "HAM"): 0.85}}),   # alpha < tgt + d_alpha: Sw3 (+Sw2)
        ((0, 1), (165, 210), {"l": {(R, "HAM"): 0.85, (R, "RF"): 0.7}}),   # alpha < tgt: Sw2 ends
        ((0, 1), (165, 210), {"l": {(R, "HAM"): 0.85}, "v": {(R, "HAM"): -0.1}}),  # retract: Sw4
        ((0, 1), (165, 210), {}),                          # latched
        ((0, 0), (165, 210), {}),                          # flight
        ((1, 0), (165, 210), {}),                          # right lands
        ((0, 1), (165, 210), {"l": {(R, "HAM"): 0.85}}),   # new swing: back to Sw1, no Sw3
    ]
    want = [  # swing_phase, sw[R], selected, ds, flight
        ([0, 1], [0, 0, 0, 0], [0, 0], 0, 0),
        ([0, 0], [0, 0, 0, 0], [1, 0], 1, 0),
        ([0, 0], [0, 0, 0, 0], [1, 0], 1, 0),
        ([1, 0], [1, 0, 0, 0], [0, 0], 0, 0),
        ([2, 0], [0, 1, 0, 0], [0, 0], 0, 0),
        ([2, 0], [0, 1, 0, 0], [0, 0], 0, 0),
        ([3, 0], [0, 1, 1, 0], [0, 0], 0, 0),
        ([3, 0], [0, 0, 1, 0], [0, 0], 0, 0),
        ([4, 0], [0, 0, 1, 1], [0, 0], 0, 0),
        ([4, 0], [0, 0, 1, 1], [0, 0], 0, 0),
        ([4, 1], [0, 0, 1, 1], [0, 0], 0, 1),
        ([0, 1], [0, 0, 0, 0], [0, 0], 0, 0),
        ([1, 0], [1, 0, 0, 0], [0, 0], 0, 0),
    ]
    cs = reflex.init_state()
    for k, ((contact, phi_h, over), (ph, sw_r, sel, ds, fl)) in enumerate(zip(script, want)):
        l = {**base["l"], **over.get("l", {})}
        v = {**base["v"], **over.get("v", {})}
        s = sensors(contact=contact, l=l, v=v, phi_h=(phi_h[0] * DEG, phi_h[1] * DEG))
        _, cs, info = run(w, s, cs=cs)
        got = (np.asarray(info.swing_phase).tolist(), np.asarray(info.sw)[R].astype(int).tolist(),
               np.asarray(info.selected).astype(int).tolist(), int(info.double_support), int(info.flight))
        assert got == (ph, sw_r, sel, ds, fl), f"step {k}: got {got}"
        assert np.asarray(info.stance).astype(int).tolist() == list(contact), f"step {k}"
        if k == 10:  # flight: the reported target is the right leg's (further into its swing)
            assert float(info.alpha_tgt) == pytest.approx(float(info.alpha_tgt_leg[R]))
        if k == 11:  # stance clears every latch
            assert not any(np.asarray(x)[R] for x in (cs.sw1_end, cs.sw2_end, cs.sw3, cs.sw4))


def test_reset_into_double_support_selects_a_swing_leg_on_the_first_call():
    w = jnp.asarray(wparams.defaults(), dtype=jnp.float32)
    s = sensors(contact=(1, 1), phi_h=(170 * DEG, 200 * DEG))  # alpha 80 vs 110 deg, target 70
    _, _, info = run(w, s, cs=reflex.init_state())
    assert np.asarray(info.selected).tolist() == [False, True]


def _random_inputs(seed: int, n: int):
    """n random sensor sets (wide, partly unphysical ranges), states, modulations and w in bounds."""
    rng = np.random.default_rng(seed)
    u = lambda shape, lo, hi: jnp.asarray(rng.uniform(lo, hi, (n, *shape)), jnp.float32)  # noqa: E731
    s = Sensors(f=u((2, 9), 0.0, 1.5) * jnp.asarray(F_MAX, jnp.float32)[None, None, :],
                l_ce=u((2, 9), 0.3, 1.8), v_ce=u((2, 9), -8.0, 8.0),
                load=u((2,), 0.0, 3.0), contact=jnp.round(u((2,), 0.0, 1.0)),
                theta=u((), -0.5, 0.5), dtheta=u((), -3.0, 3.0),
                phi_h=u((2,), 120 * DEG, 230 * DEG), phi_k=u((2,), 60 * DEG, 180 * DEG),
                d_ank=u((2,), -0.6, 0.6), v_ank=u((2,), -5.0, 5.0))
    cs = reflex.CtrlState(*(jnp.asarray(rng.random((n, 2)) < 0.5) for _ in range(6)))
    m = reflex.Modulation(d_alpha_tgt=u((), -0.3, 0.3), d_theta_tgt=u((), -0.2, 0.2))
    lo, hi, lg = wparams.lower(), wparams.upper(), wparams.is_log()
    z = rng.random((n, wparams.N_W))
    safe_lo = np.where(lg, lo, 1.0)
    w = np.where(lg, safe_lo * (hi / safe_lo) ** z, lo + (hi - lo) * z)
    return s, cs, m, jnp.asarray(w, dtype=jnp.float32)


N_BATCH = 8
# one compiled batched controller shared by the two tests below (compiling it costs seconds)
CONTROL_BATCH = jax.jit(jax.vmap(reflex.control, in_axes=(None, 0, 0, 0, 0)))


def test_stimulation_always_within_0p01_and_1():
    stims = []
    for k in range(64):  # 512 random members in batches of N_BATCH
        s, cs, m, w = _random_inputs(100 + k, N_BATCH)
        if k % 2:
            w = w * 30.0  # also far outside the bounds (gains x30)
        stims.append(np.asarray(CONTROL_BATCH(CC, w, s, cs, m)[0]))
    stim = np.concatenate(stims)
    assert np.all(np.isfinite(stim))
    assert stim.min() >= 0.01 - 1e-7 and stim.max() <= 1.0 + 1e-7
    # not trivially clipped: outputs spread over the range
    assert (stim > 0.02).mean() > 0.2 and (stim < 0.99).mean() > 0.2


def test_jit_vmap_over_8_w_equals_eager_per_member():
    s, cs, m, w = _random_inputs(2, N_BATCH)
    got = CONTROL_BATCH(CC, w, s, cs, m)
    take = lambda tree, i: jax.tree.map(lambda x: x[i], tree)  # noqa: E731
    for i in range(N_BATCH):
        want = reflex.control(CC, w[i], take(s, i), take(cs, i), take(m, i))  # eager, unbatched
        for (path, b), a in zip(jax.tree_util.tree_leaves_with_path(want), jax.tree.leaves(take(got, i))):
            name = f"member {i} {jax.tree_util.keystr(path)}"
            if np.asarray(b).dtype.kind == "f":
                np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=ATOL_JIT, rtol=0,
                                           err_msg=name)
            else:
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
    # the members really differ (the comparison would be weak otherwise)
    assert np.ptp(np.asarray(got[0]), axis=0).max() > 0.05
