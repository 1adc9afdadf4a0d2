"""Gait measures on synthetic StepInfo trajectories with known answers (built here in NumPy)."""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import measures as M
from envs.scenario import make
from neuromech.body import DEFAULT, G

BW = DEFAULT.seg.mass * G  # N, body weight
DT = 0.005  # s; every event time below is a whole number of steps, so the answers are exact
P, C = 140, 50  # stride period 0.7 s, contact 0.25 s per leg; step time 0.35 s, flight 0.1 s/step
REACH = 0.3  # m, the foot is placed this far ahead of the pelvis at touch-down
# float32 pelvis x up to ~40 m carries ~4e-6 m rounding; speeds are dx/dt over >= 0.35 s.
TOL_X = 1e-4  # m
TOL_V = 1e-4  # m/s
TOL_T = 1e-5  # s, sums of <= 1000 float32 steps of 5 ms


@pytest.fixture(autouse=True)
def strict_rank():
    with jax.numpy_rank_promotion("raise"):
        yield


# ---- synthetic trajectories -------------------------------------------------------------------
def contacts(n: int, p: int = P, c: int = C) -> np.ndarray:
    """(n+1, 2) bool: right in contact for the first c steps of each period p, left half a period later."""
    i = np.arange(n + 1)
    return np.stack([(i % p) < c, ((i - p // 2) % p) < c], -1)


def placements(x: np.ndarray, con: np.ndarray) -> np.ndarray:
    """(n+1, 2) ankle x: REACH ahead of the pelvis x at the leg's last contact start, held until the next."""
    xa = np.empty_like(con, dtype=np.float64)
    for leg in range(2):
        last = x[0] + REACH
        for i in range(len(x)):
            if con[i, leg] and (i == 0 or not con[i - 1, leg]):
                last = x[i] + REACH
            xa[i, leg] = last
    return xa


def traj(n: int, x: np.ndarray, vx: np.ndarray, con: np.ndarray, *, z=None, theta=None, p_met=None,
         finite=None, xa=None, f_n=None) -> dict:
    t = np.arange(n + 1) * DT
    return dict(t=t, x=x, z=np.full(n + 1, 1.0) if z is None else z, vx=vx,
                theta=np.full(n + 1, 0.1) if theta is None else theta, contact=con,
                x_ankle=placements(x, con) if xa is None else xa,
                p_met=np.full(n + 1, 500.0) if p_met is None else p_met, tau_lim=np.full(n + 1, 2.0),
                f_n=np.where(con, 2.0 * BW, 0.0) if f_n is None else f_n,
                finite=np.ones(n + 1, bool) if finite is None else finite)


def steady(n: int, v: float = 3.0, c: int = C, **kw) -> dict:
    t = np.arange(n + 1) * DT
    return traj(n, v * t, np.full(n + 1, v), contacts(n, c=c), **kw)


def to_info(d: dict, sl) -> M.StepInfo:
    f = jnp.asarray(0.0).dtype  # float32, or float64 under JAX_ENABLE_X64
    return M.StepInfo(t=jnp.asarray(d["t"][sl], f), x=jnp.asarray(d["x"][sl], f), z=jnp.asarray(d["z"][sl], f),
                      vx=jnp.asarray(d["vx"][sl], f), theta=jnp.asarray(d["theta"][sl], f),
                      contact=jnp.asarray(d["contact"][sl], bool), x_ankle=jnp.asarray(d["x_ankle"][sl], f),
                      p_met=jnp.asarray(d["p_met"][sl], f), tau_lim=jnp.asarray(d["tau_lim"][sl], f),
                      f_n=jnp.asarray(d["f_n"][sl], f),
                      finite=jnp.asarray(d["finite"][sl], bool))


def _run(info0, infos, sc):
    m0 = M.init(info0, sc)
    m, _ = jax.lax.scan(lambda m, i: (M.update(m, i, sc, DT), None), m0, infos)
    return m


N_PAD = 2400  # every test trajectory is padded to this many steps, so `run` compiles once per n_seg


@jax.jit
def _run_padded(info0, infos, n, sc):
    """`_run` over the first n of the padded steps (the rest leave the measures untouched)."""
    m0 = M.init(info0, sc)

    def body(m, xs):
        i, info = xs
        return M.tree_where(i < n, M.update(m, info, sc, DT), m), None

    m, _ = jax.lax.scan(body, m0, (jnp.arange(N_PAD), infos))
    return m


def run(d: dict, sc) -> M.Measures:
    n = len(d["t"]) - 1
    assert n <= N_PAD
    pad = {k: np.concatenate([v, np.repeat(v[-1:], N_PAD - n, axis=0)]) for k, v in d.items()}
    return _run_padded(to_info(pad, 0), to_info(pad, slice(1, None)), jnp.asarray(n, jnp.int32), sc)


def leaves_finite(m: M.Measures) -> bool:
    """No NaN anywhere (inf is allowed: t_fall and t_reach use it for 'never')."""
    return all(not np.any(np.isnan(np.asarray(leaf))) for leaf in jax.tree_util.tree_leaves(m)
               if np.issubdtype(np.asarray(leaf).dtype, np.floating))


# ---- tests ------------------------------------------------------------------------------------
def test_running_at_3_mps_gives_known_step_length_speed_and_flight_time():
    # window (2.0, 4.1] s = 3 whole strides; touch-downs every 0.35 s (left at 0.35 + 0.7k, right at 0.7k).
    sc = make([3.0], t_end=4.1, settle=2.0)
    n = 820
    m = run(steady(n), sc)
    assert not bool(m.fallen) and math.isinf(float(m.t_fall))
    np.testing.assert_array_equal(np.asarray(m.n_td), [5, 6])  # right: 0.7..3.5; left: 0.35..3.85
    assert int(m.n_steps) == 11
    assert float(m.v_step) == pytest.approx(3.0, abs=TOL_V)
    assert float(m.step_len_last) == pytest.approx(3.0 * 0.35, abs=TOL_X)
    np.testing.assert_allclose(np.asarray(m.step_len_mean), [1.05], atol=TOL_X)
    np.testing.assert_array_equal(np.asarray(m.n_steps_win), [6])  # TDs at 2.1, 2.45, ..., 3.85 s
    np.testing.assert_allclose(np.asarray(m.v_avg), [3.0], atol=TOL_V)
    assert float(m.t_ds) == pytest.approx(0.0, abs=TOL_T)
    assert float(m.t_flight) == pytest.approx(3 * 2 * 0.1, abs=TOL_T)  # 0.1 s of flight per step
    assert float(m.x_fall) == pytest.approx(3.0 * 4.1, abs=TOL_X)
    # e_met = 500 W x 4.1 s; C_E = e / (80 kg x 12.3 m)
    assert float(m.e_met) == pytest.approx(500.0 * 4.1, rel=1e-5)
    assert float(m.cost_of_transport) == pytest.approx(2050.0 / (80.0 * 12.3), rel=1e-5)
    np.testing.assert_allclose(np.asarray(m.t_reach), [0.0])  # vx0 = v_tgt
    # joint stops: 2 N m throughout the 2.1 s window = 4.2 N m s, over 3 strides (6 window steps)
    assert float(m.lim_imp) == pytest.approx(2.0 * 2.1, rel=1e-4)
    assert float(m.lim_mean) == pytest.approx(2.0, rel=1e-4)
    assert float(m.lim_per_stride) == pytest.approx(4.2 / 3, rel=1e-4)


def test_a_foot_strike_above_three_body_weights_is_measured_as_its_excess_impulse():
    # human running peaks at 2.1-2.6 BW: a stance at 2 BW adds nothing; a 10-step (50 ms) spike of
    # 8 BW at each touch-down adds 5 BW x 50 ms per step inside the window
    sc = make([3.0], t_end=4.1, settle=2.0)
    n, d = 820, steady(820)
    m = run(d, sc)
    assert float(m.grf_exc) == pytest.approx(0.0, abs=1e-7) and float(m.grf_exc_mean) == pytest.approx(0.0, abs=1e-7)
    assert float(m.grf_peak) == pytest.approx(2.0, rel=1e-5)
    con = d["contact"]
    rise = con & ~np.concatenate([np.zeros((1, 2), bool), con[:-1]])
    spike = np.zeros_like(con)
    for k in range(10):
        spike[k:] |= rise[: n + 1 - k]
    m = run({**d, "f_n": np.where(spike, 8.0 * BW, d["f_n"])}, sc)
    # touch-downs inside (2.0, 4.1] s: 6 (2.1, 2.45, ..., 3.85 s), each spiking for 10 steps
    assert float(m.grf_exc) == pytest.approx(6 * 10 * DT * 5.0, rel=1e-3)
    assert float(m.grf_exc_mean) == pytest.approx(6 * 10 * DT * 5.0 / 2.1, rel=1e-3)
    assert float(m.grf_peak) == pytest.approx(8.0, rel=1e-5)


def test_long_contacts_give_known_double_stance_time_and_no_flight():
    sc = make([3.0], t_end=4.1, settle=2.0)
    m = run(steady(820, c=90), sc)  # each leg 0.45 s of 0.7 s: both down 2*90 - 140 = 40 steps per stride
    assert float(m.t_ds) == pytest.approx(3 * 40 * DT, abs=TOL_T)
    assert float(m.t_flight) == pytest.approx(0.0, abs=TOL_T)
    assert float(m.v_step) == pytest.approx(3.0, abs=TOL_V)


def test_v_avg_interpolates_window_crossings_between_steps():
    # windows that start and end mid-step still give the exact speed of a linear x(t)
    sc = make([2.0, 4.0], seg_start=[0.0, 2.0], t_end=4.0, settle=1.0).replace(
        win_start=jnp.asarray([1.0025, 3.0025], jnp.float32), win_end=jnp.asarray([1.9975, 3.9975], jnp.float32))
    n = 800
    t = np.arange(n + 1) * DT
    v = np.where(t < 2.0, 2.0, 4.0)
    x = np.where(t < 2.0, 2.0 * t, 4.0 + 4.0 * (t - 2.0))
    m = run(traj(n, x, v, contacts(n)), sc)
    np.testing.assert_allclose(np.asarray(m.v_avg), [2.0, 4.0], atol=TOL_V)


def test_window_ending_an_ulp_after_the_last_step_is_still_reached():
    # float32 scenario times vs the step time: t_end = 3.0 s stored 2 us late must still close the window
    sc = make([3.0], t_end=3.0, settle=1.0).replace(win_end=jnp.asarray([3.0 + 2e-6], jnp.float32))
    m = run(steady(600), sc)
    assert bool(m.reached_we[0])
    np.testing.assert_allclose(np.asarray(m.v_avg), [3.0], atol=TOL_V)


def test_window_not_reached_gives_zero_v_avg_without_nan():
    sc = make([3.0, 3.0], seg_start=[0.0, 2.0], t_end=10.0, settle=1.0)  # second window ends at 10 s
    m = run(steady(600), sc)  # the run stops at 3 s
    np.testing.assert_allclose(np.asarray(m.v_avg), [3.0, 0.0], atol=TOL_V)
    assert leaves_finite(m)


def test_low_pelvis_is_a_fall_and_stops_accumulation_for_good():
    sc = make([3.0], t_end=3.0, settle=0.5)
    n = 600
    d = steady(n)
    t = d["t"]
    # pelvis sinks from 1.0 m at 1.0 s to 0.3 m at 1.5 s, then comes back up by 2.0 s (must stay fallen)
    d["z"] = np.interp(t, [0.0, 1.0, 1.5, 2.0, 3.0], [1.0, 1.0, 0.3, 1.0, 1.0])
    i_fall = int(np.argmax(d["z"] < M.Z_FALL))
    m = run(d, sc)
    assert bool(m.fallen)
    assert float(m.t_fall) == pytest.approx(t[i_fall], abs=TOL_T)
    assert float(m.x_fall) == pytest.approx(3.0 * t[i_fall - 1], abs=TOL_X)  # last upright step
    assert float(m.e_met) == pytest.approx(500.0 * t[i_fall - 1], rel=1e-5)
    td_before = int(np.sum(np.diff(d["contact"][: i_fall].astype(int), axis=0) == 1))
    assert int(m.n_steps) == td_before
    np.testing.assert_allclose(np.asarray(m.v_avg), [0.0])  # window end (3 s) was never reached upright


def test_non_finite_state_is_a_fall_and_leaves_no_nan():
    sc = make([3.0], t_end=3.0, settle=0.5)
    n = 600
    d = steady(n)
    k = 300
    d["x"] = d["x"].copy()
    d["x"][k] = np.nan
    d["finite"] = d["finite"].copy()
    d["finite"][k] = False
    m = run(d, sc)
    assert bool(m.fallen)
    assert float(m.t_fall) == pytest.approx(k * DT, abs=TOL_T)
    assert float(m.x_fall) == pytest.approx(3.0 * (k - 1) * DT, abs=TOL_X)
    assert leaves_finite(m)
    assert math.isfinite(float(m.cost_of_transport)) and math.isfinite(float(m.d_steady))


def test_trunk_beyond_45_degrees_is_a_fall():
    sc = make([3.0], t_end=2.0, settle=0.5)
    d = steady(400, theta=np.interp(np.arange(401) * DT, [0.0, 1.0, 2.0], [0.1, 0.1, 1.0]))
    i_fall = int(np.argmax(np.abs(d["theta"]) > M.THETA_FALL))
    m = run(d, sc)
    assert bool(m.fallen) and float(m.t_fall) == pytest.approx(i_fall * DT, abs=TOL_T)
    assert M.THETA_FALL == pytest.approx(math.radians(45.0))


def test_bounce_shorter_than_debounce_is_not_a_touch_down():
    n = 300
    con = np.zeros((n + 1, 2), bool)
    con[100:150, 0] = True  # touch-down at 0.5 s
    con[154:200, 0] = True  # 20 ms lift-off: a bounce, same stance
    con[212:250, 0] = True  # 60 ms after the lift-off at 1.0 s: a real touch-down
    t = np.arange(n + 1) * DT
    sc = make([3.0], t_end=1.5, settle=0.5)
    m = run(traj(n, 3.0 * t, np.full(n + 1, 3.0), con), sc)
    np.testing.assert_array_equal(np.asarray(m.n_td), [2, 0])
    # v_step between the two counted touch-downs (0.5 s and 1.06 s) of a 3 m/s point
    assert float(m.v_step) == pytest.approx(3.0, abs=TOL_V)


def test_t_reach_on_a_speed_ramp_is_the_first_step_averaging_within_tolerance():
    # v = 2.4 m/s, then from 5 s a ramp of 0.5 m/s^2 up to 3.9 m/s at 8 s. Touch-downs every 0.35 s.
    # Step means: [7.70, 8.05] s -> 3.836 m/s (|dv| = 0.064, not reached); [8.05, 8.40] s -> 3.9 m/s.
    sc = make([2.4, 3.9], seg_start=[0.0, 5.0], t_end=12.0, settle=4.0)
    n = 2400
    t = np.arange(n + 1) * DT
    v = np.clip(2.4 + 0.5 * (t - 5.0), 2.4, 3.9)
    x = np.where(t < 5.0, 2.4 * t,
                 np.where(t < 8.0, 12.0 + 2.4 * (t - 5.0) + 0.25 * (t - 5.0) ** 2, 12.0 + 7.2 + 2.25 + 3.9 * (t - 8.0)))
    m = run(traj(n, x, v, contacts(n)), sc)
    np.testing.assert_allclose(np.asarray(m.t_reach), [0.0, 8.4], atol=TOL_T)
    np.testing.assert_allclose(np.asarray(m.dt_reach), [0.0, 3.4], atol=TOL_T)  # after the segment start
    np.testing.assert_allclose(np.asarray(m.v_avg), [2.4, 3.9], atol=TOL_V)


def test_t_reach_is_inf_when_the_target_is_never_reached():
    sc = make([3.0, 4.5], seg_start=[0.0, 1.0], t_end=2.0, settle=0.5)
    m = run(steady(400), sc)
    assert float(m.t_reach[0]) == 0.0 and math.isinf(float(m.t_reach[1]))


def _integrate(v: np.ndarray) -> np.ndarray:
    """x(t) of a speed profile sampled every DT (trapezoid, x(0) = 0)."""
    return np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * DT)])


def test_v_wrong_is_the_step_speed_excursion_against_the_commanded_change():
    # paper §III-C special case: told to slow 3.9 -> 2.4 m/s at 5 s, the model first speeds up (a bump
    # to 4.2 m/s over 1 s), then slows down. v_ref = the step mean before the switch (3.9 m/s); v_wrong =
    # the largest step mean after it minus 3.9 (touch-downs every 70 steps = 0.35 s).
    sc = make([3.9, 2.4], seg_start=[0.0, 5.0], t_end=11.0, settle=4.0)
    n = 2200
    t = np.arange(n + 1) * DT
    bump = np.where((t >= 5.0) & (t < 6.0), 0.3 * np.sin(np.pi * (t - 5.0)), 0.0)
    v = np.where(t < 6.0, 3.9 + bump, np.clip(3.9 - 0.5 * (t - 6.0), 2.4, 3.9))
    x = _integrate(v)
    m = run(traj(n, x, v, contacts(n)), sc)
    td = np.arange(70, n + 1, 70)
    means = (x[td[1:]] - x[td[:-1]]) / 0.35
    after = td[1:] * DT >= 5.0
    np.testing.assert_allclose(np.asarray(m.v_ref), [v[0], 3.9], atol=TOL_V)
    np.testing.assert_allclose(np.asarray(m.v_wrong), [0.0, means[after].max() - 3.9], atol=TOL_V)
    assert float(m.v_wrong[1]) > 0.15  # the bump's step means reach ~4.09 m/s

    # the same change without the bump never goes the wrong way; a constant target has no direction
    v2 = np.where(t < 6.0, 3.9, np.clip(3.9 - 0.5 * (t - 6.0), 2.4, 3.9))
    m2 = run(traj(n, _integrate(v2), v2, contacts(n)), sc)
    np.testing.assert_allclose(np.asarray(m2.v_wrong), [0.0, 0.0], atol=TOL_V)
    m3 = run(traj(n, x, v, contacts(n)), make([3.9, 3.9], seg_start=[0.0, 5.0], t_end=11.0, settle=4.0))
    np.testing.assert_allclose(np.asarray(m3.v_wrong), [0.0, 0.0], atol=0.0)


def _td_states(d: dict, sc) -> list[np.ndarray]:
    """Reference d_steady inputs: per leg, the states at touch-downs inside the (single) window."""
    out = []
    ws, we = float(sc.win_start[0]), float(sc.win_end[0])
    for leg in range(2):
        c = d["contact"][:, leg]
        idx = [i for i in range(1, len(c)) if c[i] and not c[i - 1] and ws <= d["t"][i] <= we]
        out.append(np.array([[d["z"][i], d["vx"][i], d["theta"][i], d["x_ankle"][i, leg] - d["x"][i],
                              d["x_ankle"][i, 1 - leg] - d["x"][i]] for i in idx]))
    return out


def test_d_steady_is_zero_for_periodic_gait_and_matches_reference_for_aperiodic_gait():
    sc = make([3.0], t_end=6.2, settle=2.0)
    n = 1240
    t = np.arange(n + 1) * DT
    periodic = steady(n, z=1.0 + 0.03 * np.cos(2 * np.pi * t / 0.35))
    mp = run(periodic, sc)
    assert int(np.min(np.asarray(mp.n_td_win))) >= M.D_STEADY_MIN_TD
    assert float(mp.d_steady) < 1e-3

    aperiodic = steady(n, z=1.0 + 0.03 * np.sin(2 * np.pi * t / 0.83),
                       theta=0.1 + 0.05 * np.sin(2 * np.pi * t / 1.9))
    ma = run(aperiodic, sc)
    diffs = [np.diff(s, axis=0) / np.asarray(M.D_STEADY_SCALE) for s in _td_states(aperiodic, sc)]
    want = math.sqrt(np.mean(np.concatenate(diffs) ** 2))
    assert want > 0.5  # the reference itself says "unsteady"
    assert float(ma.d_steady) == pytest.approx(want, rel=1e-4)


def test_d_steady_is_the_large_value_with_fewer_than_three_touch_downs_per_leg():
    sc = make([3.0], t_end=2.6, settle=2.0)  # 0.6 s window: at most 2 touch-downs per leg
    m = run(steady(520), sc)
    k = int(np.min(np.asarray(m.n_td_win)))
    assert k < M.D_STEADY_MIN_TD
    assert float(m.d_steady) == pytest.approx(M.D_STEADY_FEW * (2.0 - k / M.D_STEADY_MIN_TD))
    assert M.D_STEADY_FEW <= float(m.d_steady) <= 2 * M.D_STEADY_FEW


def test_d_steady_without_any_touch_down_is_worse_than_with_a_few():
    sc = make([3.0], t_end=1.0, settle=0.5)
    n = 200
    standing = run(traj(n, np.zeros(n + 1), np.zeros(n + 1), contacts(n)), sc)
    assert float(standing.d_steady) == pytest.approx(2 * M.D_STEADY_FEW)


def test_cost_of_transport_is_guarded_when_the_model_does_not_move():
    sc = make([3.0], t_end=1.0, settle=0.5)
    n = 200
    m = run(traj(n, np.zeros(n + 1), np.zeros(n + 1), contacts(n)), sc)
    assert float(m.cost_of_transport) == M.COT_NO_DISTANCE
    assert float(m.v_step) == 0.0


def test_jit_vmap_scan_equals_eager_loop():
    # a fast gait (stride 0.2 s: 40 steps, contact 15) keeps the eager loop short: 120 steps, 6 TDs
    sc = make([3.0], t_end=0.6, settle=0.2)
    n = 120
    t = np.arange(n + 1) * DT
    ds = [traj(n, v * t, np.full(n + 1, v), contacts(n, p=40, c=15), z=1.0 + 0.02 * np.sin(t * w))
          for v, w in ((2.5, 7.0), (3.5, 11.0))]
    info0 = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[to_info(d, 0) for d in ds])
    infos = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[to_info(d, slice(1, None)) for d in ds])
    got = jax.jit(jax.vmap(_run, in_axes=(0, 0, None)))(info0, infos, sc)
    # float32: XLA's fused jitted arithmetic may differ from op-by-op dispatch in the last bit
    tol = 0.0 if jnp.asarray(0.0).dtype == jnp.float64 else 1e-6
    for b, d in enumerate(ds):
        m = M.init(to_info(d, 0), sc)
        for i in range(1, n + 1):
            m = M.update(m, to_info(d, i), sc, DT)
        for path, want in jax.tree_util.tree_flatten_with_path(m)[0]:
            g = np.asarray(functools.reduce(lambda o, k: getattr(o, k.name), path, got))[b]
            np.testing.assert_allclose(g, np.asarray(want), rtol=tol, atol=tol, err_msg=jax.tree_util.keystr(path))
        assert int(m.n_steps) > 0 and float(m.v_avg[0]) > 0


def test_measures_keep_dtypes_and_shapes_through_update():
    sc = make([3.0, 3.5], seg_start=[0.0, 1.0], t_end=2.0, settle=0.5)
    d = steady(10)
    m0 = M.init(to_info(d, 0), sc)
    m1 = M.update(m0, to_info(d, 1), sc, DT)
    for a, b in zip(jax.tree_util.tree_leaves(m0), jax.tree_util.tree_leaves(m1)):
        assert a.dtype == b.dtype and a.shape == b.shape
    assert m0.n_td.dtype == jnp.int32 and m0.t_reach.shape == (2,) and m0.step_len_sum.shape == (2,)
