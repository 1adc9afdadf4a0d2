"""The paper as one pipeline (experiments/paper/): the stage file, the budgets, resuming, the generated
REPRODUCTION table, and `neuromech reproduce --budget smoke` end to end."""
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from experiments.configs import config
from experiments.paper import budget, report, reproduce, spec, stages

ROOT = Path(__file__).resolve().parent.parent
ORDER = ["staging", "runner_3ms", "w_sweep", "K", "speedmap", "table1", "table1_constrained", "fig6", "push_acc",
         "push_dec", "figures", "robustness"]


def test_the_pipeline_runs_the_papers_stages_in_order_each_reading_only_earlier_ones():
    pipe = spec.load()
    assert list(pipe.names()) == ORDER
    seen = set()
    for st in pipe.stages:
        assert set(st.upstream()) <= seen, st.name
        seen.add(st.name)
    assert pipe.stage("K").inputs == {"w_sweep": "w_sweep"}  # least squares over the sweep (§III-B)
    assert pipe.stage("fig6").inputs == {"K": "K/best_K.json", "dc": "table1/best_dc_C5_acc.json"}


def test_the_paper_budget_is_the_papers_population_and_generations():
    pipe = spec.load()
    for st in pipe.stages:
        if st.kind != "run":
            continue
        cfg = config.validate(tomllib.loads(stages.stage_config_text(pipe, st, "paper", {})), st.name)
        if cfg.generations == 0:  # evaluations (Fig. 6, pushes)
            continue
        assert (cfg.population, cfg.generations) == ((8, 400) if cfg.search == "dc" else (64, 400)), st.name
    assert pipe.budget("paper")["early_stop"] is True


def test_the_cpu_budget_searches_on_the_fused_kernel_where_the_plant_allows_and_the_jax_step_is_one_key_away():
    pipe = spec.load()
    assert pipe.budget("cpu")["step"] == "fused" and "step" not in pipe.budget("paper")
    for st in pipe.stages:
        if st.kind != "run":
            continue
        own = config.load(st.config).model_dump(mode="json")
        cfg = config.validate(tomllib.loads(stages.stage_config_text(pipe, st, "cpu", {})), st.name)
        allowed = config.fused_refusal(own) is None
        assert cfg.backend == ("fused" if allowed else own["backend"]), st.name
        # the same plant otherwise: only the implementation of the step moved
        assert (cfg.dt, cfg.substeps, cfg.muscle_substeps) == (own["dt"], own["substeps"], own["muscle_substeps"])
        paper = config.validate(tomllib.loads(stages.stage_config_text(pipe, st, "paper", {})), st.name)
        assert paper.backend == own["backend"], st.name
    # the cpu budget's K starts from the constructed K (the least-squares fit falls at pop 16), the paper's from the fit
    inputs = {"w_sweep": ROOT / "results" / "paper" / "w_sweep"}
    k_cpu, k_paper = (config.validate(tomllib.loads(stages.stage_config_text(pipe, pipe.stage("K"), b, inputs)), "K")
                      for b in ("cpu", "paper"))
    assert k_cpu.init.K.endswith("experiments/seeds/K_mix.json") and k_cpu.init.w_sweep is None
    assert (k_cpu.sigma0, k_paper.sigma0) == (0.005, config.load("K_search").sigma0)  # a smaller step from inside success
    assert k_paper.init.w_sweep == stages.rel(inputs["w_sweep"]) and k_paper.init.K is None
    k = config.load("K_search").model_dump(mode="json")
    assert config.on_step(k, "fused")["backend"] == "fused" and config.on_step(config.on_step(k, "fused"), "jax") == k
    assert config.fused_refusal({**k, "substeps": 4}) and config.fused_refusal({**k, "backend": "mjx"})
    assert config.fused_refusal({**k, "robust": {"sensor_noise": 0.01}}) == "sensor noise (its draws are JAX's PRNG)"
    assert config.on_step({**k, "backend": "mjx"}, "fused")["backend"] == "mjx"
    assert config.on_step({**k, "swing_leg_angle": "joint"}, "fused")["backend"] == "planar"
    bad = tomllib.loads(spec.PIPELINE_FILE.read_text())
    bad["budget"]["cpu"]["step"] = "warp"
    with pytest.raises(spec.PipelineError, match="budget.cpu.step"):
        spec.parse(bad, "test")


