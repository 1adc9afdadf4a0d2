"""Robustness, the push configs of Table I's "ext push" column and the acceleration read-out
(experiments/robustness/trials.py, the [push] config section). Stand-in rollouts, plus one tiny real-env run."""
from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.configs import config
from experiments.robustness import trials
from experiments.robustness.report import speed_change_rows
from experiments.runs import runner
from experiments.configs.config import ConfigError

ROOT = Path(__file__).resolve().parent.parent
from optim import costs


# ---------------------------------------------------------------- push configs
def test_push_configs_validate_and_their_push_reaches_the_scenario():
    from envs import scenario
    for name, f in (("push_acc", 80.0), ("push_dec", -80.0)):
        cfg = config.load(name)
        assert cfg.search == "K" and cfg.generations == 0 and cfg.init.K.endswith("results/paper/K/best_K.json")
        specs, = cfg.scenario_specs()  # the K search's three courses, each with the same push
        assert [s.label for s in specs] == [f"{name[5:]}_seed{k}" for k in range(3)]
        for spec in specs:
            assert (spec.push_f, spec.push_start, spec.push_end) == ((f, 0.0), (12.0, 0.0), (13.5, 0.0))
        sc = specs[0].make()
        np.testing.assert_allclose(np.asarray(sc.push_f), [f, 0.0])
        np.testing.assert_allclose(np.asarray(sc.push_end), [13.5, 0.0])
        force = lambda t: float(scenario.push_force(sc, jnp.asarray(t)))
        assert (force(11.9), force(12.0), force(13.4), force(13.5), force(20.0)) == (0.0, f, f, 0.0, 0.0)
    (spec,), = config.load("K_search").scenario_specs()[0][:1],  # no [push]: no push window
    assert spec.push_f == () and float(jnp.sum(jnp.abs(spec.make().push_f))) == 0.0


@pytest.mark.parametrize("old,new,key,msg", [
    ("force = 80.0", "force = 5000.0", "push.0.force", "less than or equal to 1000"),
    ("duration = 1.5", "duration = 0.0", "push.0.duration", "greater than 0"),
    ("duration = 1.5", "duration = 11.0", "push.0.duration", "less than or equal to 10"),
    ("start = 12.0", "start = -1.0", "push.0.start", "greater than or equal to 0"),
    ("start = 12.0", "start = 29.0", "", "push.0: ends at start + duration = 30.5 s, after t_sim"),
    ("force = 80.0", "forse = 80.0", "push.0.forse", "allowed keys here: duration, force, start"),
])
def test_bad_push_values_name_the_file_and_the_key(tmp_path, old, new, key, msg):
    text = (config.CONFIG_DIR / "push_acc.toml").read_text()
    p = tmp_path / "bad_push.toml"
    p.write_text(text.replace(old, new))
    with pytest.raises(ConfigError) as e:
        config.load(p)
    assert str(p) in str(e.value)
    probs = dict(e.value.problems)
    assert key in probs and msg in probs[key], probs


def test_push_list_is_per_segment_and_a_config_without_push_dumps_none():
    d = config.load("push_acc").model_dump(mode="json")
    d["push"] = [{"force": 50.0, "start": 5.0, "duration": 1.0}, {"force": -30.0, "start": 14.0, "duration": 2.0}]
    cfg = config.validate(d, "<test>")
    spec = cfg.scenario_specs()[0][0]
    assert (spec.push_f, spec.push_start, spec.push_end) == ((50.0, -30.0), (5.0, 14.0), (6.0, 16.0))
    d["push"] = d["push"] + [d["push"][0]]
    with pytest.raises(ConfigError, match="at most one push per target segment"):
        config.validate(d, "<test>")
    assert json.loads(config.load("smoke").model_dump_json())["push"] is None  # resolved configs of old runs match


