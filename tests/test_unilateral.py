"""The ground pushes and never pulls, and the force that is recorded is the force the integrator applied.

The applied generalised force of a step is rebuilt from the momentum change, Q = M(q_k)(v_{k+1} - v_k)/dt
+ bias(q_k, v_k). On the two root translations no muscle or joint-stop torque acts, so Q[0:2] is
the total ground force (plus any push) on the body: what a force plate under the whole course reads.
"""
import functools
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import physics, scenario, step as st
from neuromech import contact, implicit, limits, muscles, planar, skeleton, terrain, wparams
from neuromech.body import DEFAULT

ROOT = pathlib.Path(__file__).resolve().parent.parent
GAIT = ROOT / "results" / "paper" / "runner_3ms" / "best_w.json"  # the committed gait of the current plant
FLAT = jnp.asarray(terrain.flat(), jnp.float32)
MU = DEFAULT.contact.mu_stick


# ------------------------------------------------------------------ one point mass on the ground
def _point_mass(m, depth, b_n, u0, a_t=0.0, b_t=0.0, mu=MU):
    """A 2-dof point mass (x, z) with one contact point: M = m I, J = I."""
    eye = jnp.eye(2)
    rows = implicit.Rows(jac_n=eye[1:2], a_n=jnp.asarray([1e4 * depth]), b_n=jnp.asarray([b_n]),
                         jac_t=eye[0:1], a_t=jnp.asarray([a_t]), b_t=jnp.asarray([b_t]), mu=jnp.asarray([mu]))
    return m * eye, rows, jnp.asarray(u0, jnp.float32)


def test_a_point_separating_faster_than_the_law_allows_feels_no_force():
    # f = a - b u: zero once u > a / b. The linearised step would pull it back (f < 0); this one
    # leaves it on its free flight.
    mass, rows, v = _point_mass(1.0, 0.002, 2000.0, [0.0, 0.5])
    sol = implicit.step(mass, jnp.zeros(2), v, rows, 5e-4)
    assert float(sol.f_n[0]) == 0.0
    np.testing.assert_allclose(np.asarray(sol.qvel), [0.0, 0.5], rtol=1e-6)


def test_an_approaching_point_gets_the_law_at_its_end_of_step_velocity():
    mass, rows, v = _point_mass(2.0, 0.002, 2000.0, [0.0, -0.5])
    dt = 5e-4
    sol = implicit.step(mass, jnp.zeros(2), v, rows, dt)
    u = float(sol.qvel[1])
    np.testing.assert_allclose(float(sol.f_n[0]), float(rows.a_n[0]) - 2000.0 * u, rtol=1e-5)
    np.testing.assert_allclose(2.0 * (u + 0.5) / dt, float(sol.f_n[0]), rtol=1e-4)  # momentum


def test_stiction_is_capped_at_mu_stick_fn():
    # a stiff tangential spring pulling far harder than friction allows
    mass, rows, v = _point_mass(1.0, 0.002, 500.0, [0.0, 0.0], a_t=1e4, b_t=100.0)
    sol = implicit.step(mass, jnp.zeros(2), v, rows, 5e-4)
    assert float(sol.f_n[0]) > 0.0
    np.testing.assert_allclose(float(sol.f_t[0]), MU * float(sol.f_n[0]), rtol=1e-5)


def test_sliding_friction_opposes_the_slip_and_stops_a_slow_point_without_reversing_it():
    mu = DEFAULT.contact.mu_slide
    # fast slip: kinetic friction mu_slide f_n against the motion, the point keeps sliding
    mass, rows, v = _point_mass(1.0, 0.002, 500.0, [0.3, 0.0], b_t=contact.B_SLIDE, mu=mu)
    sol = implicit.step(mass, jnp.zeros(2), v, rows, 5e-4)
    np.testing.assert_allclose(float(sol.f_t[0]), -mu * float(sol.f_n[0]), rtol=1e-5)
    assert 0.0 < float(sol.qvel[0]) < 0.3
    # slow slip that friction can stop within the step: it stops (no overshoot through zero)
    mass, rows, v = _point_mass(1.0, 0.002, 500.0, [0.002, 0.0], b_t=contact.B_SLIDE, mu=mu)
    sol = implicit.step(mass, jnp.zeros(2), v, rows, 5e-4)
    assert abs(float(sol.qvel[0])) < 1e-3 * DEFAULT.contact.v_limit / 0.01
    assert abs(float(sol.f_t[0])) < mu * float(sol.f_n[0])


