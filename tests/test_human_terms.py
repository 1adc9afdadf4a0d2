"""The optional human-gait terms: cadence and trunk measures on a synthetic gait with known answers, and
the cadence / trunk terms of Eq. (2a) (off by default: the paper's cost unchanged)."""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from envs.scenario import make
from optim import costs
from optim.costs import Thresholds

from fakes import FakeScenario as Sc  # noqa: E402
from test_measures import DT, run, steady  # noqa: E402  (the synthetic trajectories and their padded scan)


def _trunk(n: int, mean: float, amp: float, period_steps: int) -> np.ndarray:
    i = np.arange(n + 1)
    return mean + amp * np.sin(2 * np.pi * i / period_steps)


def test_step_frequency_and_trunk_mean_and_sd_of_a_known_gait():
    # steady(): a touch-down every 0.35 s of either leg (2.857 steps/s); trunk 8 deg +- 5 deg sine at the
    # stride period 0.7 s (140 steps). Window (2.0, 4.1] s: 3 whole strides.
    sc = make([3.0], t_end=4.1, settle=2.0)
    n = 820
    mean, amp = math.radians(8.0), math.radians(5.0)
    m = run(steady(n, theta=_trunk(n, mean, amp, 140)), sc)
    assert float(m.step_freq) == pytest.approx(1.0 / 0.35, rel=1e-4)
    assert float(m.trunk_mean) == pytest.approx(mean, abs=1e-4)
    assert float(m.trunk_sd) == pytest.approx(amp / math.sqrt(2.0), rel=2e-3)  # sine: sd = amp / sqrt 2


def test_faster_steps_read_as_a_higher_cadence_and_a_still_trunk_as_zero_sd():
    from test_measures import contacts, traj
    sc = make([3.0], t_end=4.1, settle=2.0)
    n = 820
    t = np.arange(n + 1) * DT
    # stride 0.56 s (112 steps), contact 40 steps: a touch-down every 0.28 s (3.571 steps/s)
    d = traj(n, 3.0 * t, np.full(n + 1, 3.0), contacts(n, p=112, c=40), theta=np.full(n + 1, 0.2))
    m = run(d, sc)
    assert float(m.step_freq) == pytest.approx(1.0 / 0.28, rel=1e-4)
    assert float(m.trunk_mean) == pytest.approx(0.2, abs=1e-5)
    assert float(m.trunk_sd) < 1e-3


@struct.dataclass
class HumanFake:
    """The fields Eq. (2a) reads, plus the human-gait measures."""

    fallen: jnp.ndarray
    x_fall: jnp.ndarray
    t_ds: jnp.ndarray
    v_avg: jnp.ndarray
    cost_of_transport: jnp.ndarray
    d_steady: jnp.ndarray
    t_reach: jnp.ndarray
    n_steps: jnp.ndarray
    step_freq: jnp.ndarray
    trunk_mean: jnp.ndarray
    trunk_sd: jnp.ndarray


def _steady_runner(f=3.6, lean_deg=20.0, sd_deg=4.0, cot=4.0):
    a = jnp.asarray
    return HumanFake(fallen=a(False), x_fall=a(30.0), t_ds=a(0.0), v_avg=a([3.0]), cost_of_transport=a(cot),
                     d_steady=a(0.1), t_reach=a([0.0]), n_steps=a(30), step_freq=a(f),
                     trunk_mean=a(math.radians(lean_deg)), trunk_sd=a(math.radians(sd_deg)))


SC = Sc(v_tgt=jnp.asarray([3.0]), seg_start=jnp.asarray([0.0]), win_end=jnp.asarray([10.0]))


def test_terms_off_by_default_leave_eq_2a_as_the_paper_writes_it():
    m = _steady_runner()
    assert float(costs.J_w(m, SC)) == pytest.approx(4.0, abs=1e-6)  # C1 |v - v_tgt| + C_E = 0 + 4