# ---------------------------------------------------------------- conditions and summaries
def test_halving_dt_doubles_n_steps():
    flat, = trials.default_conditions(dt=5e-4, t_sim=10.0, names=["flat"])
    half = flat.halved()
    assert (flat.n_steps, half.n_steps, half.dt) == (20000, 40000, 2.5e-4)
    un, un3, fl, hd, hdr, nz = trials.default_conditions()
    assert (un.terrain, un.seeds, un.n_runs, un.rough_amp) == ("rough", tuple(range(1000, 1010)), 10, 0.02)
    assert (un3.seeds, un3.rough_amp) == (un.seeds, 0.03)  # the same courses, 1.5 x higher
    assert (hd.name, hd.terrain, hd.n_steps) == ("half_dt", "flat", 2 * fl.n_steps)
    assert (hdr.terrain, hdr.seeds, hdr.n_steps) == ("rough", un.seeds, 2 * un.n_steps)
    assert (nz.seeds, nz.dt, nz.sensor_noise, un.sensor_noise) == (un.seeds, un.dt, trials.NOISE, 0.0)
    with pytest.raises(ValueError, match="unknown conditions"):
        trials.default_conditions(names=["icy"])


def test_robustness_runs_on_the_fused_kernel_where_it_implements_the_plant_and_says_so():
    # the kernel runs the planar skeleton with one plant step per dt and no sensor noise: dt / 2 is its plant
    # too, the noisy courses are not (their draws are JAX's PRNG), nor MJX or substeps > 1
    conds = trials.default_conditions(backend="planar", step="fused")
    assert {c.name: c.step for c in conds} == {"unseen_rough": "fused", "unseen_rough_3cm": "fused", "flat": "fused",
                                                "half_dt": "fused", "half_dt_rough": "fused", "noisy_rough": "jax"}
    assert [c.as_dict()["step"] for c in conds][-1] == "jax" and conds[0].as_dict()["backend"] == "fused"
    assert {c.step for c in trials.default_conditions(backend="planar", step="fused", substeps=4)} == {"jax"}
    assert {c.backend for c in trials.default_conditions(backend="mjx", step="fused")} == {"mjx"}
    # the JAX step one flag away, also for a result found on the fused kernel
    assert {c.backend for c in trials.default_conditions(backend="fused", step="jax")} == {"planar"}
    assert {c.backend for c in trials.default_conditions(backend="planar")} == {"planar"}  # step None: as given
    # a result found on the kernel replays on it, but its noisy courses on the JAX step (the kernel refuses them)
    own = {c.name: c.backend for c in trials.default_conditions(backend="fused")}
    assert own["noisy_rough"] == "planar" and {b for n, b in own.items() if n != "noisy_rough"} == {"fused"}


def test_summary_counts_running_fractions_and_speed_errors():
    S, R, F = costs.STEADY, costs.SUCCESS, costs.FALL
    rows = trials.summarise([3.0, 3.9], branch=[[S, R, F, S], [F, F, F, F]],
                                v_avg=[[3.02, 2.90, 0.0, 3.04], [0.0, 0.0, 0.0, 0.0]], v_tol=0.05)
    a, b = rows
    assert (a["n_runs"], a["n_running"], a["frac_running"], a["n_on_speed"]) == (4, 3, 0.75, 2)
    assert a["err_mean"] == pytest.approx((0.02 - 0.10 + 0.04) / 3)
    assert a["err_abs_mean"] == pytest.approx(0.16 / 3) and a["err_abs_max"] == pytest.approx(0.10)
    assert a["branches"]["fall"] == 1 and a["branches"]["steady"] == 2 and a["branches"]["success"] == 1
    assert (b["frac_running"], b["err_mean"], b["err_abs_max"]) == (0.0, None, None)


from fakes import FakeMeasures  # noqa: E402


def stand_in_rollouts(seen: list):
    """Stand-in: v_avg = v_tgt + 0.01 (seed 0) / + 0.03 (others); run 0 falls at v_tgt > 3.5 on rough
    ground; at dt < 5e-4 everything runs 0.1 m/s slow."""

    def rollouts(cond, speeds):
        seen.append(cond)

        def run(w, dc):
            v = jnp.asarray(speeds, jnp.float32)[:, None]
            n = cond.n_runs
            off = jnp.where(jnp.arange(n)[None, :] == 0, 0.01, 0.03) - (0.1 if cond.dt < 5e-4 else 0.0)
            fell = (jnp.arange(n)[None, :] == 0) & (v > 3.5) & (cond.terrain == "rough")
            z = jnp.zeros((v.shape[0], n))
            return FakeMeasures(fallen=fell, x_fall=z + 20.0, t_ds=z, v_avg=(v + off)[..., None],
                                cost_of_transport=z + 3.0, d_steady=z + 0.1, t_reach=z[..., None],
                                n_steps=jnp.full(z.shape, 30, jnp.int32))
        return run

    return rollouts


