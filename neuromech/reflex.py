"""Song & Geyer 2015 reflex controller (sagittal): phase machine, supraspinal targets, modules M1-M10.

`control(cc, w, sens, cs, mod)` maps the delayed sensors of one time step to the (2, 9) muscle
stimulations. It is written for one rollout member, legs on the first axis (0 = right, 1 = left),
muscles in `body.MUSCLES` order, with no Python control flow on traced values (jit/vmap safe).
The laws are the muscle-space form of facts §5.3 (NT-lib); every CHOICE is listed in
docs/controller.md. The efferent delay of the stimulations is applied by the environment.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from neuromech import wparams
from neuromech.body import MUSCLES, Body
from neuromech.sensors import Sensors

_DEG = math.pi / 180.0
HFL, GLU, HAM, RF, VAS, BFSH, GAS, SOL, TA = (
    MUSCLES.index(m) for m in ("HFL", "GLU", "HAM", "RF", "VAS", "BFSH", "GAS", "SOL", "TA"))
S_MIN, S_MAX = 0.01, 1.0  # facts §5: final stimulation clipped to [0.01, 1]

# NT-ctrl fitted factors of the measurement constants (facts §5.1): k = factor * r rho / l_opt and
# reference angle = factor * nominal angle. Kept as data so that `from_body` reproduces the table.
_K_FACTOR = {"BFSH": 0.8520, "RF": 0.7999, "HAM": 0.8178, "HFL": 1.0045, "GLU": 0.9969}


SWING_ALPHA = ("muscle", "joint")  # CtrlConsts.swing_alpha


def _f(x, dtype=None) -> jax.Array:
    """A non-weak float array of `dtype` (default: float32, or float64 under x64)."""
    return jnp.asarray(np.asarray(x, dtype=np.float64), dtype=dtype)


@struct.dataclass
class CtrlConsts:
    """Host-built constants of the controller (never searched).

    Attributes (SI, radians):
      k_BFSH, phi_ref_BFSH: l_BFSH ~ 1 + k_BFSH (phi_k - phi_ref_BFSH)          (1/rad, rad)
      k_RF, alpha_ref_RF:   l_RF ~ 1 + k_RF (alpha - alpha_ref_RF), trunk frame  (1/rad, rad)
      k_HAM, alpha_ref_HAM: l_HAM ~ 1 - k_HAM (alpha - alpha_ref_HAM)            (1/rad, rad)
      k_HFL, phi_ref_HFL:   l_HFL ~ 1 + k_HFL (phi_h - phi_ref_HFL)              (1/rad, rad)
      k_GLU, phi_ref_GLU:   l_GLU ~ 1 - k_GLU (phi_h - phi_ref_GLU)              (1/rad, rad)
      l_thigh, l_shank:     segment lengths for phi_clr (m)
      f_max:                (9,) N, to normalise force feedback (gains in w are per F/F_max)
      dt:                   s, control step (static; the laws themselves are memoryless)
    """

    k_BFSH: jax.Array
    phi_ref_BFSH: jax.Array
    k_RF: jax.Array
    alpha_ref_RF: jax.Array
    k_HAM: jax.Array
    alpha_ref_HAM: jax.Array
    k_HFL: jax.Array
    phi_ref_HFL: jax.Array
    k_GLU: jax.Array
    phi_ref_GLU: jax.Array
    l_thigh: jax.Array
    l_shank: jax.Array
    f_max: jax.Array
    dt: float = struct.field(pytree_node=False, default=5e-4)
    # what the swing modules' position maps read (facts §5.1, gap 7; `swing_lengths`): "muscle", the fibre
    # lengths of RF, HAM, BFSH, HFL, GLU (NT-lib, the default); "joint", the same maps' values of the joint
    # angles, alpha = phi_h - phi_k / 2 (OR and MA's joint-angle form)
    swing_alpha: str = struct.field(pytree_node=False, default="muscle")

    @classmethod
    def from_body(cls, body: Body, dt: float, dtype=None, swing_alpha: str = "muscle") -> "CtrlConsts":
        """Measurement constants of facts §5.1 from the S14 geometry in `body` (NT-ctrl definitions).

        dtype: float dtype of the array fields (default float32, float64 under x64); pass the
        environment's dtype so that the controller does not promote float32 sensors.
        swing_alpha: "muscle" or "joint" (the field of that name).
        """
        if swing_alpha not in SWING_ALPHA:
            raise ValueError(f"swing_alpha {swing_alpha!r} is not one of {', '.join(SWING_ALPHA)}")
        t = body.mtu
        i = {m: MUSCLES.index(m) for m in MUSCLES}
        hip, knee = 0, 1

        def k(m: str, j: int) -> float:  # facts §5.1: factor * r * rho / l_opt
            return _K_FACTOR[m] * t.r_max[i[m], j] * t.rho[i[m], j] / t.l_opt[i[m]]

        ref = t.phi_ref_deg
        rf_mid = ref[i["RF"], hip] - ref[i["RF"], knee] / 2      # deg, alpha at the RF reference
        ham_mid = ref[i["HAM"], hip] - ref[i["HAM"], knee] / 2   # deg, alpha at the HAM reference
        c = lambda x: _f(x, dtype)  # noqa: E731
        return cls(
            k_BFSH=c(k("BFSH", knee)),                                  # facts §5.1: 0.1988 /rad
            phi_ref_BFSH=c(1.0557 * ref[i["BFSH"], knee] * _DEG),       # 1.0557*160 = 168.9 deg
            k_RF=c(k("RF", hip)),                                       # 0.2400 /rad
            alpha_ref_RF=c(1.2605 * rf_mid * _DEG),                     # 1.2605*(170-125/2) = 135.5 deg
            k_HAM=c(k("HAM", hip)),                                     # 0.3271 /rad
            alpha_ref_HAM=c(0.7239 * ham_mid * _DEG),                   # 0.7239*(150-180/2) = 43.4 deg
            k_HFL=c(k("HFL", hip)),                                     # 0.3653 /rad
            phi_ref_HFL=c(1.0170 * ref[i["HFL"], hip] * _DEG),          # 1.0170*160 = 162.7 deg
            k_GLU=c(k("GLU", hip)),                                     # 0.3625 /rad
            phi_ref_GLU=c(0.9876 * ref[i["GLU"], hip] * _DEG),          # 0.9876*120 = 118.5 deg
            l_thigh=c(body.seg.l_thigh),
            l_shank=c(body.seg.l_shank),
            f_max=c(t.f_max),
            dt=float(dt),
            swing_alpha=swing_alpha,
        )


@struct.dataclass
class CtrlState:
    """Per-leg phase latches carried from step to step (all (2,) bool).

      stance_prev: stance flag of the previous call (detects the onset of double support)
      selected:    leg picked to swing in the current double support (latched at its onset)
      sw1_end:     Sw1 (knee flexion) has ended in this swing (l_BFSH reached the phi_clr threshold)
      sw2_end:     Sw2 (knee hold) has ended in this swing (l_RF reached the alpha_tgt threshold)
      sw3:         Sw3 (leg stop) latched on in this swing
      sw4:         Sw4 (stance preparation) latched on in this swing
    All swing latches are cleared whenever the leg is in stance, so each swing starts in Sw1.
    """

    stance_prev: jax.Array
    selected: jax.Array
    sw1_end: jax.Array
    sw2_end: jax.Array
    sw3: jax.Array
    sw4: jax.Array


def init_state() -> CtrlState:
    """State at reset: no leg selected, no swing latch set, previous stance False for both legs.

    stance_prev = False makes a reset into double support count as its onset, so the swing leg is
    selected on the first call.
    """
    z = jnp.zeros((2,), dtype=bool)
    return CtrlState(stance_prev=z, selected=z, sw1_end=z, sw2_end=z, sw3=z, sw4=z)


@struct.dataclass
class Modulation:
    """Speed-change strategy inputs C4/C5 (paper §II-B.3), () rad each, added to the targets."""

    d_alpha_tgt: jax.Array  # rad, added to alpha_tgt (C4)
    d_theta_tgt: jax.Array  # rad, added to theta_ref (C5)

    @classmethod
    def zero(cls) -> "Modulation":
        return cls(d_alpha_tgt=_f(0.0), d_theta_tgt=_f(0.0))


@struct.dataclass
class CtrlInfo:
    """What the controller decided this step (for measures, strategies and plots).

      stance:         (2,) bool, delayed contact > 0.5
      double_support: () bool, both legs in stance
      flight:         () bool, neither leg in stance
      selected:       (2,) bool, leg picked to swing in double support (False outside it)
      transition:     (2,) bool, sw0 = stance & double support & selected
      swing_phase:    (2,) int32, 0 stance, 1..4 = latest swing sub-phase entered (Sw1..Sw4)
      sw:             (2, 4) bool, which of Sw1..Sw4 are active (Sw2 and Sw3, Sw3 and Sw4 overlap)
      alpha:          (2,) rad, leg angle in the global frame (phi_h - phi_k/2 + theta)
      alpha_tgt_leg:  (2,) rad, global target of each leg (from the contralateral ankle)
      alpha_tgt:      () rad, global target of the leg that swings (or is selected to swing);
                      in flight the leg further into its swing
      theta_ref:      () rad, trunk lean reference used by M3 (w.theta_ref + d_theta_tgt)
    """

    stance: jax.Array
    double_support: jax.Array
    flight: jax.Array
    selected: jax.Array
    transition: jax.Array
    swing_phase: jax.Array
    sw: jax.Array
    alpha: jax.Array
    alpha_tgt_leg: jax.Array
    alpha_tgt: jax.Array
    theta_ref: jax.Array


def _pos(x):
    return jnp.maximum(x, 0.0)  # [x]+


def _neg(x):
    return jnp.minimum(x, 0.0)  # [x]-


def swing_lengths(cc: CtrlConsts, l, sens: Sensors):
    """(2, 9) the normalised fibre lengths that the swing modules' position terms and the Sw1-Sw3 thresholds
    read. "muscle" (NT-lib): the sensed l_CE / l_opt. "joint": for RF and HAM the linear map of facts §5.1 at
    the leg angle alpha = phi_h - phi_k / 2 (trunk frame), for BFSH at phi_k and for HFL and GLU at phi_h, so
    that every threshold and target is the joint-angle one of OR and MA (l_RF <= its target iff alpha <=
    alpha_tgt, and so on) with the gains in their muscle-length units; the other muscles' entries unchanged."""
    if cc.swing_alpha == "muscle":
        return l
    alpha = sens.phi_h - 0.5 * sens.phi_k
    return (l.at[:, RF].set(1.0 + cc.k_RF * (alpha - cc.alpha_ref_RF))
            .at[:, HAM].set(1.0 - cc.k_HAM * (alpha - cc.alpha_ref_HAM))
            .at[:, BFSH].set(1.0 + cc.k_BFSH * (sens.phi_k - cc.phi_ref_BFSH))
            .at[:, HFL].set(1.0 + cc.k_HFL * (sens.phi_h - cc.phi_ref_HFL))
            .at[:, GLU].set(1.0 - cc.k_GLU * (sens.phi_h - cc.phi_ref_GLU)))


