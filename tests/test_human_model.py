"""The human-gait diagnosis, model side (docs/human_gait.md §2, §5): the two readings the sources leave open
(what S14's ankle angle is measured to; what the swing modules' leg-angle maps read) as config keys whose
defaults are the committed plant, and the speed-hold term of the constrained searches."""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import pytest

from neuromech.body import DEFAULT, DEG, MUSCLES, ball_line_offset, with_ankle_reference
from optim import costs
from optim.costs import Thresholds

from fakes import FakeScenario as Sc  # noqa: E402
from test_human_terms import _steady_runner  # noqa: E402  (a steady Eq. (2a) runner with the human measures)

SC = Sc(v_tgt=jnp.asarray([3.0]), seg_start=jnp.asarray([0.0]), win_end=jnp.asarray([10.0]))
BALL = with_ankle_reference(DEFAULT, "ball_line")


# ---- the speed-hold term: a constrained search cannot buy cadence with speed
def test_the_speed_hold_term_charges_the_speed_error_on_top_of_c1():
    fast = _steady_runner(f=3.5).replace(v_avg=jnp.asarray([3.02]))
    # the paper's Eq. (2a): c1 |v - v_tgt| + C_E = 100 x 0.02 + 4
    assert float(costs.J_w(fast, SC)) == pytest.approx(6.0, rel=1e-5)
    assert float(costs.J_w(fast, SC, Thresholds(speed_weight=400.0))) == pytest.approx(6.0 + 8.0, rel=1e-5)
    # with the cadence term on, 0.01 m/s now costs what 0.5 steps/s of cadence does
    th = Thresholds(cadence_weight=10.0, cadence_target=2.8, speed_weight=400.0)
    on_speed_fast_steps = _steady_runner(f=3.3)
    off_speed_slow_steps = _steady_runner(f=2.8).replace(v_avg=jnp.asarray([3.01]))
    assert float(costs.J_w(on_speed_fast_steps, SC, th)) == pytest.approx(
        float(costs.J_w(off_speed_slow_steps, SC, th)), rel=1e-5)
    # a fall is still Eq. (2d)
    fell = fast.replace(fallen=jnp.asarray(True), x_fall=jnp.asarray(5.0))
    assert float(costs.J_w(fell, SC, Thresholds(speed_weight=400.0))) == pytest.approx(3 * costs.C0 - 5.0)


def _cfg(tmp_path, extra: str, search: str = "w"):
    from experiments.configs.config import load
    p = tmp_path / "h.toml"
    head = 'name = "h"\ndescription = "x"\n'
    if search == "w":
        p.write_text(head + 'search = "w"\nv_tgt = [3.0]\n' + extra)
    else:
        p.write_text(head + 'search = "K"\n[[schedule]]\nlabel = "a"\nv_tgt = [2.4, 3.9]\nt_switch = [5.0]\n'
                     + extra)
    return load(p)


def test_speed_weight_is_an_eq_2a_key_of_w_searches(tmp_path):
    assert _cfg(tmp_path, "speed_weight = 400.0\n").thresholds().speed_weight == 400.0
    assert _cfg(tmp_path, "").thresholds().speed_weight == 0.0
    with pytest.raises(Exception, match="speed_weight"):
        _cfg(tmp_path, "speed_weight = 400.0\n", search="K")


# ---- the ankle reference (facts gap 4): sole (ours) or the ankle-ball line of S14's raised ankle
def test_the_ball_line_reading_moves_every_ankle_number_by_the_ankle_ball_angle():
    d = ball_line_offset() / DEG
    assert d == pytest.approx(math.degrees(math.atan(0.08 / 0.16)))  # 26.57 deg
    assert BALL.limits.ankle_lo / DEG == pytest.approx(70.0 - d) and BALL.limits.ankle_hi / DEG == pytest.approx(130.0 - d)
    ankle = [MUSCLES.index(m) for m in ("GAS", "SOL", "TA")]
    for field in ("phi_ref_deg", "phi_max_deg", "phi_min_deg"):
        a, b = getattr(DEFAULT.mtu, field), getattr(BALL.mtu, field)
        assert np.allclose(b[ankle, 2], a[ankle, 2] - d)
        assert np.array_equal(b[:, :2], a[:, :2])  # hip and knee untouched
        assert np.array_equal(np.delete(b, ankle, axis=0), np.delete(a, ankle, axis=0))
    assert np.allclose(BALL.mtu.s, DEFAULT.mtu.s)  # the arms' shape is the same, only where it sits
    assert BALL.limits.knee_hi == DEFAULT.limits.knee_hi and BALL.seg == DEFAULT.seg
    assert with_ankle_reference(DEFAULT, "sole") is DEFAULT
    with pytest.raises(ValueError, match="ankle reference"):
        with_ankle_reference(DEFAULT, "heel")