def write_w_result(folder: Path, terrain: dict | None = None) -> Path:
    from neuromech import wparams
    folder.mkdir(parents=True)
    data = {"name": "w1", "search": "w", "v_tgt": [3.0], "t_sim": 1.0, "settle": 0.5, "generations": 0}
    if terrain:
        data["terrain"] = terrain
    (folder / "config.resolved.json").write_text(config.validate(data, "<t>").model_dump_json())
    wparams.save(folder / "best_w.json", wparams.defaults())
    return folder


def test_a_w_result_of_several_speeds_runs_each_speed_on_its_own_w(tmp_path):
    from experiments.runs import policies
    from experiments.store import results
    from neuromech import wparams
    folder = tmp_path / "w2"
    folder.mkdir()
    data = {"name": "w2", "search": "w", "v_tgt": [2.7, 3.3], "t_sim": 1.0, "settle": 0.5, "generations": 0}
    cfg = config.validate(data, "<t>")
    (folder / "config.resolved.json").write_text(cfg.model_dump_json())
    w0 = np.asarray(wparams.defaults(), np.float32)
    for i, f in enumerate((0.97, 1.03)):
        wparams.save(folder / results.w_file(cfg, i), np.clip(w0 * f, wparams.lower(), wparams.upper()))
    fp = policies.load_policy(folder)
    assert fp.kind == "w" and fp.v_speeds == (2.7, 3.3)
    got = np.asarray(jax.vmap(fp.policy.w)(jnp.asarray([2.7, 3.3], jnp.float32)))
    for i in range(2):
        np.testing.assert_array_equal(got[i], np.asarray(results.load_w(folder / results.w_file(cfg, i)), np.float32))
    assert not np.array_equal(got[0], got[1])


def test_robustness_of_a_stand_in_gives_fractions_and_errors_and_writes_json_and_markdown(tmp_path):
    res = write_w_result(tmp_path / "w1")
    seen = []
    report, files = trials.run_result(res, speeds=[3.0, 3.9], seeds=[1000, 1001, 1002],
                                          rollouts=stand_in_rollouts(seen))
    assert [c.name for c in seen] == ["unseen_rough", "unseen_rough_3cm", "flat", "half_dt", "half_dt_rough",
                                      "noisy_rough"]
    assert seen[3].dt == seen[4].dt == 2.5e-4
    assert all(c.backend == "mjx" for c in seen)  # the result's own physics backend
    rough, _, flat, half, _, _ = report["conditions"]
    r30, r39 = rough["per_speed"]
    assert (r30["n_running"], r39["n_running"], r39["n_runs"]) == (3, 2, 3)  # run 0 falls at 3.9
    assert r30["err_mean"] == pytest.approx((0.01 + 0.03 + 0.03) / 3, abs=1e-6)
    assert r39["err_abs_max"] == pytest.approx(0.03, abs=1e-6)
    assert rough["frac_running"] == pytest.approx(5 / 6)
    assert flat["per_speed"][0]["err_mean"] == pytest.approx(0.01, abs=1e-6) and flat["frac_on_speed"] == 1.0
    assert half["n_steps"] == 2 * flat["n_steps"] and half["frac_on_speed"] == 0.0  # 0.09 m/s slow
    assert half["frac_running"] == 1.0
    assert files == [res / "robustness.json", res / "robustness.md"]
    assert json.loads((res / "robustness.json").read_text())["conditions"][0]["per_speed"][1]["n_running"] == 2
    md = (res / "robustness.md").read_text()
    assert "## unseen_rough" in md and "| 3.90 | 2/3 (67%) |" in md
    # the seeds a search used are refused
    used = write_w_result(tmp_path / "w2", terrain={"kind": "rough", "seeds": [1001]})
    with pytest.raises(ValueError, match=r"seeds \[1001\] were used by the search"):
        trials.run_result(used, seeds=[1000, 1001], rollouts=stand_in_rollouts([]))