def _swing_terms(cc: CtrlConsts, p, l, v, a_tgt):
    """Swing-module laws M6-M10 per leg, before phase gating; each value (2,).

    a_tgt: (2,) rad, alpha_tgt in the trunk frame. l, v: (2, 9) normalised fiber length / velocity.
    """
    l_rf_tgt = 1.0 + cc.k_RF * (a_tgt - cc.alpha_ref_RF)                     # facts §5.3 M6, §5.1 Sw2
    # CHOICE (NT-lib, facts gap 7): the GLU target of M6 includes d_alpha, like M9 and Sw3.
    l_ham_tgt = 1.0 - cc.k_HAM * (a_tgt + p.d_alpha - cc.alpha_ref_HAM)       # facts §5.3 M6/M9
    d_rf = l[:, RF] - l_rf_tgt
    t = {}
    t["HFL6"] = p.G_RF_HFL * _pos(d_rf) + p.Gv_RF_HFL * _neg(v[:, RF])         # facts §5.3 M6
    t["GLU6"] = p.G_HAM_GLU * _pos(l[:, HAM] - l_ham_tgt) + p.Gv_HAM_GLU * _neg(v[:, HAM])  # M6
    t["BFSH7"] = p.Gv_RF_BFSH * _pos(-v[:, RF])                                # facts §5.3 M7
    t["RF8"] = p.Gv_VAS_RF * _pos(v[:, VAS])                                   # facts §5.3 M8
    t["BFSH8"] = (p.Gv_BFSH * _pos(v[:, BFSH])                                 # facts §5.3 M8
                  * _pos(v[:, BFSH] / cc.k_BFSH + v[:, RF] / cc.k_RF)
                  * _pos(d_rf / cc.k_RF))
    t["HAM9"] = p.G_HAM_sw * _pos(l[:, HAM] - l_ham_tgt)                      # facts §5.3 M9
    t["BFSH9"] = p.G_HAM_BFSH * _pos(t["HAM9"] - p.S_thr)                      # M9
    t["GAS9"] = p.G_HAM_GAS * _pos(t["HAM9"] - p.S_thr)                        # M9
    phi_h_tgt = 0.5 * math.pi + a_tgt  # hip angle that puts the straight leg at alpha_tgt
    t["HFL10"] = p.G_HFL_sw * _pos(l[:, HFL] - (1.0 + cc.k_HFL * (phi_h_tgt - cc.phi_ref_HFL)))  # M10
    t["GLU10"] = p.G_GLU_sw * _pos(l[:, GLU] - (1.0 - cc.k_GLU * (phi_h_tgt - cc.phi_ref_GLU)))  # M10
    t["VAS10"] = p.G_VAS_sw * _pos(l[:, VAS] - p.loff_VAS_sw)                  # facts §5.3 M10
    return t