def test_cadence_and_trunk_terms_add_their_weighted_distances():
    m = _steady_runner(f=3.6, lean_deg=20.0, sd_deg=4.0)
    th = Thresholds(cadence_weight=10.0, cadence_target=2.8)
    assert float(costs.J_w(m, SC, th)) == pytest.approx(4.0 + 10.0 * 0.8, rel=1e-5)
    th = Thresholds(lean_weight=1.0 / math.radians(1.0), lean_target=math.radians(8.0))  # 1 per degree
    assert float(costs.J_w(m, SC, th)) == pytest.approx(4.0 + 12.0, rel=1e-5)
    th = Thresholds(lean_sd_weight=2.0 / math.radians(1.0))  # 2 per degree of sd
    assert float(costs.J_w(m, SC, th)) == pytest.approx(4.0 + 8.0, rel=1e-5)
    # a human-like runner pays (almost) nothing
    human = _steady_runner(f=2.8, lean_deg=8.0, sd_deg=0.0)
    th = Thresholds(cadence_weight=10.0, lean_weight=57.3, lean_target=math.radians(8.0), lean_sd_weight=57.3)
    assert float(costs.J_w(human, SC, th)) == pytest.approx(4.0, abs=1e-4)


def test_the_terms_do_not_reorder_the_branches():
    # a fallen runner still costs Eq. (2d), whatever its cadence
    m = _steady_runner(f=6.0).replace(fallen=jnp.asarray(True), x_fall=jnp.asarray(5.0))
    th = Thresholds(cadence_weight=100.0)
    assert float(costs.J_w(m, SC, th)) == pytest.approx(3 * costs.C0 - 5.0, rel=1e-6)


def test_config_keys_reach_the_thresholds_in_si_units(tmp_path):
    from experiments.configs.config import load
    p = tmp_path / "h.toml"
    p.write_text('name = "h"\ndescription = "x"\nsearch = "w"\nv_tgt = [3.0]\ncadence_weight = 10.0\ncadence_target = 2.8\n'
                 'lean_weight = 0.5\nlean_target_deg = 8.0\nlean_sd_weight = 1.0\n')
    th = load(p).thresholds()
    assert th.cadence_weight == 10.0 and th.cadence_target == 2.8
    assert th.lean_target == pytest.approx(math.radians(8.0))
    assert th.lean_weight == pytest.approx(0.5 / math.radians(1.0))
    assert th.lean_sd_weight == pytest.approx(1.0 / math.radians(1.0))
    p.write_text('name = "h"\ndescription = "x"\nsearch = "w"\nv_tgt = [3.0]\ncadence_weight = -1.0\n')
    with pytest.raises(Exception, match="cadence_weight"):
        load(p)


# ---- the model side (experiments/beyond/human_audit.py): no rollout, the plant's numbers on a human cycle
def test_every_tabulated_plant_number_equals_the_facts_sheet():
    from experiments.beyond import human_audit
    rows = human_audit.facts_identity()
    assert len(rows) >= 90
    assert [r["name"] for r in rows if not r["same"]] == []
    # and the check can fail: a changed plant is caught
    import dataclasses
    from neuromech.body import DEFAULT
    other = dataclasses.replace(DEFAULT, seg=dataclasses.replace(DEFAULT.seg, m_thigh=9.0))
    assert [r["name"] for r in human_audit.facts_identity(other) if not r["same"]] == ["m_thigh"]


def test_a_human_3_mps_ankle_passes_the_models_dorsiflexion_stop():
    # the paper's stop (phi_a < 70 deg, 20 deg dorsiflexion, facts §1.3) against Hamner & Delp's mean ankle
    from experiments.beyond import human_audit
    st = human_audit.stop_contact()
    dorsi = next(v for k, v in st.items() if k.startswith("ankle dorsiflexion"))
    assert dorsi["share"] > 0.05 and 2.0 < dorsi["depth_deg"] < 8.0
    assert all(v["share"] == 0.0 for k, v in st.items() if not k.startswith("ankle dorsiflexion"))