def test_table_i_acceleration_is_dv_over_time_to_reach_and_cli_prints_it(tmp_path, capsys):
    from experiments import cli
    res = tmp_path / "push_acc"
    res.mkdir()
    (res / "config.resolved.json").write_text(config.load("push_acc").model_dump_json())
    one = {"t_reach": [0.0, 13.5], "v_avg": [2.41, 3.88], "fallen": False}
    (res / "best_measures.json").write_text(json.dumps({"searches": [{"best_J": -998.5, "branch": "success",
        "scenarios": {f"acc_seed{k}": one for k in range(3)}}]}))
    rows = speed_change_rows(res)
    assert [r["scenario"] for r in rows] == ["acc_seed0", "acc_seed1", "acc_seed2"]  # one row per course
    row = rows[0]
    assert row["dt_reach"] == pytest.approx(1.5) and row["a_tgt"] == pytest.approx(1.0)
    assert row["a_meas"] == pytest.approx((3.88 - 2.41) / 1.5) and row["push"][0]["force"] == 80.0
    assert cli.main(["accel", str(res)]) == 0
    out = capsys.readouterr().out
    assert "| push_acc | acc_seed0 | 2.4 → 3.9 | +80 N 12–13.5 s | 1.50 | +1.00 |" in out
    assert row["v_wrong"] is None and "| – | success |" in out  # made before v_wrong was measured
    m = json.loads((res / "best_measures.json").read_text())
    m["searches"][0]["scenarios"]["acc_seed0"]["v_wrong"] = [0.0, 0.123]
    (res / "best_measures.json").write_text(json.dumps(m))
    assert speed_change_rows(res)[0]["v_wrong"] == pytest.approx(0.123)
    assert cli.main(["accel", str(res)]) == 0 and "| 0.123 | success |" in capsys.readouterr().out


# ---------------------------------------------------------------- the real environment, once, tiny
def test_real_env_robustness_of_a_w_result_runs_end_to_end(tmp_path):
    res = write_w_result(tmp_path / "w_real")
    cond = trials.Condition("flat", "flat ground", 5e-4, 0.02, 0.01, "flat", (0,))
    report, _ = trials.run_result(res, conditions=[cond], log=None)
    (c,) = report["conditions"]
    (r,) = c["per_speed"]
    assert (c["n_steps"], r["v_tgt"], r["n_runs"]) == (40, 3.0, 1)
    assert r["n_running"] == 0 and r["branches"]["non_steady"] == 1  # 20 ms: no steps yet, upright