def test_the_paper_budget_moves_onto_the_fused_kernel_by_one_flag_and_nothing_else_changes():
    pipe = spec.load()
    fused = pipe.on_step("paper", "fused")
    assert fused.budget("paper")["step"] == "fused" and "step" not in pipe.budget("paper")  # a copy
    for st in pipe.stages:
        if st.kind != "run":
            continue
        a, b = (config.validate(tomllib.loads(stages.stage_config_text(p, st, "paper", {})), st.name).model_dump()
                for p in (pipe, fused))
        assert b["backend"] == ("fused" if config.fused_refusal(a) is None else a["backend"]), st.name
        assert {k: v for k, v in a.items() if k != "backend"} == {k: v for k, v in b.items() if k != "backend"}
    with pytest.raises(spec.PipelineError, match="--step warp: allowed: "):
        pipe.on_step("paper", "warp")


def test_the_smoke_budget_gives_every_run_stage_a_short_valid_config_reading_the_stage_before(tmp_path):
    pipe = spec.load()
    for st in pipe.stages:
        if st.kind != "run":
            continue
        inputs = {k: tmp_path / p for k, p in st.inputs.items()}
        cfg = config.validate(tomllib.loads(stages.stage_config_text(pipe, st, "smoke", inputs)), st.name)
        assert cfg.t_sim == 3.0 and cfg.terrain.seeds == (0,) and cfg.n_search <= 2, st.name
        for k, p in st.inputs.items():
            assert getattr(cfg.init, k) == str(tmp_path / p)
        for s in cfg.schedule:  # the schedule keeps its shape, shrunk in time
            assert all(0 < t < cfg.t_sim for t in s.t_switch)


def test_shrinking_time_scales_settle_switches_and_pushes_by_one_factor():
    cfg = config.load("push_acc").model_dump(mode="json")
    out = budget.shrink_time(cfg, 3.0)
    assert out["t_sim"] == 3.0 and out["schedule"][0]["t_switch"] == [1.2]
    assert (out["push"][0]["start"], out["push"][0]["duration"]) == (1.2, 0.15)
    assert "t_switch" not in budget.to_toml({"a": None, "b": [1.5, float("inf")]})
    assert tomllib.loads(budget.to_toml({"b": [1.5, float("inf")], "t": {"x": "y"}})) == {"b": [1.5, float("inf")], "t": {"x": "y"}}


def test_a_stage_reading_a_later_stage_is_refused_naming_the_key():
    data = tomllib.loads(spec.PIPELINE_FILE.read_text())
    data["stage"][1]["inputs"] = {"w": "K/best_K.json"}
    with pytest.raises(spec.PipelineError, match=r"stage\.1\.inputs\.w: a path under a stage before this one"):
        spec.parse(data, "p.toml")
    with pytest.raises(spec.PipelineError, match="--budget fast: allowed: smoke, cpu, paper"):
        spec.parse(tomllib.loads(spec.PIPELINE_FILE.read_text()), "p.toml").budget("fast")


def test_early_stop_needs_a_gain_over_the_patience_window():
    flat = [{"search": 0, "generation": g, "best_so_far": 5.0} for g in range(60)]
    assert not stages.improved(flat, patience=50, min_delta=0.01)
    moving = flat[:-1] + [{"search": 0, "generation": 59, "best_so_far": 4.0}]
    assert stages.improved(moving, patience=50, min_delta=0.01)
    assert stages.improved(flat[:30], patience=50, min_delta=0.01)  # too early to judge