def test_the_rf_leg_angle_map_reads_the_knee_while_the_hip_maps_read_the_hip():
    from experiments.beyond import human_audit
    sm = human_audit.sensor_maps()
    rf = sm["alpha from l_RF (M6 HFL, Sw2 end)"]
    assert rf["slope"] > 1.5 and rf["bias_max_deg"] - rf["bias_min_deg"] > 40.0
    for k in ("phi_h from l_HFL (M10)", "phi_h from l_GLU (M10)"):
        assert abs(sm[k]["slope"] - 1.0) < 0.02 and abs(sm[k]["bias_mean_deg"]) < 3.0


# ---- IPOP restarts (experiments/beyond/human_restarts.py) on the stand-in sphere of tests/test_search.py
def test_stagnation_needs_a_whole_window_without_gain():
    from experiments.beyond.human_restarts import stagnated
    assert not stagnated([5.0, 4.0, 3.0], stall=2, tol=0.1)
    assert stagnated([5.0, 3.0, 3.0, 2.95], stall=2, tol=0.1)
    assert not stagnated([5.0, 3.0, 3.0, 2.8], stall=2, tol=0.1)


def test_ipop_doubles_the_population_each_restart_and_keeps_records():
    from experiments.beyond.human_restarts import ipop
    from fakes import stand_in
    from test_search import W_STAR, cols_of, sphere_evaluate, w_problem
    problem, ev = w_problem(), stand_in(sphere_evaluate(W_STAR))
    recs = ipop(problem, cols_of(problem), pop0=4, sigma0=0.1, seed=0, restarts=2, stall=3, tol=1e-4,
                gens_max=8, evaluate=ev)
    assert [r["population"] for r in recs] == [4, 8]
    assert [r["seed"] for r in recs] == [0, 1000]
    for r in recs:
        assert r["stopped"] in ("stall", "gens_max") and 1 <= r["generations"] <= 8
        assert r["best_J"] == min(r["history"]) == r["history"][-1] < 0.05  # best-so-far, near the optimum 0
    # a resumed run continues after the recorded restarts (here: nothing left to run)
    assert ipop(problem, cols_of(problem), pop0=4, sigma0=0.1, seed=0, restarts=2, stall=3, tol=1e-4,
                gens_max=8, evaluate=ev, done=recs) == recs


def test_a_restart_cut_by_the_deadline_is_reported_but_not_counted_done():
    from experiments.beyond.human_restarts import ipop
    from fakes import stand_in
    from test_search import W_STAR, cols_of, sphere_evaluate, w_problem
    problem, seen = w_problem(), []
    recs = ipop(problem, cols_of(problem), pop0=4, sigma0=0.1, seed=0, restarts=2, stall=3, tol=1e-4,
                gens_max=8, evaluate=stand_in(sphere_evaluate(W_STAR)), deadline=0.0, on_restart=seen.append)
    assert recs == [] and [(r["stopped"], r["generations"]) for r in seen] == [("time", 1)]


def test_the_study_table_compares_with_humans_at_the_gaits_own_speed():
    """The human row of a score table is Hamner & Delp's at the rows' target speed: the data's own means at
    3 m/s, between the neighbouring speeds' means elsewhere (the data has 2, 3, 4 and 5 m/s)."""
    from experiments.beyond.human_study import table
    from experiments.figures.human import human_measure_at

    def human_row(rows, speed=None):
        cells = table(rows, speed)[-1].split("|")
        return [float(c) for c in (cells[6], cells[7], cells[8], cells[11])]  # steps/s, step m, lean, vGRF
    at3 = human_row([{"v_tgt": 3.0, "fallen": 1, "w": "x", "J": 2900.0, "branch": "fall"}])
    assert at3 == [2.80, 1.072, 12.2, 2.40]  # experiments/data/human_running.json at 3 m/s
    at24 = human_row([], 2.4)
    for q, got in zip(("step_frequency", "step_length", "trunk_lean", "vgrf_peak"), at24):
        lo, hi = sorted((human_measure_at(q, 2.0), human_measure_at(q, 3.0)))
        assert lo - 0.01 <= got <= hi + 0.01
    assert at24[1] < at3[1] < human_row([], 3.9)[1]  # a human's step lengthens with speed