# ------------------------------------------------------------------ whole recorded runs
def _record(ec, advance, s0, n):
    """(q_k, v_k, v_k+1, grf_k+1, done) of every step of a scan of `advance`, and the final state."""
    def body(s, _):
        s2 = advance(s)
        return s2, (s.phys.qpos, s.phys.qvel, s2.phys.qvel, s2.phys.grf, s2.done)
    last, ys = jax.jit(lambda s: jax.lax.scan(body, s, None, length=n))(s0)
    return ys, last


def _rebuilt_root_force(seg, q, v, v2, dt):
    mass, bias = jax.jit(jax.vmap(lambda a, b: planar.mass_and_bias(seg, a, b)))(q, v)
    return np.asarray(jnp.einsum("nij,nj->ni", mass, (v2 - v) / dt) + bias)[:, :2]


@functools.lru_cache(maxsize=None)
def _gait_run(dt=5e-4, t=3.0):
    ec = st.EnvConsts.build(dt=dt, backend="planar")
    sc = scenario.make([3.0], t_end=t, settle=1.5)
    w = jnp.asarray(wparams.load(GAIT), jnp.float32)
    out, last = _record(ec, lambda s: st.step(ec, w, jnp.zeros(5), sc, s), st.reset(ec, sc), int(round(t / dt)))
    return ec, [np.asarray(x) for x in out], sc, jax.tree.map(np.asarray, last.meas)


def _check_one_ground_force(seg, weight, dt, q, v, v2, grf, done):
    ok = ~done
    rebuilt = _rebuilt_root_force(seg, q, v, v2, dt)[ok]
    recorded = grf[ok].sum(axis=(1, 2))  # total [F_x, F_z] over both feet, heel and ball
    assert np.abs(rebuilt - recorded).max() < 2e-3 * weight  # float32 rounding of M dv / dt
    assert rebuilt[:, 1].min() > -2e-3 * weight  # the ground never pulls, as the momentum shows
    assert grf[..., 1].min() >= 0.0
    assert (np.abs(grf[..., 0]) <= MU * grf[..., 1] * (1 + 1e-5) + 1e-3).all()  # inside the cone


def _chatter(f: np.ndarray) -> float:
    """N, the largest dt-period oscillation of any point's force (n, 2, 2): three successive changes
    of alternating sign, measured by the smallest of the three (a touch-down peak is one reversal)."""
    d = np.diff(f, axis=0)
    two = (d[:-2] * d[1:-1] < 0) & (d[1:-1] * d[2:] < 0)
    amp = np.minimum(np.minimum(np.abs(d[:-2]), np.abs(d[1:-1])), np.abs(d[2:]))
    return float(np.where(two, amp, 0.0).max())


def test_running_gait_applied_force_equals_recorded_is_never_negative_and_stays_in_the_cone():
    ec, (q, v, v2, grf, done), *_ = _gait_run()
    assert grf[..., 1].sum(axis=(1, 2)).max() > ec.phys.weight  # it ran on the ground
    _check_one_ground_force(ec.body.seg, ec.phys.weight, ec.dt, q, v, v2, grf, done)


def test_running_gait_ground_force_has_no_step_to_step_chatter():
    ec, (q, v, v2, grf, done), *_ = _gait_run()
    # a dt-period oscillation of any contact point's force stays below 2 % of body weight
    assert _chatter(grf[..., 1]) < 0.02 * ec.phys.weight
    assert _chatter(grf[..., 0]) < 0.02 * ec.phys.weight