def test_reproduce_refuses_a_stage_folder_that_exists_and_skips_a_finished_one_on_resume(tmp_path):
    (tmp_path / "staging").mkdir()
    (tmp_path / "staging" / "x").write_text("")
    with pytest.raises(spec.PipelineError, match="exists; pass --resume"):
        reproduce.reproduce(reproduce.ReproduceArgs(stage="staging", budget="smoke", out=str(tmp_path)), log=print)
    (tmp_path / "staging" / stages.STAGE_FILE).write_text(json.dumps({"status": "done", "budget": "smoke"}))
    said = []
    assert reproduce.reproduce(reproduce.ReproduceArgs(stage="staging", budget="smoke", out=str(tmp_path),
                                                       resume=True), log=said.append) == 0
    assert "skipped" in said[0]
    with pytest.raises(spec.PipelineError, match="input w = .* does not exist; run stage staging first"):
        stages.resolve_inputs(spec.load().stage("runner_3ms"), tmp_path / "empty")


def test_resume_refuses_a_finished_stage_whose_upstream_changed_since_it_read_it(tmp_path):
    """A stage's stage.json holds the sha256 of what it read: after its upstream ran again, --resume does not
    skip it as done (its folder is of the upstream's earlier state) but names the input that changed."""
    (tmp_path / "staging").mkdir()
    (tmp_path / "staging" / "best_w.json").write_text("{}")
    (tmp_path / "runner_3ms").mkdir()
    sha = stages.sha256(tmp_path / "staging" / "best_w.json")
    rec = {"status": "done", "budget": "smoke", "inputs": {"w": {"path": "staging/best_w.json", "sha256": sha}}}
    (tmp_path / "runner_3ms" / stages.STAGE_FILE).write_text(json.dumps(rec))
    args = reproduce.ReproduceArgs(stage="runner_3ms", budget="smoke", out=str(tmp_path), resume=True)
    said = []
    assert reproduce.reproduce(args, log=said.append) == 0 and said[0].endswith("skipped")
    (tmp_path / "staging" / "best_w.json").write_text('{"w": 1}')  # the staging stage ran again
    assert stages.changed_inputs(tmp_path, rec) == ["w"]
    with pytest.raises(spec.PipelineError, match=r"runner_3ms: .* input\(s\) w changed since .* remove"):
        reproduce.reproduce(args, log=said.append)


def test_the_committed_reproduction_table_is_what_the_results_give():
    """docs/REPRODUCTION.md is generated (`neuromech reproduce --report`): a change to a result or to the
    generator that is not regenerated fails here."""
    want = report.render(ROOT / "results" / "paper", spec.load())
    assert (ROOT / "docs" / "REPRODUCTION.md").read_text() == want
    assert "| Table I, C5 Δθ_tgt, acc |" in want and "| §III-A, Fig. 4a: the speed range by w |" in want


def test_the_report_of_a_chain_under_way_shows_its_finished_and_unfinished_stages(tmp_path):
    import shutil
    out = tmp_path / "paper"
    shutil.copytree(ROOT / "results" / "paper" / "staging", out / "staging")
    (out / "runner_3ms").mkdir()
    for f in ("config.resolved.json", "history.csv", "best_w.json", "best_measures.json"):
        shutil.copy(ROOT / "results" / "paper" / "runner_3ms" / f, out / "runner_3ms" / f)
    text = report.render(out, spec.load())
    assert "| runner_3ms | `results/paper/runner_3ms/` | `staging/best_w.json` | not finished (resumable) |" in text
    assert "not finished: pop 64" in text and "moved in" not in text.split("## Stages")[1].split("\n## ")[0]
    assert "| w_sweep | – |" in text  # not run yet


def test_a_moved_in_stage_folder_and_only_one_has_a_legacy_entry():
    """experiments/paper/legacy.toml says where a folder came from while the pipeline has not run it: every
    committed stage folder without a stage.json has an entry, and a folder the pipeline made has none."""
    legacy = tomllib.loads(report.LEGACY.read_text())
    for st in spec.load().stages:
        folder = ROOT / "results" / "paper" / st.name
        if folder.is_dir():
            assert (st.name in legacy) != (folder / stages.STAGE_FILE).is_file(), st.name
    assert set(legacy) <= set(spec.load().names())