def test_either_ankle_reading_puts_a_human_3_mps_cycle_past_one_stop():
    # sole (ours): Hamner & Delp's 24 deg stance dorsiflexion passes the 20 deg stop; ball line: the stops
    # sit at 46.6 deg dorsiflexion and 13.4 deg plantarflexion, and the 20 deg push-off passes the second
    from experiments.beyond import human_audit
    sole, ball = human_audit.stop_contact(), human_audit.stop_contact(BALL)
    pick = lambda st, k: next(v for n, v in st.items() if n.startswith(k))  # noqa: E731
    assert 0.05 < pick(sole, "ankle dorsiflexion")["share"] < 0.2 and pick(sole, "ankle plantarflexion")["share"] == 0.0
    assert pick(ball, "ankle dorsiflexion")["share"] == 0.0
    assert pick(ball, "ankle plantarflexion")["share"] > 0.15 and pick(ball, "ankle plantarflexion")["depth_deg"] > 5.0


def test_the_ankle_reference_key_reaches_the_plant_and_its_default_is_the_committed_one(tmp_path):
    kw = _cfg(tmp_path, "").env_kwargs()
    assert "body" not in kw and "swing_alpha" not in kw  # the committed plant, built as before
    kw = _cfg(tmp_path, 'ankle_reference = "ball_line"\n').env_kwargs()
    assert kw["body"] == BALL
    with pytest.raises(Exception, match="ankle_reference"):
        _cfg(tmp_path, 'ankle_reference = "heel"\n')


# ---- the swing modules' leg angle (facts §5.1, gap 7): muscle lengths (NT-lib) or joint angles (OR/MA)
def _sensors(phi_h_deg, phi_k_deg, l):
    from neuromech.sensors import Sensors
    z2, z29 = jnp.zeros(2), jnp.zeros((2, 9))
    return Sensors(f=z29, l_ce=jnp.asarray(l, jnp.float32), v_ce=z29, load=z2, contact=z2, theta=jnp.zeros(()),
                   dtheta=jnp.zeros(()), phi_h=jnp.radians(jnp.asarray(phi_h_deg, jnp.float32)),
                   phi_k=jnp.radians(jnp.asarray(phi_k_deg, jnp.float32)), d_ank=z2, v_ank=z2)


def test_the_joint_reading_puts_each_swing_threshold_at_its_joint_angle():
    from neuromech.reflex import BFSH, GLU, HAM, HFL, RF, VAS, CtrlConsts, swing_lengths
    mus, jnt = CtrlConsts.from_body(DEFAULT, 5e-4), CtrlConsts.from_body(DEFAULT, 5e-4, swing_alpha="joint")
    l = np.full((2, 9), 1.07, np.float32)
    sens = _sensors([200.0, 150.0], [170.0, 100.0], l)
    assert np.array_equal(np.asarray(swing_lengths(mus, sens.l_ce, sens)), l)  # the default reads the muscles
    lj = np.asarray(swing_lengths(jnt, sens.l_ce, sens))
    alpha = np.radians([200.0 - 85.0, 150.0 - 50.0])
    c = lambda x: float(np.asarray(x))  # noqa: E731
    # l_RF at its Sw2 threshold exactly when alpha = alpha_tgt: the map inverted gives alpha back
    assert np.allclose(c(jnt.alpha_ref_RF) + (lj[:, RF] - 1.0) / c(jnt.k_RF), alpha, atol=1e-5)
    assert np.allclose(c(jnt.alpha_ref_HAM) - (lj[:, HAM] - 1.0) / c(jnt.k_HAM), alpha, atol=1e-5)
    assert np.allclose(c(jnt.phi_ref_BFSH) + (lj[:, BFSH] - 1.0) / c(jnt.k_BFSH), np.radians([170.0, 100.0]), atol=1e-5)
    assert np.allclose(c(jnt.phi_ref_HFL) + (lj[:, HFL] - 1.0) / c(jnt.k_HFL), np.radians([200.0, 150.0]), atol=1e-5)
    assert np.allclose(c(jnt.phi_ref_GLU) - (lj[:, GLU] - 1.0) / c(jnt.k_GLU), np.radians([200.0, 150.0]), atol=1e-5)
    assert np.array_equal(lj[:, VAS], l[:, VAS])  # the stance-side and ankle muscles read their own lengths
    with pytest.raises(ValueError, match="swing_alpha"):
        CtrlConsts.from_body(DEFAULT, 5e-4, swing_alpha="knee")


def test_the_fused_kernel_refuses_the_joint_reading(tmp_path):
    from envs import step
    with pytest.raises(ValueError, match="swing_leg_angle"):
        step.EnvConsts.build(backend="planar", kernel="fused", swing_alpha="joint")
    kw = _cfg(tmp_path, 'swing_leg_angle = "joint"\nbackend = "planar"\n').env_kwargs()
    assert kw["swing_alpha"] == "joint"
    assert step.EnvConsts.build(**kw).ctrl.swing_alpha == "joint"
    from envs.fused import host  # the kernel's own door refuses it too (benchmarks call it with a JAX ec)
    with pytest.raises(ValueError, match="swing_leg_angle"):
        host.consts(step.EnvConsts.build(**kw))


