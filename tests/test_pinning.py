"""A result keeps its own copy of the [init] files it started from (experiments.store.pinning), so an upstream
result rewritten by its own later checkpoints cannot change what a resumed search, a replay or a
reader of the result sees. In process, stand-in result files, no environment."""
from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.runs import recording, runner
from experiments.store import pinning, results
from optim import maps
from test_cli import _fake_best_measures, _fake_sweep, _k_config


def _k_result(tmp_path, z_scale: float, folder="K"):
    """A K result folder exported at z = z_scale·(fixed direction) around the sweep's least-squares K."""
    cfg = _k_config(tmp_path, f'w_sweep = "{tmp_path}"')
    pm = runner.build_maps(cfg)
    z = jnp.asarray(z_scale * np.random.default_rng(0).normal(0, 1, (1, 128)), jnp.float32)
    results.export(tmp_path / folder, cfg, pm, z, np.array([-990.0]),
                  np.array([0]), _fake_best_measures(), 7)
    return tmp_path / folder / "best_K.json"


def _k_of(pm, v=(2.4, 3.0, 3.9)):
    dm = maps.unstack(pm, 0)
    return np.asarray(jax.vmap(dm.policy.w)(jnp.asarray(v)))


def test_a_dc_result_replays_on_the_k_it_started_from_after_the_upstream_k_is_rewritten(tmp_path):
    _fake_sweep(tmp_path, [2.4, 3.6], ["steady", "steady"])
    kfile = _k_result(tmp_path, 0.05)
    cfg = _k_config(tmp_path, f'K = "{kfile}"', search="dc")
    out = tmp_path / "dc"
    run_cfg = pinning.pin(cfg, out, where="dc.toml")
    assert run_cfg.init.K == str((out / "init" / "K.json").resolve())
    assert (out / "init" / "K.json").read_bytes() == kfile.read_bytes()
    pm = runner.build_maps(run_cfg)
    results.export(out, cfg, pm, jnp.zeros((1, 1)), np.array([3.0]),
                  np.array([1]), _fake_best_measures(), 3)
    before = _k_of(runner.result_maps(cfg, out))

    _k_result(tmp_path, 0.5)  # the K search was resumed: its best_K.json moved on
    assert kfile.read_bytes() != (out / "init" / "K.json").read_bytes()
    np.testing.assert_array_equal(_k_of(runner.result_maps(cfg, out)), before)
    live = _k_of(maps.stack([maps.DcMap.build(runner.base_policy(cfg, *runner.w_table()), ("C5",),
                                              maps.dc_from_io(cfg.dc.init))]))
    assert not np.allclose(live, before)  # the live file would have given another policy

    # a resumed run keeps its copy and says the upstream file changed; a fresh run pins anew
    said = []
    pinning.pin(cfg, out, keep=True, log=said.append)
    assert len(said) == 1 and "init.K" in said[0] and "changed since this run started" in said[0]
    assert (out / "init" / "K.json").read_bytes() != kfile.read_bytes()
    pinning.pin(cfg, out)
    assert (out / "init" / "K.json").read_bytes() == kfile.read_bytes()


def test_a_pooled_w_sweep_start_is_pinned_folder_by_folder_and_reads_back_the_same_rows(tmp_path):
    for sub, v in (("lo", [2.4]), ("hi", [3.6, 4.2])):
        (tmp_path / sub).mkdir()
        _fake_sweep(tmp_path / sub, v, ["steady"] * len(v))
    cfg = _k_config(tmp_path, f'w_sweep = ["{tmp_path / "lo"}", "{tmp_path / "hi"}"]')
    run_cfg = pinning.pin(cfg, tmp_path / "K")
    assert len(run_cfg.init.w_sweep) == 2 and all("/K/init/w_sweep/" in f for f in run_cfg.init.w_sweep)
    want = results.read_sweep(cfg.init.w_sweep)
    _fake_sweep(tmp_path / "hi", [3.6, 4.2], ["fall", "fall"])  # the upstream sweep is rewritten
    got = results.read_sweep(run_cfg.init.w_sweep)
    assert [r[0] for r in got] == [r[0] for r in want] == [2.4, 3.6, 4.2]
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a[1], b[1])
    assert results.read_sweep(cfg.init.w_sweep, steady_only=False)[1][3] != want[1][3]


def test_a_missing_init_file_names_the_key_and_the_config(tmp_path):
    cfg = _k_config(tmp_path, f'K = "{tmp_path / "nope" / "best_K.json"}"', search="dc")
    with pytest.raises(ValueError, match=r"my\.toml: init\.K = .*nope/best_K\.json: no such file"):
        pinning.pin(cfg, tmp_path / "out", where="my.toml")


def test_a_result_without_a_pinned_init_reads_the_config_files_and_a_mismatched_pin_is_refused(tmp_path):
    _fake_sweep(tmp_path, [2.4, 3.6], ["steady", "steady"])
    kfile = _k_result(tmp_path, 0.05)
    cfg = _k_config(tmp_path, f'K = "{kfile}"', search="dc")
    assert pinning.pinned(cfg, tmp_path / "old") is cfg  # written before pinning: the config's own files
    pinning.pin(cfg, tmp_path / "dc")
    other = _k_config(tmp_path, f'K = "{tmp_path / "K2" / "best_K.json"}"', search="dc")
    with pytest.raises(ValueError, match="was pinned from"):
        pinning.pinned(other, tmp_path / "dc")
    man = json.loads((tmp_path / "dc" / "init" / "pinned.json").read_text())
    assert man["K"]["source"] == str(kfile) and len(man["K"]["sha256"]) == 64


def test_a_resumed_run_needs_only_its_own_copy_when_the_upstream_file_is_gone(tmp_path):
    _fake_sweep(tmp_path, [2.4, 3.6], ["steady", "steady"])
    kfile = _k_result(tmp_path, 0.05)
    cfg = _k_config(tmp_path, f'K = "{kfile}"', search="dc")
    pinning.pin(cfg, tmp_path / "dc")
    man = json.loads((tmp_path / "dc" / "init" / "pinned.json").read_text())
    assert man["K"]["sha256"] == pinning.sha([tmp_path / "dc" / "init" / "K.json"])  # hashed from the copy
    kfile.unlink()
    said = []
    run_cfg = pinning.pin(cfg, tmp_path / "dc", keep=True, log=said.append)
    assert run_cfg.init.K.endswith("/dc/init/K.json") and len(said) == 1 and "missing now" in said[0]
    assert not [p for p in (tmp_path / "dc").iterdir() if p.name.startswith(".init-")]  # no temporaries left


def test_the_plots_staleness_hash_of_a_dc_result_follows_its_pinned_k_not_the_upstream_file(tmp_path):
    _fake_sweep(tmp_path, [2.4, 3.6], ["steady", "steady"])
    kfile = _k_result(tmp_path, 0.05)
    cfg = _k_config(tmp_path, f'K = "{kfile}"', search="dc")
    out = tmp_path / "dc"
    pm = runner.build_maps(pinning.pin(cfg, out))
    results.export(out, cfg, pm, jnp.zeros((1, 1)), np.array([3.0]),
                  np.array([1]), _fake_best_measures(), 3)
    (out / "config.resolved.json").write_text(cfg.model_dump_json())
    h = recording.source_hash(out)
    _k_result(tmp_path, 0.5)  # upstream moved on: the result's recordings are not stale
    assert recording.source_hash(out) == h
    (out / "init" / "K.json").write_text((out / "init" / "K.json").read_text() + " ")
    assert recording.source_hash(out) != h  # its own K did change: stale