@struct.dataclass
class _Targets:
    """The supraspinal layer's targets (facts §5.2), rad: alpha_tgt per leg (world frame), the same in
    the trunk frame (a_tgt, as passed to the swing modules), the leg angle alpha in the trunk frame,
    and theta_ref."""

    alpha_tgt_leg: jax.Array  # (2,)
    a_tgt: jax.Array  # (2,)
    alpha_trunk: jax.Array  # (2,)
    theta_ref: jax.Array  # ()


def _targets(p, sens: Sensors, mod: Modulation) -> _Targets:
    # alpha_tgt of each leg uses the contralateral (stance) ankle: d, v = x_hip - x_ankle,c.
    alpha_tgt_leg = (p.alpha_0 - p.C_d * sens.d_ank[::-1] - p.C_v * sens.v_ank[::-1]
                     + mod.d_alpha_tgt)                                      # facts §5.2
    return _Targets(alpha_tgt_leg=alpha_tgt_leg, a_tgt=alpha_tgt_leg - sens.theta,
                    alpha_trunk=sens.phi_h - 0.5 * sens.phi_k,                 # facts conventions
                    theta_ref=p.theta_ref + mod.d_theta_tgt)


@struct.dataclass
class _Phases:
    """Per leg (2,) bool: stance, the stance-to-swing transition sw0, the swing-leg selection, the
    latched ends of Sw1/Sw2 and the latched Sw3/Sw4, and the legs in Sw1 and in Sw2 (facts §5.1)."""

    stance: jax.Array
    ds: jax.Array  # () double support
    selected: jax.Array
    sw0: jax.Array
    sw1_end: jax.Array
    sw2_end: jax.Array
    sw3: jax.Array
    sw4: jax.Array
    in_sw1: jax.Array
    in_sw2: jax.Array