# ---- the ankle's dorsiflexion stop (facts §1.3: 20 deg), a variant beyond the paper
def test_the_dorsiflexion_stop_key_moves_only_the_lower_ankle_stop(tmp_path):
    kw = _cfg(tmp_path, "ankle_dorsiflexion_stop_deg = 30.0\n").env_kwargs()
    lim = kw["body"].limits
    assert lim.ankle_lo == pytest.approx(math.radians(60.0))
    assert dataclasses.replace(lim, ankle_lo=DEFAULT.limits.ankle_lo) == DEFAULT.limits
    assert kw["body"].mtu == DEFAULT.mtu
    # a human 3 m/s stance (24.6 deg peak dorsiflexion) stays inside a 30 deg stop
    from experiments.beyond import human_audit
    st = human_audit.stop_contact(kw["body"])
    assert all(v["share"] == 0.0 for v in st.values())
    with pytest.raises(Exception, match="ankle_dorsiflexion_stop_deg"):
        _cfg(tmp_path, 'ankle_dorsiflexion_stop_deg = 30.0\nankle_reference = "ball_line"\n')


def test_the_fused_kernel_runs_the_body_variants_from_their_own_numbers(tmp_path):
    # the ankle reference and the stop change only the body, whose numbers the kernel's constants are built from
    from envs import step
    from envs.fused import host
    from envs.fused import layout as L
    for extra in ('ankle_reference = "ball_line"\n', "ankle_dorsiflexion_stop_deg = 30.0\n"):
        kw = _cfg(tmp_path, 'backend = "fused"\n' + extra).env_kwargs()
        ec = step.EnvConsts.build(**kw)
        cf, _ = host.consts(ec)
        assert cf[L.C_LIM_LO + 2] == pytest.approx(kw["body"].limits.ankle_lo, rel=1e-6)
        assert np.allclose(cf[L.C_MTU_PREF:L.C_MTU_PREF + 27], np.float32(np.radians(kw["body"].mtu.phi_ref_deg)).reshape(-1),
                           rtol=1e-6)


# ---- what the audit finds (experiments/beyond/human_audit.py), each against the sources' own numbers
def test_read_against_the_ankle_ball_line_the_soleus_is_weak_for_most_of_a_human_cycle():
    # the sole reading keeps the 4000 N SOL near its optimum through a human cycle; the ball-line reading
    # would leave it below half its force for most of it: the sole is the reading the numbers were made for
    from experiments.beyond import human_audit
    sole, ball = human_audit.operating_ranges(), human_audit.operating_ranges(BALL)
    assert sole["SOL"]["weak_share"] < 0.2 and ball["SOL"]["weak_share"] > 0.6
    assert ball["GAS"]["weak_share"] >= sole["GAS"]["weak_share"]


def test_s14_leaves_the_glutei_weak_at_an_extended_hip_where_geyer_and_herr_2010_keep_them_strong():
    from experiments.beyond import human_audit
    s14, g06 = human_audit.operating_ranges(), human_audit.operating_ranges(human_audit.g06_hip())
    assert s14["GLU"]["weak_share"] > 2 * g06["GLU"]["weak_share"] > 0.0
    assert s14["GLU"]["l_min"] < 0.55 < g06["GLU"]["l_min"]
    # only the hip attachments differ
    assert np.array_equal(human_audit.g06_hip().mtu.l_slack, DEFAULT.mtu.l_slack)


def test_the_model_cycle_read_out_equals_the_human_cycle_one_on_the_same_angles():
    # model_cycle on a stand-in recording that replays the human swing with slack tendons (F = 0) reads the
    # swing maps exactly as sensor_maps does along the human swing
    from types import SimpleNamespace
    from experiments.beyond import human_audit
    cyc = human_audit.human_cycle()
    sw = cyc["x_pct"] >= 40.0
    phi = np.radians(np.stack([cyc["phi_h"][sw], cyc["phi_k"][sw], cyc["phi_a"][sw]], -1))
    n = len(phi)
    traj = SimpleNamespace(t=np.arange(n) * 1e-3 + 5.0, phi=np.repeat(phi[:, None], 2, 1), f_mtu=np.zeros((n, 2, 9)),
                           act=np.full((n, 2, 9), 0.5), phase=np.ones((n, 2), int))
    got = human_audit.model_cycle(traj)["sensor_maps"]
    want = human_audit.sensor_maps()
    for k, v in want.items():
        assert got[k]["bias_mean_deg"] == pytest.approx(v["bias_mean_deg"], abs=1e-6)
        assert got[k]["slope"] == pytest.approx(v["slope"], rel=1e-6)
