"""Figures (experiments/figures/plots.py) from small stored results built here: a synthetic, exactly periodic
trajectory.npz (no simulation), a synthetic w sweep; and one short real recording (slow: it compiles
the recording rollout once)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from experiments import cli
from experiments.figures import plots
from experiments.figures.fig3 import fig3, fig3_measures
from experiments.figures.fig4 import fig4
from experiments.figures.gait_cycles import N_CYCLE, touchdowns
from experiments.figures.speed import fig5, fig6
from experiments.runs import recording
from experiments.store import results

PERIOD = 0.7  # s, synthetic gait cycle
DT_S = 0.005  # s between samples (stride 10 at dt 0.5 ms)
STANCE = 0.35  # stance fraction of the synthetic cycle
TD0 = 0.35  # s, first right touch-down
MASS = 80.0
ANGLE_TOL = 0.25  # deg: the touch-down is found ~0.3 ms late by the 5 N threshold on a sine ramp
TORQUE_TOL = 0.5  # N m


def _shape(p):
    """Analytic Fig. 3 quantities at cycle phase p in [0, 1) (plot units)."""
    return {
        "trunk": 6.0 + 2.0 * np.sin(4 * np.pi * p),
        "hip": 30.0 * np.cos(2 * np.pi * p),
        "knee": 20.0 + 60.0 * np.sin(np.pi * p) ** 2,
        "ankle": 10.0 * np.sin(2 * np.pi * p),
        "tau_hip": 80.0 * np.sin(2 * np.pi * p),
        "tau_knee": -40.0 * np.cos(2 * np.pi * p),
        "tau_ankle": 100.0 * np.sin(np.pi * p) ** 2,
    }


def _fn(p):
    """Normal force (N) at cycle phase p: a sine hump over the stance, 0 in swing."""
    return np.where(p < STANCE, 2.5 * MASS * 9.81 * np.sin(np.pi * np.minimum(p, STANCE) / STANCE), 0.0)


def synthetic_trajectory(v_seg=(3.0,), seg_start=(0.0,), t_end=4.2, labels=("v3.00",), win=(1.0, 4.2)):
    """A trajectory dict in the trajectory.npz format: every rollout the same periodic gait at 3 m/s."""
    t = DT_S * np.arange(1, int(round(t_end / DT_S)) + 1)
    n, R = t.size, len(labels)
    p_r = ((t - TD0) / PERIOD) % 1.0
    p_l = (p_r + 0.5) % 1.0
    s = _shape(p_r)
    sl = _shape(p_l)
    deg = np.deg2rad
    phi = np.zeros((n, 2, 3))
    tau = np.zeros((n, 2, 3))
    for leg, q in ((0, s), (1, sl)):
        phi[:, leg] = np.stack([np.pi - deg(q["hip"]), np.pi - deg(q["knee"]), np.pi / 2 - deg(q["ankle"])], -1)
        tau[:, leg] = np.stack([q["tau_hip"], q["tau_knee"], q["tau_ankle"]], -1)
    qpos = np.zeros((n, 9))
    qpos[:, 0] = 0.5 + 3.0 * t
    qpos[:, 1] = 0.95
    qpos[:, 2] = deg(s["trunk"])
    grf = np.zeros((n, 2, 2))
    grf[:, 0, 1], grf[:, 1, 1] = _fn(p_r), _fn(p_l)
    v_seg = np.asarray(v_seg, np.float32)
    starts = np.asarray(seg_start, np.float32)
    v_tgt = v_seg[np.searchsorted(starts, t, side="right") - 1]
    rep = lambda a: np.repeat(a[None], R, axis=0).astype(np.float32)
    v_step = rep(3.0 + 0.1 * np.sin(t)) + 0.05 * np.arange(R)[:, None]
    d = {"t": rep(t), "qpos": rep(qpos), "qvel": rep(np.zeros((n, 9))), "phi": rep(phi), "tau": rep(tau), "tau_lim": rep(np.zeros_like(tau)),
         "grf": rep(grf), "grf_peak": rep(grf[:, :, 1]), "stim": rep(np.zeros((n, 2, 9))), "act": rep(np.zeros((n, 2, 9))),
         "f_mtu": rep(np.zeros((n, 2, 9))), "vx": rep(3.0 + 0.3 * np.sin(2 * np.pi * t / PERIOD)),
         "v_step": v_step, "v_tgt": rep(v_tgt), "phase": np.zeros((R, n, 2), np.int32),
         "done": np.zeros((R, n), bool), "label": np.array(labels), "search": np.zeros(R, np.int32),
         "seg_v_tgt": rep(v_seg), "seg_start": rep(starts), "win_start": rep(np.full(v_seg.size, win[0])),
         "win_end": rep(np.full(v_seg.size, win[1])), "terrain": rep(np.zeros(401)),
         "meta": np.array(json.dumps({"version": 1, "config": "synthetic", "dt": 5e-4, "stride": 10,
                                      "t_sim": t_end, "body_mass": MASS}))}
    return d


def make_result(tmp: Path, traj: dict | None = None, config: str = "smoke") -> Path:
    """A result folder: config.resolved.json, best_w.json (the defaults) and, if given, trajectory.npz."""
    from experiments.configs import config as config_mod
    from neuromech import wparams

    res = tmp / "res"
    res.mkdir()
    cfg = config_mod.load(config)
    (res / "config.resolved.json").write_text(cfg.model_dump_json(indent=2))
    wparams.save(res / "best_w.json", wparams.defaults(), meta={"v_tgt": 3.0})
    if traj is not None:
        results.save_trajectory(res / results.TRAJ_FILE, traj)
    return res


def _lines(fig) -> dict:
    return {ln.get_gid(): ln for ax in fig.axes for ln in ax.get_lines() if ln.get_gid()}


def test_touchdowns_found_at_force_rise_and_bounces_ignored():
    t = np.arange(0, 3.0, 0.001)
    fn = np.where((t % 1.0) < 0.3, 500.0, 0.0)
    fn[(t > 0.32) & (t < 0.34)] = 500.0  # a bounce 20 ms after lift-off: not a touch-down
    tds, los = touchdowns(t, fn)
    np.testing.assert_allclose(tds, [1.0, 2.0], atol=1e-3)  # t = 0 starts in contact: no touch-down
    np.testing.assert_allclose(los, [0.34, 1.3, 2.3], atol=1e-3)


def test_fig3_plots_cycle_mean_of_trajectory_in_paper_sign_convention():
    d = synthetic_trajectory()
    fig = fig3(d)
    g = fig.fig3_data["v3.00"]
    assert g["bounds"].shape == (4, 2) and g["in_window"]  # cycles starting at 1.05, 1.75, 2.45, 3.15 s
    np.testing.assert_allclose(g["bounds"][:, 0], [1.05, 1.75, 2.45, 3.15], atol=1e-3)
    lines = _lines(fig)
    expect = _shape(np.linspace(0.0, 1.0, N_CYCLE))  # periodic: phase 1 = phase 0
    for key, ref in expect.items():
        ln = lines[f"v3.00:{key}"]
        np.testing.assert_allclose(ln.get_xdata(), np.linspace(0, 100, N_CYCLE))
        tol = TORQUE_TOL if key.startswith("tau") else ANGLE_TOL
        np.testing.assert_allclose(ln.get_ydata(), ref, atol=tol, err_msg=key)
        assert np.all(g[key].std(axis=0) < tol), key  # periodic data: the cycles agree
    grf = lines["v3.00:grf"].get_ydata()
    p = np.linspace(0.0, 1.0, N_CYCLE)
    np.testing.assert_allclose(grf, _fn(p) / (MASS * 9.81), atol=0.02)  # body weights
    np.testing.assert_allclose(np.nanmean(g["stance_pct"]), 100 * STANCE, atol=0.2)
    np.testing.assert_allclose(g["speed"], 3.0, atol=1e-6)
    x = lines["v3.00:grf_peak"]  # each cycle's peak over every step (here = the samples): the hump's top
    np.testing.assert_allclose(x.get_ydata(), 2.5, rtol=1e-3)
    np.testing.assert_allclose(x.get_xdata(), 50 * STANCE, atol=DT_S / PERIOD * 100)


def test_fig3_draws_the_window_its_measure_table_measures_the_last_of_a_schedule():
    d = synthetic_trajectory(v_seg=(3.0, 3.0), seg_start=(0.0, 3.0), t_end=6.0)
    d["win_start"][:] = (1.0, 3.5)  # two v_avg windows: Fig. 3 and fig3_measures both take the last
    d["win_end"][:] = (2.9, 6.0)
    g = fig3(d).fig3_data["v3.00"]
    assert g["in_window"]
    np.testing.assert_allclose(g["bounds"][:, 0], [3.85, 4.55, 5.25], atol=1e-3)
    assert "v3.00" in fig3_measures(d)


def test_fig3_draws_each_human_curve_once_per_panel_also_where_it_has_fewer_speeds():
    d = synthetic_trajectory(labels=("slow", "fast"))
    d["qpos"][1][:, 0] = 0.5 + 4.0 * d["t"][1]  # the second rollout at 4 m/s: human curves at 3 and 4 m/s
    fig = fig3(d)
    for ax in fig.axes:
        human = [ln.get_label() for ln in ax.get_lines() if str(ln.get_gid()).startswith("human:")]
        assert len(human) == len(set(human)), human  # label = the human curve's own speed and source
    gids = set(_lines(fig))
    assert {"human:hip:3", "human:hip:4"} <= gids  # angles: one curve per recorded speed
    assert sum(g.startswith("human:tau_hip:") for g in gids) == 1  # torques: recorded at one speed only


def test_gait_measures_count_stances_of_both_legs_and_not_a_swing_foot_grazing_the_ground():
    from experiments.figures import human
    dt, T, W = 5e-4, 0.7, MASS * 9.81  # 0.5 ms samples; cycle T, the left leg half a cycle behind
    t = np.arange(0.0, 4.2, dt)
    fz = np.stack([_fn(((t - TD0) / T) % 1.0), _fn(((t - TD0) / T + 0.5) % 1.0)], -1)
    graze = ((t - TD0) / T) % 1.0
    fz[(graze > 0.70) & (graze < 0.70 + 0.004 / T), 0] = 30.0  # a 4 ms graze in the right leg's swing
    m = human.gait_measures(t, fz, np.zeros_like(fz), np.zeros(t.size), 3.0 * t, W, 1.0, 4.2, 4.0)
    np.testing.assert_allclose(m["contact_time"], STANCE * T, atol=2e-3)  # 20 N: 0.8 ms in at each end
    np.testing.assert_allclose(m["step_frequency"], 2.0 / T, rtol=1e-3)  # a step per leg per cycle
    np.testing.assert_allclose(m["step_length"], 3.0 * T / 2.0, rtol=1e-3)
    np.testing.assert_allclose(m["vgrf_peak"], 2.5, rtol=1e-3)  # the sine hump's top, not the graze's 30 N
    np.testing.assert_allclose(m["vgrf_peak_pct"], 50.0, atol=1.0)
    peak = fz.copy()  # a spike of 5 BW between two samples, in every stance: read where it is recorded
    for leg, shift in ((0, 0.0), (1, 0.5)):
        ph = ((t - TD0) / T + shift) % 1.0
        peak[(ph > 0.1 * STANCE) & (ph < 0.1 * STANCE + 2.5 * dt / T), leg] = 5.0 * W
    m2 = human.gait_measures(t, fz, np.zeros_like(fz), np.zeros(t.size), 3.0 * t, W, 1.0, 4.2, 4.0, peak)
    np.testing.assert_allclose(m2["vgrf_peak"], 5.0, rtol=1e-6)
    np.testing.assert_allclose(m2["vgrf_peak_pct"], 10.0, atol=1.0)
    assert m2["contact_time"] == m["contact_time"]


def test_fig3_skips_rollout_without_complete_cycle_with_message():
    d = synthetic_trajectory(t_end=0.6, win=(0.0, 0.6))  # one touch-down only
    msgs = []
    assert fig3(d, msgs.append) is None
    assert any("no complete gait cycle" in m for m in msgs)


def test_plot_command_writes_fig3_png_and_svg_from_stored_trajectory(tmp_path):
    res = make_result(tmp_path, synthetic_trajectory())
    assert cli.main(["plot", str(res), "--figs", "3", "--no-record"]) == 0
    png, svg = res / "fig3.png", res / "fig3.svg"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert b"<svg" in svg.read_bytes()[:2000]


def test_plot_out_writes_the_figures_elsewhere_and_leaves_the_result_folder_alone(tmp_path):
    res = make_result(tmp_path, synthetic_trajectory())
    before = sorted(p.name for p in res.iterdir())
    assert cli.main(["plot", str(res), "--figs", "3", "--no-record", "--out", str(tmp_path / "figs")]) == 0
    assert (tmp_path / "figs" / "fig3.png").is_file() and (tmp_path / "figs" / "fig3.svg").is_file()
    assert sorted(p.name for p in res.iterdir()) == before
    # a recording in the --out folder is read from there (the pipeline's figures folder, made once)
    (res / results.TRAJ_FILE).rename(tmp_path / "figs" / results.TRAJ_FILE)
    (tmp_path / "figs" / "fig3.png").unlink()
    assert cli.main(["plot", str(res), "--figs", "3", "--no-record", "--out", str(tmp_path / "figs")]) == 0
    assert (tmp_path / "figs" / "fig3.png").is_file() and not (res / results.TRAJ_FILE).exists()


def test_a_figure_made_again_from_the_same_data_has_the_same_bytes(tmp_path):
    """No date and no random element ids in the files: regenerating a committed figure changes it only
    where its data changed."""
    from experiments.figures import common
    made = []
    for k in range(2):
        fig = common.figure(3, 2)
        fig.subplots().plot([1, 2, 3], [3, 1, 4], gid="line")
        (tmp_path / str(k)).mkdir()
        made.append([p.read_bytes() for p in common.save(fig, tmp_path / str(k), "f")])
    assert made[0] == made[1] and b"<dc:date>" not in made[0][1]


def test_plot_skips_figures_without_data_and_exits_0(tmp_path, capsys):
    res = make_result(tmp_path)  # no trajectory, no sweep
    assert cli.main(["plot", str(res), "--no-record"]) == 0
    err = capsys.readouterr().err
    assert "fig4: skipped" in err and "skipped, no trajectory.npz" in err
    assert not list(res.glob("fig*"))


def test_fig5_lines_equal_trajectory_speeds_through_speed_change(tmp_path):
    d = synthetic_trajectory(v_seg=(2.4, 3.9), seg_start=(0.0, 2.0), labels=("acc", "dec"))
    res = make_result(tmp_path, d)
    out = plots.plot_result(res, figs=(5, 6), record=False)
    assert set(out) == {5} and all(p.is_file() for p in out[5])  # 2 segments: Fig. 5, not Fig. 6
    lines = _lines(fig5(results.load_trajectory(res / results.TRAJ_FILE)))
    for r, lab in enumerate(("acc", "dec")):
        for key in ("v_step", "v_tgt", "vx"):
            np.testing.assert_array_equal(lines[f"{lab}:{key}"].get_ydata(), d[key][r])
            np.testing.assert_array_equal(lines[f"{lab}:{key}"].get_xdata(), d["t"][r])
    np.testing.assert_array_equal(np.unique(lines["acc:v_tgt"].get_ydata()), np.float32([2.4, 3.9]))


def test_fig6_lines_equal_trajectory_for_tracking_schedule(tmp_path):
    d = synthetic_trajectory(v_seg=(3.0, 3.6, 2.6), seg_start=(0.0, 1.5, 3.0), labels=("track",))
    res = make_result(tmp_path, d)
    out = plots.plot_result(res, figs=(5, 6), record=False)
    assert set(out) == {6} and (res / "fig6.png").is_file() and (res / "fig6.svg").is_file()
    lines = _lines(fig6(d))
    np.testing.assert_array_equal(lines["track:v_tgt"].get_ydata(), d["v_tgt"][0])
    np.testing.assert_array_equal(lines["track:v_step"].get_ydata(), d["v_step"][0])


def _sweep(res: Path):
    v = [2.4, 3.0, 3.6]
    branch = ["steady", "fall", "success"]
    (res / "sweep.json").write_text(json.dumps({"v_tgt": v, "files": [f"best_w_v{x:.2f}.json" for x in v],
                                                "best_J": [10.0, 2900.0, 8.0], "branch": branch}))
    scen = lambda va, sl: {"v_avg": va, "step_len_mean": sl}
    bm = {"generation": 3, "searches": [
        {"best_J": 10.0, "branch": "steady", "scenarios": {"v2.40_seed0": scen([2.38], [0.95]),
                                                           "v2.40_seed1": scen([2.42], [1.05])}},
        {"best_J": 2900.0, "branch": "fall", "scenarios": {"v3.00_seed0": scen([0.0], [0.0]),
                                                           "v3.00_seed1": scen([0.0], [0.0])}},
        {"best_J": 8.0, "branch": "success", "scenarios": {"v3.60_seed0": scen([3.55], [1.3]),
                                                           "v3.60_seed1": scen(["nan"], [1.4])}}]}
    (res / "best_measures.json").write_text(json.dumps(bm))


def test_fig4_plots_sweep_speeds_and_step_lengths_of_steady_searches(tmp_path):
    res = make_result(tmp_path)
    _sweep(res)
    assert cli.main(["plot", str(res), "--figs", "4"]) == 0
    assert (res / "fig4.png").is_file() and (res / "fig4.svg").is_file()
    lines = _lines(fig4(res))
    a, b = lines["fig4a_steady"], lines["fig4b_steady"]
    np.testing.assert_allclose(a.get_xdata(), [2.4, 3.6])
    np.testing.assert_allclose(a.get_ydata(), [2.40, np.nan], equal_nan=True)  # mean over seeds; nan kept
    np.testing.assert_allclose(b.get_ydata(), [1.0, 1.35])
    np.testing.assert_allclose(lines["fig4a_other"].get_xdata(), [3.0])
    # the human reference of (b): speed / preferred step frequency (77 strides/min at 2.4 m/s -> 0.935 m)
    h = lines["fig4b_human"]
    np.testing.assert_allclose(h.get_xdata()[0], 2.4)
    np.testing.assert_allclose(h.get_ydata()[0], 2.4 * 60 / 154, atol=1e-3)


def test_trajectory_npz_roundtrip_keeps_arrays_and_meta(tmp_path):
    d = synthetic_trajectory(labels=("a", "b"))
    results.save_trajectory(tmp_path / "t.npz", d)
    e = results.load_trajectory(tmp_path / "t.npz")
    assert e["meta"]["body_mass"] == MASS and list(e["label"]) == ["a", "b"]
    for k in recording.TRAJ_FIELDS:
        np.testing.assert_array_equal(e[k], d[k])


@pytest.mark.slow
def test_record_result_stores_trajectory_of_replayed_best(tmp_path):
    """The real path: config.resolved.json + best_w.json -> envs.rollout.record -> trajectory.npz."""
    res = make_result(tmp_path)
    resolved = json.loads((res / "config.resolved.json").read_text())
    (res / "config.resolved.json").write_text(json.dumps({**resolved, "start_speed": 2.8}))
    msgs = []
    d = recording.record_result(res, t_sim=0.3, stride=10, progress=msgs.append)
    e = results.load_trajectory(res / results.TRAJ_FILE)
    assert list(e["label"]) == ["v3.00"] and e["qpos"].shape == (1, 60, 9) and e["grf"].shape == (1, 60, 2, 2)
    np.testing.assert_allclose(e["t"][0], 5e-3 * np.arange(1, 61), rtol=1e-5)  # every 10th step of 0.5 ms
    # grf_peak: the largest normal force of each foot over the 10 steps up to a sample, the sample's own
    # step among them; a touch-down's rise between two samples shows in it before it shows in the samples
    fn, peak = e["grf"][0, :, :, 1], e["grf_peak"][0]
    assert peak.shape == (60, 2) and np.all(peak >= fn) and peak.max() > 0.0
    assert np.any(peak > fn + 1.0)
    assert e["meta"]["source_hash"] == recording.source_hash(res) and e["meta"]["stride"] == 10
    np.testing.assert_array_equal(e["qpos"], d["qpos"])
    assert np.all(np.isfinite(e["qpos"])) and np.all(e["v_tgt"] == np.float32(3.0))
    assert abs(float(e["qvel"][0, 0, 0]) - 2.8) < 0.05  # the search's start speed, 5 ms into the flight phase
    assert any("recording 1 rollout(s) v3.00" in m for m in msgs)
    # the stored file is used as is (no second simulation): fig5/6 have no speed change, fig3 no cycle
    msgs.clear()
    assert plots.plot_result(res, figs=(3, 5, 6), record=None, progress=msgs.append) == {}
    assert any(m.startswith("using ") for m in msgs) and not any("recording" in m for m in msgs)


def _k_result(tmp_path: Path) -> Path:
    """A K result folder (config.resolved.json, best_K.json) whose init.w_sweep is a synthetic sweep."""
    from experiments.configs import config
    from experiments.runs import runner
    from optim import maps
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    _sweep(sweep)
    res = tmp_path / "K"
    res.mkdir()
    cfg = config.validate({"name": "k", "search": "K", "t_sim": 20.0, "start_speed": "v_tgt",
                           "schedule": [{"label": "acc", "v_tgt": [2.4, 3.9], "t_switch": [10.0]}],
                           "init": {"w_sweep": [str(sweep)]}}, "test")
    (res / "config.resolved.json").write_text(cfg.model_dump_json())
    space, names = runner.w_table()
    pol = maps.k_from_w(space, [3.0], [runner.default_w()], 3.0)
    (res / "best_K.json").write_text(json.dumps(maps.k_to_dict(pol, names)))
    return res


def _kcurve_measures(v_avg, step_len, fell):
    """Measures of S constant-speed rollouts x 1 seed (arrays (S, 1)), the fields the K curve reads."""
    import jax.numpy as jnp
    from flax import struct

    @struct.dataclass
    class M:
        fallen: object
        x_fall: object
        t_ds: object
        v_avg: object
        cost_of_transport: object
        d_steady: object
        t_reach: object
        n_steps: object
        step_len_mean: object

    S = v_avg.shape[0]
    return M(fallen=jnp.asarray(fell), x_fall=jnp.full((S, 1), 30.0), t_ds=jnp.zeros((S, 1)),
             v_avg=jnp.asarray(v_avg[..., None]), cost_of_transport=jnp.full((S, 1), 5.0),
             d_steady=jnp.full((S, 1), 0.2), t_reach=jnp.zeros((S, 1, 1)), n_steps=jnp.full((S, 1), 30),
             step_len_mean=jnp.asarray(step_len[..., None]))


def test_fig4_of_a_k_result_draws_its_policy_curve_beside_the_w_sweep_it_was_fitted_to(tmp_path):
    seen = {}

    def rollouts(speeds, cfg):  # stand-in: runs 0.9 v + 0.3 (an S-curve's middle), falls above 4.0
        seen["speeds"], seen["start_speed"] = speeds, cfg.start_speed
        v = np.asarray(speeds, np.float32)[:, None]

        def run(w, dc):
            assert w.shape == (len(speeds), 64) and not np.any(dc)  # Fig. 4a is K alone, no Δc
            return _kcurve_measures(0.9 * v + 0.3, 0.3 * v, v > 4.0)
        return run

    res = _k_result(tmp_path)
    kc = recording.record_kcurve(res, speeds=(2.4, 3.0, 4.2), rollouts=rollouts, progress=lambda m: None)
    assert seen == {"speeds": [2.4, 3.0, 4.2], "start_speed": "v_tgt"}  # the result's own start
    assert [r["branch"] for r in kc["K"]] == ["steady", "steady", "fall"] and "K_speedmap" not in kc
    assert (res / results.KCURVE_FILE).is_file()
    # a K curve of another run length is stale (`plot --t-sim`, the smoke budget): the settle scales alike
    assert recording.kcurve_fresh(res / results.KCURVE_FILE, res) and recording.kcurve_time(3.0) == (3.0, 1.2)
    assert not recording.kcurve_fresh(res / results.KCURVE_FILE, res, t_sim=3.0)
    fig = fig4(res, progress=lambda m: None, record=False)  # reads the stored kcurve.json
    lines = _lines(fig)
    np.testing.assert_allclose(lines["fig4a_K"].get_xdata(), [2.4, 3.0])  # the fall is not drawn
    np.testing.assert_allclose(lines["fig4a_K"].get_ydata(), [0.9 * 2.4 + 0.3, 0.9 * 3.0 + 0.3], rtol=1e-6)
    np.testing.assert_allclose(lines["fig4b_K"].get_ydata(), [0.72, 0.9], rtol=1e-6)
    np.testing.assert_allclose(lines["fig4a_steady"].get_xdata(), [2.4, 3.6])  # the sweep it was fitted to
    # a changed policy makes the stored curve stale: record=False keeps it, None would re-record
    (res / "best_K.json").write_text((res / "best_K.json").read_text().replace('"kind"', '"kind" ', 1))
    assert json.loads((res / results.KCURVE_FILE).read_text())["source_hash"] != recording.source_hash(res, speedmap=True)
    # a speed map makes the K curve stale (it draws K o f too), but not a trajectory (which never uses it)
    before = recording.source_hash(res), recording.source_hash(res, speedmap=True)
    (res / "speedmap.json").write_text("{}")
    assert recording.source_hash(res) == before[0] and recording.source_hash(res, speedmap=True) != before[1]


def test_the_figures_stage_draws_k_with_the_speed_map_of_the_speedmap_stage(tmp_path, monkeypatch):
    """§III-B's w = K [1, f(v_tgt)]: the pipeline keeps the speed map f in its own stage folder
    (results/paper/speedmap/), not in K's, so the figures stage hands it to Fig. 4, which runs K ∘ f
    beside K alone; the K curve goes to the figures folder, and the K folder is left as it was."""
    import jax

    from experiments.runs import policies, runner
    from experiments.paper import spec, stages
    from optim import maps, speedmap

    out = tmp_path
    res = _k_result(out)  # out/K, with a K whose w changes with the command
    space, names = runner.w_table()
    w0 = np.asarray(runner.default_w())
    w1 = np.asarray(space.from_unit(np.clip(np.asarray(space.to_unit(w0)) + 0.1, 0.0, 1.0)))
    (res / "best_K.json").write_text(json.dumps(maps.k_to_dict(maps.k_from_w(space, [2.4, 3.6], [w0, w1], 3.0), names)))
    smap_file = out / "speedmap" / "speedmap.json"
    speedmap.save(smap_file, speedmap.make([2.0, 3.0, 4.5], [2.3, 3.2, 4.6]))  # f(v) = v + 0.2 ... 0.1
    calls = []

    def rollouts(speeds, **kw):  # stand-in: keeps the w rows it is asked to run; every command on speed
        v = np.asarray(speeds, np.float32)[:, None]

        def run(w, dc):
            calls.append(np.asarray(w))
            return _kcurve_measures(v, 0.3 * v, np.zeros_like(v, bool))
        return run, None

    monkeypatch.setattr(policies, "constant_speed_rollouts", rollouts)
    before = sorted(p.name for p in res.iterdir())
    pipe = spec.Pipeline(stages=(), budgets={"smoke": {"figures": {"K": [4]}}}, early_stop={}, counting={}, source="t")
    stage = spec.Stage(name="figures", item="Figs. 3-6", kind="figures")
    made = stages.run_figures(pipe, stage, "smoke", out, {"K": res, "speedmap": smap_file.parent})
    assert made == {"figures": {"K": ["fig4"]}}
    kc = json.loads((out / "figures" / "K" / results.KCURVE_FILE).read_text())
    v = np.asarray(recording.KCURVE_SPEEDS, np.float32)  # 2.0 ... 4.5 m/s
    fp = policies.load_policy(res, speedmap=smap_file, use_dc=False)
    np.testing.assert_allclose(calls[0], np.asarray(jax.vmap(fp.base.w)(v)), rtol=1e-6)  # K alone
    np.testing.assert_allclose(calls[1], np.asarray(jax.vmap(fp.policy.w)(v)), rtol=1e-6)  # K at f(v)
    assert np.abs(calls[1] - calls[0]).max() > 1e-3  # f moved the command, so the w rows differ
    assert [r["v_tgt"] for r in kc["K_speedmap"]] == list(recording.KCURVE_SPEEDS)
    assert kc["source_hash"] == recording.source_hash(res, speedmap=smap_file)
    assert sorted(p.name for p in res.iterdir()) == before  # nothing written into the K stage's folder
    # a speedmap stage that did not converge leaves no speedmap.json: K alone, no red line
    smap_file.unlink()
    calls.clear()
    stages.run_figures(pipe, stage, "smoke", out, {"K": res, "speedmap": smap_file.parent})
    assert len(calls) == 1 and "K_speedmap" not in json.loads((out / "figures" / "K" / results.KCURVE_FILE).read_text())


def test_a_dc_table_records_its_last_strategy_and_names_its_files_when_asked_for_one_policy(tmp_path):
    from experiments.configs import config
    from experiments.runs import policies
    cfg = config.load("dc_table")
    assert [cfg.search_label(i) for i, _ in recording.pick(cfg, None, None)] == ["C5_acc", "C5_dec"]
    k = _k_result(tmp_path)
    res = tmp_path / "tab"
    res.mkdir()
    tab = config.validate({**cfg.model_dump(), "init": {"K": str(k / "best_K.json")}}, "test")
    (res / "config.resolved.json").write_text(tab.model_dump_json())
    (res / "best_dc_C1_acc.json").write_text("{}")
    with pytest.raises(ValueError, match=r"10 dc searches .*best_dc_C1_acc.json.*--dc FILE"):
        policies.load_policy(res)
    assert policies.load_policy(res, use_dc=False).kind == "dc"  # K alone (Fig. 4's curve) is fine


def test_speedmap_calibrates_on_the_results_own_course_when_asked(tmp_path, monkeypatch):
    from experiments.runs import policies
    res = _k_result(tmp_path)
    seen = []

    def fake_evaluator(result, targets, *, terrain, seeds, **kw):
        seen.append((terrain, tuple(seeds)))
        return (lambda v_cmd: np.asarray(v_cmd, np.float64)), None  # runs exactly what it is told

    monkeypatch.setattr(policies, "env_speed_evaluator", fake_evaluator)
    assert cli.main(["speedmap", str(res), "--targets", "2.4:3.0:0.3"]) == 0
    assert cli.main(["speedmap", str(res), "--targets", "2.4:3.0:0.3", "--terrain", "result"]) == 0
    assert seen == [("flat", (0,)), ("flat", (0,))]  # _k_result's config runs on flat ground
    cfg = json.loads((res / "config.resolved.json").read_text())
    cfg["terrain"] = {"kind": "rough", "seeds": [7, 8], "rough_start": 10.0, "amp": 0.02}  # every key: read strictly
    (res / "config.resolved.json").write_text(json.dumps(cfg))
    assert cli.main(["speedmap", str(res), "--targets", "2.4:3.0:0.3", "--terrain", "result"]) == 0
    assert seen[-1] == ("rough", (7,))
    assert json.loads((res / "speedmap.json").read_text())["meta"]["terrain"] == "rough"