def _phases(cc: CtrlConsts, p, sens: Sensors, cs: CtrlState, tg: _Targets) -> _Phases:
    l, v = swing_lengths(cc, sens.l_ce, sens), sens.v_ce
    stance = sens.contact > 0.5
    swing = ~stance
    ds = stance[0] & stance[1]
    # swing-leg selection: the leg deviating more from its own target starts swing (facts §5.1).
    # CHOICE: latched at the onset of double support (no chattering while both legs load).
    dev = jnp.abs(tg.alpha_trunk - tg.a_tgt)
    pick = jnp.stack([dev[0] >= dev[1], dev[0] < dev[1]])   # ties go to the right leg
    ds_onset = ds & ~(cs.stance_prev[0] & cs.stance_prev[1])
    selected = ds & jnp.where(ds_onset, pick, cs.selected)
    sw0 = stance & selected                                  # stance-to-swing transition

    # swing sub-phases (facts §5.1), latched once per swing, cleared in stance.
    cos_clr = (cc.l_thigh ** 2 + cc.l_shank ** 2 - p.l_clr ** 2) / (2 * cc.l_thigh * cc.l_shank)
    phi_clr = jnp.arccos(jnp.clip(cos_clr, -1.0, 1.0))                    # law of cosines
    c1 = l[:, BFSH] <= 1.0 + cc.k_BFSH * (phi_clr - cc.phi_ref_BFSH)      # knee flexed to phi_clr
    c2 = l[:, RF] <= 1.0 + cc.k_RF * (tg.a_tgt - cc.alpha_ref_RF)         # alpha <= alpha_tgt
    c3 = l[:, HAM] >= 1.0 - cc.k_HAM * (tg.a_tgt + p.d_alpha - cc.alpha_ref_HAM)  # alpha <= tgt + d_alpha
    sw1_end = swing & (cs.sw1_end | c1)
    sw2_end = swing & (cs.sw2_end | (sw1_end & c2))
    # CHOICE (as MA; facts silent): Sw3 can latch only after Sw1 has ended.
    sw3 = swing & (cs.sw3 | (sw1_end & c3))
    sw4 = swing & (cs.sw4 | (sw3 & (v[:, HAM] <= 0.0)))
    return _Phases(stance=stance, ds=ds, selected=selected, sw0=sw0, sw1_end=sw1_end, sw2_end=sw2_end,
                   sw3=sw3, sw4=sw4, in_sw1=swing & ~sw1_end, in_sw2=sw1_end & ~sw2_end)