def test_the_ground_force_measures_read_the_applied_force_step_by_step():
    # grf_peak: the largest per-leg normal force of a step in the window; grf_exc: its excess over
    # 3 BW integrated over the window time (envs/measures.py)
    from envs import measures
    ec, (q, v, v2, grf, done), sc, m = _gait_run()
    assert not done.any()
    f_bw = grf[..., 1].sum(axis=-1) / ec.phys.weight  # (n, 2) per leg
    t = (np.arange(len(f_bw)) + 1) * ec.dt
    ws, we = float(sc.win_start[0]), float(sc.win_end[0])
    w_time = np.clip(np.minimum(t, we) - np.maximum(t - ec.dt, ws), 0.0, None)
    assert f_bw[w_time > 0].max() > 1.5  # it ran on the ground
    assert float(m.grf_peak) == pytest.approx(f_bw[w_time > 0].max(), rel=1e-5)
    # this runner lands softly, below the human-range cap (the excess itself on a spiking trajectory:
    # tests/test_measures.py), so its excess must read 0
    assert f_bw[w_time > 0].max() < measures.GRF_CAP_BW and float(m.grf_exc) == 0.0


def test_passive_drop_and_slide_applied_force_equals_recorded_is_never_negative_and_stays_in_the_cone():
    pc = physics.PhysConsts.build(DEFAULT, 5e-4, backend="planar")
    qpos = np.zeros(9)
    qpos[5] = qpos[8] = -0.05
    pts = np.asarray(skeleton.points(DEFAULT.seg, jnp.asarray(qpos)))
    qpos[1] = 0.05 - pts[:4, 1].min()
    qvel = np.zeros(9)
    qvel[0] = 1.5  # lands moving forward: the feet stick, then slide, then stop
    ps0 = physics.init_state(pc, qpos, qvel)
    phi0 = skeleton.inner_angles(jnp.asarray(qpos, jnp.float32))

    def body(ps, _):
        # the posture is held by joint springs, a fixture taken explicitly: softer than test_contact's
        # 4000 N m/rad, whose own dt-period ringing on the tipping foot would be measured as chatter
        hold = -1500.0 * (skeleton.inner_angles(ps.qpos) - phi0) - 15.0 * skeleton.inner_rates(ps.qvel)
        ps2, _ = physics.passive_step(pc, ps, FLAT, tau_extra=hold)
        return ps2, (ps.qpos, ps.qvel, ps2.qvel, ps2.grf, ps2.con.stick)

    _, out = jax.jit(lambda p: jax.lax.scan(body, p, None, length=3000))(ps0)
    q, v, v2, grf, stick = [np.asarray(x) for x in out]
    loaded = grf[..., 1] > 0
    # no dt-period chatter (3 % of body weight: the passive foot re-sticks and skids several times)
    assert _chatter(grf[..., 1]) < 0.03 * pc.weight and _chatter(grf[..., 0]) < 0.03 * pc.weight
    assert (loaded & ~stick).any() and (loaded & stick).any()  # it both slid and stuck
    _check_one_ground_force(DEFAULT.seg, pc.weight, pc.dt, q, v, v2, grf, np.zeros(len(q), bool))


def test_vertical_impulse_of_a_running_stride_is_body_weight_times_stride_time():
    ec, (q, v, v2, grf, done), *_ = _gait_run()
    fz_r = grf[:, 0, :, 1].sum(-1)
    down = np.flatnonzero(np.diff((fz_r > 0).astype(int)) == 1) + 1  # right touch-downs
    down = down[~done[down]]
    assert len(down) >= 4, "fewer than three complete strides"
    fz = grf[..., 1].sum(axis=(1, 2))
    # the body's vertical momentum is the generalised momentum of the rootz slide, (M v)[1]
    mass, _ = jax.jit(jax.vmap(lambda a, b: planar.mass_and_bias(ec.body.seg, a, b)))(q[down], v[down])
    p_z = np.asarray(jnp.einsum("nj,nj->n", mass[:, 1], v[down]))
    ratios, steadiness = [], []
    for k, (a, b) in enumerate(zip(down[:-1], down[1:])):
        bw_t = ec.phys.weight * (b - a) * ec.dt
        ratio = fz[a:b].sum() * ec.dt / bw_t
        # impulse - BW T is the momentum change: the recorded force is the whole story
        assert ratio - 1.0 == pytest.approx((p_z[k + 1] - p_z[k]) / bw_t, abs=2e-3)
        ratios.append(ratio)
        steadiness.append(abs(p_z[k + 1] - p_z[k]) / bw_t)
    # over the steadiest stride (vertical momentum repeats within 0.5 % of BW T): BW T within 1 %
    k = int(np.argmin(steadiness))
    assert steadiness[k] < 5e-3 and ratios[k] == pytest.approx(1.0, abs=0.01)