@pytest.mark.parametrize("argv, flag, says", [
    (["robustness", "R", "--speeds", "2.4:3.9:0"], "--speeds", "step > 0"),
    (["robustness", "R", "--speeds", "3.9:2.4:0.1"], "--speeds", "start <= stop"),
    (["robustness", "R", "--speeds", "2.4:3.9"], "--speeds", "start:stop:step"),
    (["robustness", "R", "--speeds", "0,3"], "--speeds", "(0, 10) m/s"),
    (["robustness", "R", "--seeds", "5-3"], "--seeds", "first <= last"),
    (["robustness", "R", "--t-sim", "0"], "--t-sim", "must be > 0"),
    (["speedmap", "R", "--targets", "2.4:3.9:0"], "--targets", "step > 0"),
    (["speedmap", "R", "--max-evals", "0"], "--max-evals", "must be > 0"),
    (["speedmap", "R", "--hold-speeds", "a,b"], "--hold-speeds", "give speeds as"),
])
def test_a_bad_range_argument_is_a_usage_error_naming_the_flag(argv, flag, says, capsys):
    from experiments import cli
    with pytest.raises(SystemExit) as e:
        cli.parser().parse_args(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and f"argument {flag}" in err and says in err


def test_range_arguments_parse_inclusive_ranges_and_lists():
    from experiments import cli
    a = cli.parser().parse_args(["robustness", "R", "--speeds", "2.4:3.0:0.3", "--seeds", "1000-1002"])
    assert a.speeds == [2.4, 2.7, 3.0] and a.seeds == [1000, 1001, 1002]
    b = cli.parser().parse_args(["speedmap", "R"])
    assert b.targets[0] == 2.4 and b.targets[-1] == 3.9 and len(b.targets) == 16 and b.hold_speeds is None


def test_a_bad_refinement_is_refused_before_the_calibration_runs(monkeypatch, capsys):
    from experiments import cli
    from experiments.runs import policies
    with pytest.raises(SystemExit):
        cli.parser().parse_args(["speedmap", "R", "--refine-population", "3"])
    assert "argument --refine-population: must be >= 4" in capsys.readouterr().err

    def no_calibration(*a, **k):
        raise AssertionError("the calibration ran before the refinement's config was checked")
    monkeypatch.setattr(policies, "env_speed_evaluator", no_calibration)
    args = cli.parser().parse_args(["speedmap", str(ROOT / "results" / "paper" / "K"), "--refine-generations", "2",
                                    "--hold-speeds", "3.0,3.0"])
    with pytest.raises(config.ConfigError, match="distinct"):
        args.func(args)


# ---------------------------------------------------------------- speed changes on their own schedules
def change_stand_in(seen: list):
    """Stand-in `Evaluate`: v_avg = v_tgt exactly on flat ground, member 0 of each rough schedule 0.06 m/s
    fast (running, not within v_tol); the new target reached 1.5 s after the switch (3 s at dt / 2);
    under sensor noise every even column falls."""
    def evaluate(ec, w, dc, scen, s0, n_steps):
        P, C = w.shape[0], scen.v_tgt.shape[0]
        seen.append((C, n_steps))
        c = jnp.arange(C)
        E = C // 2  # one K search, two schedules
        rough = jnp.any(scen.terrain != 0.0, axis=-1)
        off = jnp.where(rough & (c % E == 0), 0.06, 0.0)[:, None]
        late = jnp.where(n_steps > 60000, 3.0, 1.5)
        fell = (scen.sensor_noise > 0) & (c % 2 == 0)
        z = jnp.zeros((P, C))
        bc = lambda x: jnp.broadcast_to(x, (P,) + x.shape)
        return FakeMeasures(fallen=bc(fell), x_fall=z + 20.0, t_ds=z, v_avg=bc(scen.v_tgt + off),
                            cost_of_transport=z + 3.0, d_steady=z + 0.1,
                            t_reach=bc(scen.seg_start + jnp.where(jnp.arange(2) == 1, late, 0.0)),
                            n_steps=jnp.full((P, C), 30, jnp.int32))
    return evaluate


def test_a_speed_change_result_is_rerun_on_its_schedules_over_unseen_courses(tmp_path):
    from experiments.robustness import change as rc
    res = tmp_path / "K1"
    res.mkdir()
    for f in ("config.resolved.json", "best_K.json"):
        (res / f).write_text((ROOT / "results" / "paper" / "K" / f).read_text())
    cfg = config.validate(json.loads((res / "config.resolved.json").read_text()), "<t>")
    assert cfg.search == "K" and [s.label for s in cfg.schedule] == ["acc", "dec"]
    # the condition's courses replace the search's: unseen seeds, their height bound, dt
    un, un3, fl, hd, hdr, nz = trials.default_conditions(cfg.dt, cfg.t_sim, cfg.settle, seeds=[1000, 1001, 1002])
    specs, = rc.condition_config(cfg, un3).scenario_specs()
    assert [s.label for s in specs] == [f"{lab}_m{e}" for lab in ("acc", "dec") for e in range(3)]
    assert [s.rough_seed for s in specs] == [1000, 1001, 1002] * 2 and {s.rough_amp for s in specs} == {0.03}
    assert [s.v_tgt for s in specs[::3]] == [(2.4, 3.9), (3.9, 2.4)]
    flat, = rc.condition_config(cfg, fl).scenario_specs()
    assert [(s.label, s.rough_seed) for s in flat] == [("acc_m0", None), ("dec_m0", None)]
    assert rc.condition_config(cfg, hd).n_steps == 2 * cfg.n_steps
    (phase, half_phase), = [trials.default_conditions(cfg.dt, cfg.t_sim, cfg.settle, seeds=[1000, 1001, 1002],
                                                          names=["switch_phase", "half_dt_switch_phase"])]
    moved, = rc.condition_config(cfg, phase).scenario_specs()
    shifts = [s.seg_start[1] - 12.0 for s in moved]
    assert {s.rough_seed for s in moved} == {None} and len(set(shifts)) == 3  # flat, 3 different switch phases
    assert all(0 < abs(d) <= trials.SWITCH_JITTER for d in shifts) and shifts[:3] == shifts[3:]
    assert half_phase.dt == cfg.dt / 2 and half_phase.n_runs == 3
    seen = []
    report, files = rc.run_change(res, seeds=[1000, 1001, 1002], out=tmp_path / "out", evaluate=change_stand_in(seen))
    assert [c for c, _ in seen] == [6, 6, 2, 2, 6, 6, 6, 6]  # 2 schedules x 3 courses, or x 1 on flat ground
    by = {c["name"]: c for c in report["conditions"]}
    acc, dec = by["flat"]["per_schedule"]
    assert (acc["schedule"], acc["n_runs"], acc["n_success"], dec["n_success"]) == ("acc", 1, 1, 1)
    assert acc["a_mean"] == pytest.approx(1.5 / 1.5) and dec["a_mean"] == pytest.approx(-1.5 / 1.5)
    assert by["half_dt"]["per_schedule"][0]["a_mean"] == pytest.approx(0.5)  # reached 3 s after the switch
    acc, dec = by["unseen_rough"]["per_schedule"]
    assert (acc["n_runs"], acc["n_running"], acc["n_success"]) == (3, 3, 2)  # member 0: 0.06 m/s off
    assert by["unseen_rough"]["frac_on_speed"] == pytest.approx(4 / 6) and by["unseen_rough"]["frac_running"] == 1.0
    assert by["noisy_rough"]["frac_running"] == pytest.approx(3 / 6)  # columns 0, 2, 4 fall
    assert by["noisy_rough"]["per_schedule"][0]["branches"]["fall"] == 2
    assert by["switch_phase"]["frac_on_speed"] == 1.0 and by["half_dt_switch_phase"]["per_schedule"][1]["n_runs"] == 3
    assert files == [tmp_path / "out" / "robustness_change.json", tmp_path / "out" / "robustness_change.md"]
    md = files[1].read_text()
    assert "## flat" in md and "| 0 | acc | 1/1 | 1/1 | +1.00 (+1.00 … +1.00) | 0.00, 0.00 |" in md
    assert acc["dv_abs_mean"] == pytest.approx([0.02, 0.02])  # unseen_rough: member 0 of 3 is 0.06 off
    with pytest.raises(ValueError, match=r"seeds \[2\] were used by the search"):
        rc.run_change(res, seeds=[2, 1000], out=tmp_path / "out", evaluate=change_stand_in([]))


def test_summary_of_a_speed_change_groups_members_and_keeps_accelerations_of_successes_only():
    from experiments.robustness import change as rc
    S, R, F = costs.STEADY, costs.SUCCESS, costs.FALL
    labels = ["C3_dec_m0", "C3_dec_m1", "C3_dec_m2"]
    rows = rc.summarise_change(labels, v_tgt=[[3.9, 2.4]] * 3, seg_start=[[0.0, 12.0]] * 3, branch=[R, S, F],
                               v_avg=[[3.9, 2.4], [3.9, 2.6], [3.9, 0.0]], t_reach=[[0.0, 15.0], [0.0, 14.0], [0.0, 20.0]])
    (r,) = rows
    assert (r["schedule"], r["n_runs"], r["n_running"], r["n_success"]) == ("C3_dec", 3, 2, 1)
    assert r["a_mean"] == r["a_min"] == r["a_max"] == pytest.approx(-1.5 / 3.0)
    assert r["branches"] == {"success": 1, "steady": 1, "double_stance": 0, "non_steady": 0, "fall": 1}
    assert r["dv_abs_mean"] == pytest.approx([0.0, 0.1])  # the two running runs' window errors