@struct.dataclass
class _Gates:
    """Module gates (2,) in the stimulation dtype: stance st, the stance modules' k_st (M1/M2, faded
    in sw0), the swing modules' k6 (M6) and k7 (M7), and Sw2/Sw3/Sw4 as g2, g3, g4."""

    st: jax.Array
    k_st: jax.Array
    k6: jax.Array
    k7: jax.Array
    g2: jax.Array
    g3: jax.Array
    g4: jax.Array


def _gates(p, ph: _Phases, L_c: jax.Array, dtype) -> _Gates:
    st = ph.stance.astype(dtype)
    k_st = st * jnp.where(ph.sw0, jnp.clip(1.0 - p.T_st * L_c, 0.0, 1.0), 1.0)  # M1/M2 in sw0
    k_sw0 = jnp.where(ph.sw0, p.T_sw * L_c, 0.0)                                  # M6/M7 in sw0
    g2, g3, g4 = (x.astype(dtype) for x in (ph.in_sw2, ph.sw3, ph.sw4))
    return _Gates(st=st, k_st=k_st, k6=(~ph.stance).astype(dtype) + k_sw0, k7=ph.in_sw1.astype(dtype) + k_sw0,
                  g2=g2, g3=g3, g4=g4)


def _stance_balance(p, sens: Sensors, L: jax.Array, theta_ref: jax.Array):
    """M3, trunk balance in stance (facts §5.3): (hfl3, glu3, ham3) (2,) each, and the raw GLU term."""
    e = sens.theta - theta_ref
    hfl3 = L * _pos(-p.kp_HFL * e - p.kd_HFL * sens.dtheta)                 # M3
    glu3_raw = p.kp_GLU * e + p.kd_GLU * sens.dtheta
    glu3 = L * _pos(glu3_raw)                                                # M3
    ham3 = L * _pos(p.k_GLU_HAM * glu3_raw)                                  # M3
    return hfl3, glu3, ham3


def _contralateral(p, g: _Gates, swing_c: jax.Array, sw_out):
    """M4 (facts §5.3): (hfl4, glu4, ham4) (2,) from the contralateral swing-module outputs sw_out =
    (HFL, GLU, HAM, RF) (MA grouping: HFL = M6+M10, GLU = M6+M10, HAM = M9, RF = M8), computed from the
    same delayed sensors. CHOICE: clipped to [0, 1] as stimulations; gated by ipsilateral stance and
    contralateral swing."""
    hfl_c, glu_c, ham_c, rf_c = [jnp.clip(x[::-1], 0.0, 1.0) for x in sw_out]
    k4 = g.st * swing_c.astype(g.st.dtype)
    hfl4 = k4 * (p.g_GLUc_HFL * glu_c + p.g_HAMc_HFL * ham_c)                # M4
    glu4 = k4 * (p.g_HFLc_GLU * hfl_c + p.g_RFc_GLU * rf_c)                  # M4
    return hfl4, glu4, p.k_GLU_HAM * glu4                                    # M4