@pytest.mark.slow
def test_reproduce_smoke_runs_every_stage_end_to_end_from_the_stage_before(tmp_path):
    """`neuromech reproduce --budget smoke`: the whole chain, each stage from the folders of the stages before
    it, on tiny budgets (a test of the chain, not a result: no number of it is asserted), on the fused kernel
    (compiled once, shared with tests/test_fused.py through .numba_cache); where its time goes:
    benchmarks/data/smoke_chain_2026-12-22.json."""
    out = tmp_path / "paper"
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(ROOT / ".jax_cache"))
    r = subprocess.run([sys.executable, "-m", "experiments.cli", "reproduce", "--budget", "smoke", "--out", str(out)],
                       cwd=ROOT, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    _check_smoke_chain(out)


def _check_smoke_chain(out: Path) -> None:
    """What the chain guarantees of the folders a `reproduce --budget smoke --out OUT` left."""
    pipe = spec.load()
    bud = pipe.budget("smoke")
    for st in pipe.stages:
        d = json.loads((out / st.name / stages.STAGE_FILE).read_text())
        assert d["status"] == "done" and d["budget"] == "smoke", st.name
        assert {k: v["path"] for k, v in d["inputs"].items()} == dict(st.inputs), st.name
        # what it read is what its upstream stage left: no later stage wrote into a folder it read
        for k, v in d["inputs"].items():
            assert v["sha256"] == stages.sha256(out / v["path"]), (st.name, k)
        if st.kind == "run":
            cfg = json.loads((out / st.name / "config.resolved.json").read_text())
            assert cfg["backend"] == "fused", st.name  # the budget's step: the kernel runs every stage's plant
            assert (out / st.name / "provenance.json").is_file(), st.name
        if st.kind == "run" and st.inputs:  # the run copied its [init] from the stage before
            pins = json.loads((out / st.name / "init" / "pinned.json").read_text())
            for k, p in st.inputs.items():
                src = pins[k]["source"]
                srcs = [src] if isinstance(src, str) else src
                assert (out / p).resolve() in [(ROOT / s).resolve() for s in srcs], st.name
        if st.kind != "run":  # a tool stage records the plant it simulated on (each upstream's)
            names = bud["figures"] if st.kind == "figures" else [k for k in st.inputs if k != "speedmap"]
            subs = [out / st.name] if st.kind == "speedmap" else [out / st.name / k for k in names]
            assert all((s / "provenance.json").is_file() for s in subs), st.name
    # the figures stage made the budget's figures of every result it reads, the K curve in its own folder
    made = json.loads((out / "figures" / stages.STAGE_FILE).read_text())["figures"]
    assert made == {k: [f"fig{n}" for n in v] for k, v in bud["figures"].items()}
    kc = json.loads((out / "figures" / "K" / "kcurve.json").read_text())  # in the figures folder, not in K's
    assert not (out / "K" / "kcurve.json").exists() and kc["backend"] == "fused" and kc["t_sim"] == bud["t_sim"]
    assert ("K_speedmap" in kc) == (out / "speedmap" / "speedmap.json").is_file()  # K o f where f converged
    # the robustness stage ran every result it reads on the unseen course
    rob = json.loads((out / "robustness" / stages.STAGE_FILE).read_text())["robustness"]
    assert set(rob) == set(pipe.stage("robustness").inputs) - {"speedmap"} and all(n >= 1 for n in rob.values())
    for name in rob:
        assert list((out / "robustness" / name).glob("robustness*.json")), name
    # a second call with --resume finds every stage done and runs nothing
    said = []
    assert reproduce.reproduce(reproduce.ReproduceArgs(budget="smoke", out=str(out), resume=True), log=said.append) == 0
    assert len(said) == len(pipe.stages) and all(m.endswith("skipped") for m in said)
    text = report.render(out, pipe)
    assert text.count("**smoke**") >= 9
    assert "| Fig. 3: gait at three speeds" in text  # from the figures stage's fig3_measures.md of the sweep
    table = text.split("## Stages")[1].split("\n## ")[0]
    listed = [ln for ln in table.splitlines() if ln.startswith("| ") and "`results/paper/" in ln]
    assert [ln.split(" | ")[0][2:] for ln in listed] == list(pipe.names())
    assert all(ln.endswith("| smoke |") for ln in listed)


def test_a_cut_robustness_stage_resumes_with_the_results_it_has_not_finished(tmp_path, monkeypatch):
    pipe, out = spec.load(), tmp_path / "paper"
    st = pipe.stage("robustness")
    for name in ("staging", "runner_3ms"):
        (out / name).mkdir(parents=True)
        (out / name / "config.resolved.json").write_text(json.dumps({"search": "w"}))
    inputs = {n: out / n for n in ("staging", "runner_3ms")}
    calls = []
    monkeypatch.setattr(stages, "_cli", lambda argv: calls.append(argv[1]) or 0)
    monkeypatch.setattr(stages, "_provenance", lambda *a: None)
    stages.run_robustness(pipe, st, "cpu", out, inputs)
    assert calls == [str(inputs["staging"])] * 2 + [str(inputs["runner_3ms"])] * 2  # each, then under the ISAs
    calls.clear()
    (out / "runner_3ms" / "best_w.json").write_text("{}")  # runner_3ms ran again since
    ran = stages.run_robustness(pipe, st, "cpu", out, inputs, resume=True)
    assert calls == [str(inputs["runner_3ms"])] * 2 and ran["robustness"] == {"staging": 1, "runner_3ms": 1}
    calls.clear()
    stages.run_robustness(pipe, st, "cpu", out, inputs)  # without resume, everything again
    assert len(calls) == 4


def test_a_speed_counts_only_where_it_holds_on_the_unseen_courses_and_under_every_isa(tmp_path):
    from experiments.robustness import isa
    from experiments.paper import rows
    per = lambda ons: [{"v_tgt": v, "n_runs": 10, "n_on_speed": n} for v, n in zip((2.4, 3.0, 3.6), ons)]
    cond = lambda ons: {"name": "unseen_rough", "label": "u", "n_runs": 10, "frac_running": 1.0,
                        "frac_on_speed": sum(ons) / 30, "per_speed": per(ons)}
    (tmp_path / "robustness.json").write_text(json.dumps({"conditions": [cond((10, 9, 3))]}))
    assert rows.counted(tmp_path, False, 0.8, ["AVX"]).startswith("2 of 3 speeds") and "ISAs not run" in \
        rows.counted(tmp_path, False, 0.8, ["AVX"])
    reports = {"SSE4_2": {"conditions": [cond((10, 9, 3))]}, "AVX": {"conditions": [cond((10, 7, 9))]}}
    (tmp_path / "robustness_isa.json").write_text(json.dumps({"rows": isa.isa_rows(reports)}))
    # 3.0 m/s is 7 of 10 under AVX and 3.6 m/s 3 of 10 in the main run: only 2.4 m/s counts
    assert rows.counted(tmp_path, False, 0.8, ["SSE4_2", "AVX"]).startswith("1 of 3 speeds")
    assert "JAX step, and so under SSE4_2, AVX" in rows.counted(tmp_path, False, 0.8, ["SSE4_2", "AVX"])
    # the main run on the fused kernel, the ISA runs on the JAX step: the count says both
    (tmp_path / "robustness.json").write_text(json.dumps({"conditions": [{**cond((10, 9, 3)), "step": "fused"}]}))
    (tmp_path / "robustness_isa.json").write_text(json.dumps({"step": "jax", "rows": isa.isa_rows(reports)}))
    assert "fused kernel, and so on the JAX step under SSE4_2, AVX" in rows.counted(tmp_path, False, 0.8, ["SSE4_2", "AVX"])
