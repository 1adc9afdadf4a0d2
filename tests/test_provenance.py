"""Provenance: every result says the plant it ran on, a stored config lacking a key is refused by every
loader, and no committed result file holds an absolute path. No environment is run (seconds)."""
from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from experiments import api, cli
from experiments.store import complete_results, provenance, results, table

from test_faults import config, fake_env, go  # noqa: F401  (fake_env: a pytest fixture)

ROOT = Path(__file__).resolve().parent.parent
ABSOLUTE = re.compile(rb"(?<![\w.~-])/(work|tmp|home|root|Users)/")


def committed(under: str = "results") -> list[Path]:
    out = subprocess.run(["git", "ls-files", under], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return [ROOT / p for p in out.split()]


def committed_results() -> list[Path]:
    return sorted(p.parent for p in committed() if p.name == results.CONFIG_FILE)


# ---------------------------------------------------------------- the committed results
def test_no_committed_result_file_holds_an_absolute_path():
    files = committed()
    assert len(files) > 50
    bad = []
    for f in files:
        data = f.read_bytes()
        if f.suffix == ".npz":  # compressed: its text is the meta string
            with np.load(f, allow_pickle=False) as z:
                data = str(z["meta"]).encode() if "meta" in z.files else b""
        m = ABSOLUTE.search(data)
        if m:
            bad.append(f"{f.relative_to(ROOT)}: {data[max(0, m.start() - 20):m.end() + 30]!r}")
    assert not bad, "\n".join(bad)


def test_the_absolute_path_check_catches_each_kind():
    for p in (b'"/work/main/x"', b"see /tmp/a", b"/home/u/r", b"'/root/x'", b"/Users/me/x"):
        assert ABSOLUTE.search(p), p
    for ok in (b"m/s", b"J/(kg m)", b"results/paper/K/best_K.json", b"N m/(m/s)"):
        assert not ABSOLUTE.search(ok), ok


def test_every_committed_result_loads_strictly_and_has_its_provenance():
    folders = committed_results()
    assert len(folders) >= 10
    for res in folders:
        cfg = results.read_config(res)  # strict: refuses a stored config lacking a key
        prov = provenance.read(res)
        assert prov is not None, f"{res} has no {provenance.PROVENANCE_FILE}"
        plant = prov["plant"]
        for k in provenance.CONFIG_PLANT_KEYS:
            assert plant[k] == getattr(cfg, k), (res, k)
        assert {"code", "step", "contact", "dot_precision", "device"} <= set(plant), res
        assert {"generations", "population", "wall_s", "machine"} <= set(prov["cost"]), res
        assert prov["cost"]["population"] == cfg.population


def test_the_completed_configs_are_what_the_completion_script_writes():
    assert complete_results.main(check=True) == 0  # nothing left to complete or rewrite


def test_completion_rewrites_only_the_provenance_it_wrote():
    """A provenance.json a run wrote stays, even where a key of it was set after the run (as results/paper/table1's
    code commit, set by hand when the run could not read it); the reconstructed ones are the script's own."""
    runner = provenance.read(ROOT / "results" / "paper" / "runner_3ms")  # reconstructed by the script
    assert complete_results.written_here(runner) and "plant.device" in runner["reconstructed"]
    run = {**runner, "reconstructed": ["plant.code"], "notes": "plant.code set after the run: the tree sent was abc123"}
    assert not complete_results.written_here(run)
    assert not complete_results.written_here({**runner, "reconstructed": [], "notes": ""})
    assert not complete_results.written_here(None)


def test_the_staging_result_runs_on_the_one_muscle_update_it_was_found_on():
    cfg = results.read_config(ROOT / "tests" / "data" / "staging_coarse")  # results/paper/staging until 2026-12-22
    assert cfg.muscle_substeps == 1 and cfg.substeps == 1 and cfg.env_kwargs()["muscle_substeps"] == 1
    w_sweep = provenance.read(ROOT / "results" / "paper" / "w_sweep")
    assert "TF32" in w_sweep["plant"]["dot_precision"] and w_sweep["reconstructed"]


# ---------------------------------------------------------------- a stored config lacking a key
@pytest.fixture
def lacking(tmp_path):
    """The coarse-plant staging result copied to tmp_path with muscle_substeps taken out of its stored config."""
    res = tmp_path / "staging"
    shutil.copytree(ROOT / "tests" / "data" / "staging_coarse", res)
    p = res / results.CONFIG_FILE
    d = json.loads(p.read_text())
    del d["muscle_substeps"]
    p.write_text(json.dumps(d))
    return res


def test_a_stored_config_lacking_a_key_is_refused_naming_the_file_and_the_key(lacking):
    with pytest.raises(ValueError) as e:
        api.load_result(lacking)
    msg = str(e.value)
    assert str(lacking / results.CONFIG_FILE) in msg and "muscle_substeps" in msg and "\n" not in msg
    d = json.loads((lacking / results.CONFIG_FILE).read_text())
    d["muscle_substeps"] = 1
    del d["terrain"]["amp"]  # a key inside a table is named by its path
    (lacking / results.CONFIG_FILE).write_text(json.dumps(d))
    with pytest.raises(ValueError, match=r"lacks the key terrain\.amp"):
        results.read_config(lacking)


@pytest.mark.parametrize("command", [["replay"], ["plot", "--figs", "3"], ["accel"], ["robustness"], ["speedmap"]])
def test_every_command_refuses_a_result_whose_config_lacks_a_key(lacking, capsys, command):
    assert cli.main([command[0], str(lacking), *command[1:]]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "muscle_substeps" in err and str(lacking) in err, err
    assert "Traceback" not in err


# ---------------------------------------------------------------- what a run writes
def test_a_run_records_its_plant_and_cost_and_stores_paths_relative_to_the_repository(tmp_path, fake_env):  # noqa: F811
    seed = ROOT / "experiments" / "seeds" / "w_3ms_rough_coarse_plant.json"
    cfg = config(tmp_path, init_w=seed, checkpoint_every=1)
    out = tmp_path / "r"
    assert go(cfg, out, generations=2) == 0
    stored = json.loads((out / results.CONFIG_FILE).read_text())
    assert stored["init"]["w"] == "experiments/seeds/w_3ms_rough_coarse_plant.json"
    assert json.loads((out / "init" / "pinned.json").read_text())["w"]["source"] == stored["init"]["w"]
    assert results.read_config(out).init.w == str(seed)  # read back as the absolute path
    prov = provenance.read(out)
    assert prov["plant"]["muscle_substeps"] == 8 and prov["plant"]["backend"] == "planar"
    assert prov["plant"]["contact"] == provenance.CONTACT_MODEL and prov["plant"]["step"] == "jax"
    assert prov["plant"]["device"]["platform"] == "cpu" and prov["plant"]["code"]["commit"]
    assert prov["cost"]["generations"] == 2 and prov["cost"]["population"] == 8 and prov["cost"]["wall_s"] > 0
    assert prov["reconstructed"] == [] and [r["generations"] for r in prov["cost"]["runs"]] == [[0, 2]]
    assert go(cfg, out, resume=True, generations=3) == 0  # a resume adds its own run
    prov = provenance.read(out)
    assert prov["cost"]["generations"] == 3 and [r["generations"] for r in prov["cost"]["runs"]] == [[0, 2], [2, 3]]
    line = provenance.statement(out, results.read_config(out), "replays")
    assert "the result's own plant" in line and "muscle_substeps 8" in line


def test_the_statement_says_when_a_command_runs_on_another_plant(tmp_path):
    res = tmp_path / "res"
    shutil.copytree(ROOT / "results" / "paper" / "w_sweep", res, ignore=shutil.ignore_patterns("init"))
    cfg = results.read_config(ROOT / "results" / "paper" / "w_sweep")
    line = provenance.statement(res, cfg, "replays")
    assert "NOT the result's own plant" in line and "dot_precision" in line and "TF32" in line
    prov = provenance.read(res)
    prov["plant"] = provenance.plant(cfg)
    (res / provenance.PROVENANCE_FILE).write_text(provenance.text(prov))
    assert "the result's own plant" in provenance.statement(res, cfg, "replays")
    (res / provenance.PROVENANCE_FILE).unlink()
    assert "has no provenance.json" in provenance.statement(res, cfg, "replays")


def test_the_results_table_lists_every_committed_result(capsys):
    text = table.table(ROOT / "results")
    for res in committed_results():
        assert f"| {res.relative_to(ROOT / 'results')} |" in text
    staging = next(ln for ln in text.splitlines() if ln.startswith("| paper/staging |"))  # run by `reproduce`
    assert "60 / 60" in staging and "8 muscle substeps" in staging and "reconstructed" not in staging
    sweep = next(ln for ln in text.splitlines() if ln.startswith("| paper/w_sweep |"))
    assert "TF32" in sweep and "77 / 400" in sweep and "reconstructed" in sweep


def test_plot_says_before_it_starts_what_it_will_simulate_and_roughly_how_long(tmp_path):
    from experiments.runs import replay
    res = tmp_path / "runner_3ms"
    shutil.copytree(ROOT / "results" / "paper" / "runner_3ms", res)
    plan = replay.plot_plan(res, [3], None)  # no trajectory.npz: it will record one
    assert len(plan) == 2 and plan[0].startswith("plot simulates on: ") and "the result's own plant" in plan[0]
    m = re.search(r"will record 1 rollout\(s\) of 10 s \(20000 steps\), roughly (\d+) s", plan[1])
    assert m and 30 < int(m.group(1)) < 600, plan
    from experiments.runs import recording
    d = results.load_trajectory(ROOT / "results" / "paper" / "figures" / "runner_3ms" / results.TRAJ_FILE)
    d["meta"] = {**d["meta"], "source_hash": recording.source_hash(res), "plant": provenance.plant(results.read_config(res))}
    results.save_trajectory(res / results.TRAJ_FILE, d)
    plan = replay.plot_plan(res, [3], None)  # a current recording: nothing simulated, and it says so
    assert len(plan) == 1 and "nothing simulated" in plan[0] and "recorded on dt 0.5 ms" in plan[0], plan
    assert "will record" in replay.plot_plan(res, [3], True)[1]
    assert replay.plot_plan(res, [4], None) == []  # a w result's Fig. 4 reads its stored files only


def test_the_code_version_without_git_comes_from_neuromech_commit(tmp_path, monkeypatch):
    monkeypatch.setattr(provenance, "REPO_ROOT", tmp_path)  # a carried copy of the tree: no .git
    monkeypatch.delenv("NEUROMECH_COMMIT", raising=False)
    assert provenance.code_version() == {"commit": None, "dirty": None}
    monkeypatch.setenv("NEUROMECH_COMMIT", "abc123+dirty")
    assert provenance.code_version() == {"commit": "abc123", "dirty": True, "from": "NEUROMECH_COMMIT"}


def test_the_reproduction_table_says_when_a_stage_was_made_from_an_earlier_upstream_file(tmp_path):
    # table1 pinned the K it ran with (init/pinned.json); a K searched again afterwards is another input
    from experiments.paper import report
    k = tmp_path / "K" / "best_K.json"
    k.parent.mkdir()
    k.write_text('{"kind": "K", "v": 1}')
    res = tmp_path / "table1"
    (res / "init").mkdir(parents=True)
    import hashlib
    sha = hashlib.sha256(k.read_bytes()).hexdigest()
    (res / "init" / "pinned.json").write_text(json.dumps({"K": {"source": str(k), "copy": "K.json", "sha256": sha}}))
    assert report.changed_inputs(res) == []
    k.write_text('{"kind": "K", "v": 2}')
    assert report.changed_inputs(res) == [str(k)]