def control(cc: CtrlConsts, w: jax.Array, sens: Sensors, cs: CtrlState, mod: Modulation):
    """One controller step.

    Args:
      cc:   CtrlConsts (host-built).
      w:    (64,) control parameters, order and units of `neuromech.wparams.TABLE`.
      sens: Sensors, already delayed (see `neuromech.sensors`).
      cs:   CtrlState of the previous call (`init_state()` at reset).
      mod:  Modulation, C4/C5 offsets in rad (`Modulation.zero()` when unused).
    Returns:
      stim: (2, 9) stimulation in [0.01, 1], legs x `body.MUSCLES`.
      cs:   the new CtrlState.
      info: CtrlInfo.
    """
    with jax.named_scope("reflex"):
        p = wparams.unpack(w)
        F = sens.f / cc.f_max[None, :]           # (2, 9) force per F_max; gains in w are normalised
        l, v = sens.l_ce, sens.v_ce
        L = sens.load                            # (2,) ipsilateral load
        tg = _targets(p, sens, mod)              # supraspinal layer (facts §5.2)
        ph = _phases(cc, p, sens, cs, tg)        # phases (facts §5.1)
        stance = ph.stance
        g = _gates(p, ph, L[::-1], F.dtype)

        # --- swing modules M6-M10 (facts §5.3) ---
        t = _swing_terms(cc, p, swing_lengths(cc, l, sens), v, tg.a_tgt)
        hfl_sw = g.k6 * t["HFL6"] + g.g4 * t["HFL10"]
        glu_sw = g.k6 * t["GLU6"] + g.g4 * t["GLU10"]
        ham_sw = g.g3 * t["HAM9"]
        rf_sw = g.g2 * t["RF8"]

        # --- stance modules M1-M5 (facts §5.3) ---
        hfl3, glu3, ham3 = _stance_balance(p, sens, L, tg.theta_ref)
        hfl4, glu4, ham4 = _contralateral(p, g, (~stance)[::-1], (hfl_sw, glu_sw, ham_sw, rf_sw))
        ta5_st = p.G_TA_st * _pos(l[:, TA] - p.loff_TA_st) - p.G_SOL_TA * F[:, SOL]  # M5 stance
        ta5_sw = p.G_TA_sw * _pos(l[:, TA] - p.loff_TA_sw)                        # M5 swing

        pre_st = jnp.stack([getattr(p, f"pre_st_{m}") for m in MUSCLES])
        pre_sw = jnp.stack([getattr(p, f"pre_sw_{m}") for m in MUSCLES])
        pre = jnp.where(stance[:, None], pre_st[None, :], pre_sw[None, :])      # (2, 9)

        st, k_st = g.st, g.k_st
        cols = [None] * len(MUSCLES)
        cols[HFL] = st * hfl3 + hfl4 + hfl_sw
        cols[GLU] = k_st * p.G_GLU_st * F[:, GLU] + st * glu3 + glu4 + glu_sw                  # M1
        cols[HAM] = k_st * p.G_HAM_st * F[:, HAM] + st * ham3 + ham4 + ham_sw                  # M2
        cols[RF] = rf_sw
        cols[VAS] = (k_st * (p.G_VAS_st * F[:, VAS]                                             # M1
                             - p.G_BFSH_VAS * _pos(l[:, BFSH] - p.loff_BFSH_VAS))               # M2
                     + g.g4 * t["VAS10"])
        cols[BFSH] = (k_st * p.G_BFSH * _pos(l[:, BFSH] - p.loff_BFSH)                          # M2
                      + g.k7 * t["BFSH7"] + g.g2 * t["BFSH8"] + g.g3 * t["BFSH9"])
        cols[GAS] = st * p.G_GAS_st * F[:, GAS] + g.g3 * t["GAS9"]                              # M2, M9
        cols[SOL] = st * p.G_SOL_st * F[:, SOL]                                                 # M1
        cols[TA] = jnp.where(stance, ta5_st, ta5_sw)                                            # M5
        stim = jnp.clip(pre + jnp.stack(cols, axis=1), S_MIN, S_MAX)  # facts §5 final clip

        sw1_end, sw3, sw4, selected, ds = ph.sw1_end, ph.sw3, ph.sw4, ph.selected, ph.ds
        swing_phase = jnp.where(stance, 0, jnp.where(sw4, 4, jnp.where(sw3, 3, jnp.where(sw1_end, 2, 1))))
        swing_phase = swing_phase.astype(jnp.int32)
        # the leg whose target matters now: the selected one in double support, else the leg
        # furthest into its swing (the swing leg in single support).
        lead = jnp.where(ds, jnp.argmax(selected), jnp.argmax(swing_phase))
        info = CtrlInfo(
            stance=stance, double_support=ds, flight=~stance[0] & ~stance[1], selected=selected,
            transition=ph.sw0, swing_phase=swing_phase,
            sw=jnp.stack([ph.in_sw1, ph.in_sw2, sw3, sw4], axis=1),
            alpha=tg.alpha_trunk + sens.theta, alpha_tgt_leg=tg.alpha_tgt_leg,
            alpha_tgt=tg.alpha_tgt_leg[lead], theta_ref=tg.theta_ref)
        new = CtrlState(stance_prev=stance, selected=selected, sw1_end=sw1_end, sw2_end=ph.sw2_end,
                        sw3=sw3, sw4=sw4)
        return stim, new, info
