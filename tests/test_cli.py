"""The `neuromech` CLI end to end on the smoke config with the real environment (run and resume as
subprocesses of `python -m experiments.cli`, the rest through its entry point in this process), and the
runner's result files (in process, no environment needed).

The smoke test is the slow test of the optimiser suite (about two minutes on a 2-core CPU: each
subprocess and the replay compile the batched rollout; a shared persistent compilation cache makes
later ones cheaper).
"""
from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments.store import results

ROOT = Path(__file__).resolve().parent.parent


def neuromech(*args, timeout=900) -> subprocess.CompletedProcess:
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(ROOT / ".jax_cache"),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="1")
    return subprocess.run([sys.executable, "-m", "experiments.cli", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def history(out: Path) -> list[dict]:
    with open(out / "history.csv") as f:
        return list(csv.DictReader(f))


# these two call the CLI's entry point in this process (a subprocess costs seconds of imports); the
# smoke test below runs the real `python -m experiments.cli` end to end
def test_list_names_every_config_with_its_search_kind(capsys):
    from experiments import cli
    assert cli.main(["list"]) == 0
    lines = dict(line.split(None, 1) for line in capsys.readouterr().out.strip().splitlines())
    assert lines["smoke"].startswith("[w] ") and lines["K_search"].startswith("[K] ")
    assert lines["dc_C5_acc"].startswith("[dc] ") and len(lines) >= 15


def test_invalid_config_exits_2_and_names_key(tmp_path, capsys):
    from experiments import cli
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\nsearch = "w"\nv_tgt = [3.0]\npopulation = 2\n')
    assert cli.main(["run", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "population: Input should be greater than or equal to 4" in err
    assert not (tmp_path / "o").exists()


def test_smoke_run_writes_results_resumes_and_replays(tmp_path, capsys):
    out = tmp_path / "smoke"
    r = neuromech("run", "smoke", "--out", str(out), "--generations", "2")
    assert r.returncode == 0, r.stderr[-3000:]
    progress = [line for line in r.stderr.splitlines() if line.startswith("[smoke] gen ")]
    assert len(progress) == 2 and re.search(r"gen 2/2 +best \S+ +mean \S+ +sigma \S+ .*elapsed .*ETA", progress[1])
    assert "[smoke] compiling the generation" in r.stderr and "Failed to import warp" not in r.stdout + r.stderr

    # the files
    names = {p.name for p in out.iterdir()}
    assert {"best_w.json", "sweep.json", "best_measures.json", "history.csv", "config.resolved.json",
            "checkpoints"} <= names
    assert not [n for n in names if n.startswith(".")]  # no temporaries left
    resolved = json.loads((out / "config.resolved.json").read_text())
    assert resolved["name"] == "smoke" and resolved["generations"] == 2 and resolved["population"] == 8
    rows = history(out)
    assert [int(x["generation"]) for x in rows] == [0, 1]
    best = [float(x["best_so_far"]) for x in rows]
    assert best[1] <= best[0] and all(np.isfinite(best)) and all(0.0 < float(x["sigma"]) for x in rows)
    assert all(sum(int(x[k]) for k in ("n_success", "n_steady", "n_double_stance", "n_non_steady", "n_fall")) == 8
               for x in rows)
    from neuromech import wparams
    w = wparams.load(out / "best_w.json")  # named, in range
    assert w.shape == (64,) and np.all(np.isfinite(w))
    doc = json.loads((out / "best_w.json").read_text())
    assert doc["meta"]["best_J"] == pytest.approx(best[1], rel=1e-6)
    # where the best was found, in history.csv's numbering, not the checkpoint that wrote the file
    assert doc["meta"]["generation"] == 2 and doc["meta"]["found_generation"] == (0 if best[0] == best[1] else 1)
    bm = json.loads((out / "best_measures.json").read_text())
    m = bm["searches"][0]["scenarios"]["v3.00"]
    assert {"fallen", "x_fall", "v_avg", "d_steady", "cost_of_transport", "n_steps"} <= set(m)
    assert bm["searches"][0]["best_J"] == pytest.approx(best[1], rel=1e-6)
    assert sorted(int(p.name) for p in (out / "checkpoints").iterdir() if p.name.isdigit())[-1] == 2

    # a second run into the same folder must not clobber it (the entry point in this process: it stops
    # before any JAX work)
    from experiments import cli
    assert cli.main(["run", "smoke", "--out", str(out)]) == 2 and "--resume" in capsys.readouterr().err

    # a stored config that lacks a key (here start_speed) is refused, naming the file and the key: the
    # value it ran with is not taken from today's default (experiments.store.provenance)
    full = (out / "config.resolved.json").read_text()
    resolved = json.loads(full)
    del resolved["start_speed"]
    (out / "config.resolved.json").write_text(json.dumps(resolved))
    assert cli.main(["run", "smoke", "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err
    assert "lacks the key start_speed" in err and str(out / "config.resolved.json") in err
    (out / "config.resolved.json").write_text(full)
    # resume toward 4 generations under a wall-clock budget already spent: exactly one generation runs,
    # is checkpointed, and the run says how to continue; the first two rows are kept as they were
    r = neuromech("run", "smoke", "--out", str(out), "--resume", "--generations", "4", "--max-minutes", "0.001")
    assert r.returncode == 3, r.stderr[-3000:]  # stopped, not done: a wrapper can tell
    assert "stopped at generation 3 of 4" in r.stderr and "done:" not in r.stderr
    assert "resuming smoke from generation 2" in r.stderr and "gen 3/4" in r.stderr and "gen 4/4" not in r.stderr
    assert "stopping after generation 3 (checkpointed)" in r.stderr
    assert sorted(int(p.name) for p in (out / "checkpoints").iterdir() if p.name.isdigit())[-1] == 3
    rows3 = history(out)
    assert [int(x["generation"]) for x in rows3] == [0, 1, 2]
    assert [x["best_J"] for x in rows3[:2]] == [x["best_J"] for x in rows]
    assert float(rows3[2]["best_so_far"]) <= best[1]

    # replay re-evaluates the stored best at the search's batch layout and reproduces its J exactly
    # (in this process: the same code as `neuromech replay`, without a third start of JAX)
    assert cli.main(["replay", str(out)]) == 0
    stdout = capsys.readouterr().out
    mo = re.search(r"search 0 \(v_tgt 3.00 m/s\): J = (\S+) \[(\w+)\], stored best J = (\S+)", stdout)
    assert mo, stdout
    assert mo.group(1) == mo.group(3)  # printed to 6 digits
    assert float(mo.group(3)) == pytest.approx(float(rows3[2]["best_so_far"]), rel=1e-5)
    assert "v3.00: fallen = " in stdout


# ---------------------------------------------------------------- the runner's result files (no env needed)
def _k_config(tmp_path, init: str, search: str = "K"):
    from experiments.configs import config
    dc = '[dc]\nsearch = ["C5"]\ninit = [0, 0, 0, 0, 20]\n' if search == "dc" else ""
    p = tmp_path / f"{search}.toml"
    p.write_text(f'name = "t{search}"\nsearch = "{search}"\nt_sim = 20.0\nv_ref = 3.0\n'
                 '[[schedule]]\nlabel = "acc"\nv_tgt = [2.4, 3.9]\nt_switch = [10.0]\n'
                 f'[init]\n{init}\n{dc}')
    return config.load(p)


def _fake_sweep(folder: Path, speeds, branches):
    """A w-sweep result folder whose steady w follow a linear trend in the unit coordinates."""
    import jax.numpy as jnp

    from experiments.runs import runner
    from neuromech import wparams
    space, _ = runner.w_table()
    u = lambda v: np.clip(0.5 + 0.2 * (v - 3.0), 0.0, 1.0) * np.ones(64)
    files = []
    for v, b in zip(speeds, branches):
        files.append(f"best_w_v{v:.2f}.json")
        uv = u(v) if b == "steady" else np.full(64, 0.05)  # a failed speed: far off the trend
        wparams.save(folder / files[-1], np.asarray(space.from_unit(jnp.asarray(uv, jnp.float32)), np.float64))
    (folder / "sweep.json").write_text(json.dumps({"v_tgt": list(speeds), "files": files,
                                                   "best_J": [5.0] * len(speeds), "branch": branches}))
    return u


def test_k_warm_start_fits_the_steady_speeds_of_a_sweep(tmp_path):
    from experiments.runs import runner
    from optim import maps
    _fake_sweep(tmp_path, [2.4, 3.0, 3.6, 4.2], ["steady", "steady", "steady", "fall"])  # 4.2 (off-trend) is not fitted
    pm = runner.build_maps(_k_config(tmp_path, f'w_sweep = "{tmp_path}"'))
    K = np.asarray(maps.unstack(pm, 0).base.K)
    np.testing.assert_allclose(K, np.stack([np.full(64, 0.5), np.full(64, 0.2)], -1), atol=1e-5)


def test_k_warm_start_pools_the_speeds_of_several_sweep_folders(tmp_path):
    from experiments.runs import runner
    from optim import maps
    (tmp_path / "lo").mkdir()
    (tmp_path / "hi").mkdir()
    _fake_sweep(tmp_path / "lo", [2.4], ["steady"])  # one speed each: no line through either alone
    _fake_sweep(tmp_path / "hi", [3.6, 4.2], ["steady", "fall"])
    rows = results.read_sweep([tmp_path / "hi", tmp_path / "lo"])
    assert [r[0] for r in rows] == [2.4, 3.6]  # pooled, steady only, by speed
    pm = runner.build_maps(_k_config(tmp_path, f'w_sweep = ["{tmp_path / "lo"}", "{tmp_path / "hi"}"]'))
    K = np.asarray(maps.unstack(pm, 0).base.K)
    np.testing.assert_allclose(K, np.stack([np.full(64, 0.5), np.full(64, 0.2)], -1), atol=1e-5)


def test_best_k_and_dc_files_give_back_the_same_parameters_on_replay(tmp_path):
    import jax
    import jax.numpy as jnp

    from experiments.runs import runner
    from optim import maps
    _fake_sweep(tmp_path, [2.4, 3.6], ["steady", "steady"])
    cfg = _k_config(tmp_path, f'w_sweep = "{tmp_path}"')
    pm = runner.build_maps(cfg)
    problem = runner.build_problem(cfg, pm)
    z = jnp.asarray(np.random.default_rng(0).normal(0, 0.05, (1, 128)), jnp.float32)
    m = _fake_best_measures()
    results.export(tmp_path / "K", cfg, problem.pmap, z, np.array([-990.0]), np.array([0]), m, 7)
    back = maps.unstack(runner.result_maps(cfg, tmp_path / "K"), 0)
    want = maps.unstack(pm, 0).policy(z[0])
    v = jnp.asarray([2.4, 3.0, 3.9])
    np.testing.assert_allclose(np.asarray(jax.vmap(back.policy(jnp.zeros(128)).w)(v)),
                               np.asarray(jax.vmap(want.w)(v)), rtol=1e-6)
    bm = json.loads((tmp_path / "K" / "best_measures.json").read_text())
    assert bm["generation"] == 7 and bm["searches"][0]["branch"] == "success"
    assert bm["searches"][0]["scenarios"]["acc"]["v_avg"] == [2.5, 3.75]

    cfg_dc = _k_config(tmp_path, f'K = "{tmp_path / "K" / "best_K.json"}"', search="dc")
    pm_dc = runner.build_maps(cfg_dc)
    results.export(tmp_path / "dc", cfg_dc, pm_dc,
                  jnp.asarray([[0.8]]), np.array([3.0]), np.array([1]), m, 3)
    d = json.loads((tmp_path / "dc" / "best_dc.json").read_text())
    assert d["dc"]["C5"] == pytest.approx(20.0 + 8.0, rel=1e-5) and d["dc"]["C1"] == 0.0  # deg/(m/s)
    dm = maps.unstack(runner.result_maps(cfg_dc, tmp_path / "dc"), 0)
    np.testing.assert_allclose(np.asarray(dm.dc(jnp.zeros(1))), [0, 0, 0, 0, np.deg2rad(28.0)], rtol=1e-5)


def _fake_best_measures():
    from types import SimpleNamespace
    return SimpleNamespace(fallen=np.array([[False]]), x_fall=np.array([[60.0]]), v_avg=np.array([[[2.5, 3.75]]]),
                           t_reach=np.array([[[0.0, np.inf]]]), n_steps=np.array([[40]]))


def test_dc_table_is_one_search_per_strategy_and_schedule_and_each_replays_its_own_dc(tmp_path):
    """Table I in one run (dc.separately): C2 and C5, each alone, for acc and for dec = 4 searches."""
    import jax.numpy as jnp
    from types import SimpleNamespace

    from experiments.configs import config
    from experiments.runs import runner
    from optim import maps
    _fake_sweep(tmp_path, [2.4, 3.6], ["steady", "steady"])
    cfg_k = _k_config(tmp_path, f'w_sweep = "{tmp_path}"')
    pm_k = runner.build_maps(cfg_k)
    results.export(tmp_path / "K", cfg_k, pm_k,
                  jnp.zeros((1, 128)), np.array([1.0]), np.array([0]), _fake_best_measures(), 1)
    p = tmp_path / "table.toml"
    p.write_text('name = "tab"\nsearch = "dc"\nt_sim = 20.0\n'
                 '[[schedule]]\nlabel = "acc"\nv_tgt = [2.4, 3.9]\nt_switch = [10.0]\n'
                 '[[schedule]]\nlabel = "dec"\nv_tgt = [3.9, 2.4]\nt_switch = [10.0]\n'
                 f'[init]\nK = "{tmp_path / "K" / "best_K.json"}"\n'
                 '[dc]\nsearch = ["C2", "C5"]\ninit = [0, 0, 0, 0, 20]\nseparately = true\n')
    cfg = config.load(p)
    assert [cfg.search_label(i) for i in range(cfg.n_search)] == ["C2_acc", "C2_dec", "C5_acc", "C5_dec"]
    assert [[s.label for s in per] for per in cfg.scenario_specs()] == [["C2_acc"], ["C2_dec"], ["C5_acc"], ["C5_dec"]]
    assert [s[0].v_tgt for s in cfg.scenario_specs()] == [(2.4, 3.9), (3.9, 2.4)] * 2
    assert cfg.cost_weights() == (1.0,)  # each search scores its one schedule
    pm = runner.build_maps(cfg)
    problem = runner.build_problem(cfg, pm)
    assert problem.n_search == 4 and problem.n_z == 1  # one parameter per search
    z = jnp.asarray([[0.1], [0.2], [0.3], [0.4]])
    m = SimpleNamespace(**{k: np.repeat(v, 4, axis=0) for k, v in vars(_fake_best_measures()).items()})
    results.export(tmp_path / "tab", cfg, problem.pmap, z, np.array([1.0, 2.0, 3.0, 4.0]), np.zeros(4, int), m, 5)
    files = sorted(f.name for f in (tmp_path / "tab").glob("best_dc_*.json"))
    assert files == ["best_dc_C2_acc.json", "best_dc_C2_dec.json", "best_dc_C5_acc.json", "best_dc_C5_dec.json"]
    c2 = json.loads((tmp_path / "tab" / "best_dc_C2_dec.json").read_text())
    assert c2["searched"] == ["C2"] and c2["meta"]["best_J"] == 2.0
    assert c2["dc"]["C2"] == pytest.approx(2.0, rel=1e-5) and c2["dc"]["C5"] == pytest.approx(20.0)  # 0.2 x 10
    c5 = json.loads((tmp_path / "tab" / "best_dc_C5_acc.json").read_text())
    assert c5["dc"]["C5"] == pytest.approx(20.0 + 3.0, rel=1e-5) and c5["dc"]["C2"] == 0.0
    back = runner.result_maps(cfg, tmp_path / "tab")  # replay: z = 0 of each search is its stored best
    for i in range(4):
        np.testing.assert_allclose(np.asarray(maps.unstack(back, i).dc(jnp.zeros(1))),
                                   np.asarray(maps.unstack(pm, i).dc(z[i])), rtol=1e-5, atol=1e-7)