def test_the_active_set_settles_within_its_rounds_on_every_step_of_a_gait():
    ec = st.EnvConsts.build(backend="planar")
    sc = scenario.make([3.0], t_end=3.0, settle=1.5)
    w = jnp.asarray(wparams.load(GAIT), jnp.float32)

    def body(s, _):
        return st.step(ec, w, jnp.zeros(5), sc, s), s.phys

    _, traj = jax.jit(lambda s: jax.lax.scan(body, s, None, length=6000))(st.reset(ec, sc))
    loaded = np.flatnonzero(np.asarray(traj.grf[..., 1].sum(axis=(1, 2))) > 0)
    assert len(loaded) > 1000
    traj = jax.tree_util.tree_map(lambda x: x[loaded], traj)

    def solve(ps, n_iter):  # the step's own rows and forces, with n_iter rounds
        sd, _ = physics.sense(ec.phys, ps, sc.terrain)
        mass, bias = planar.mass_and_bias(ec.phys.seg, ps.qpos, ps.qvel)
        tau = muscles.joint_torques(ec.phys.mtu, sd.phi, sd.mus_out.f_mtu)
        rows, _ = physics._rows(ec.phys, ps.qpos, sd)
        return implicit.step(mass, skeleton.inner_to_qfrc(tau) - bias, ps.qvel, rows, ec.dt, n_iter=n_iter)

    a = jax.jit(jax.vmap(lambda p: solve(p, implicit.N_ITER)))(traj)
    b = jax.jit(jax.vmap(lambda p: solve(p, 3 * implicit.N_ITER)))(traj)
    # a mode at its boundary (a law value within rounding of 0) may flip between rounds; what matters is
    # that the forces are those of three times the rounds
    assert float(jnp.mean(a.settled)) > 0.98
    np.testing.assert_allclose(np.asarray(a.f_n), np.asarray(b.f_n), atol=1e-3 * ec.phys.weight)
    np.testing.assert_allclose(np.asarray(a.f_t), np.asarray(b.f_t), atol=1e-3 * ec.phys.weight)


def test_joint_stop_rows_are_the_limit_law_and_only_push_the_joint_out():
    lc = limits.LimitConsts.from_body(DEFAULT.limits)
    deg = np.pi / 180
    phi = jnp.asarray([[180 * deg, 178 * deg, 100 * deg], [180 * deg, 170 * deg, 65 * deg]])
    a, b, s = limits.law(lc, phi)
    c, w = DEFAULT.limits.c, DEFAULT.limits.w_max
    # right knee 3 deg past its 175 deg stop, left ankle 5 deg below 70 deg; nothing else engaged
    np.testing.assert_allclose(np.asarray(a), [[0, c * 3 * deg, 0], [0, 0, c * 5 * deg]], rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(np.asarray(b), np.asarray(a) / w, rtol=1e-5)
    assert float(s[0, 1]) == -1.0 and float(s[1, 2]) == 1.0  # the knee is pushed to flex, the ankle up
    # torque s * max(a - b u, 0) with u = s * rate: the facts' law while pushing, zero when let go fast
    tau = lambda rate, j: float(s[j] * max(float(a[j] - b[j] * s[j] * rate), 0.0))
    knee = (0, 1)
    assert tau(0.0, knee) == pytest.approx(-c * 3 * deg * (1 + 0.0), rel=1e-4)
    assert tau(0.5 * w, knee) == pytest.approx(-c * 3 * deg * (1 + 0.5), rel=1e-4)  # still extending
    assert tau(-2 * w, knee) == 0.0  # flexing out of the stop faster than w_max: no hold
