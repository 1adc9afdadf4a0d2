"""Faults that must lose nothing: a damaged newest checkpoint, a Ctrl-C, a refused run, a foreign folder.

`neuromech run` end to end through `experiments.runs.run.run` with the real config, maps, costs, checkpoints
and result files, scored by a stand-in rollout (a sphere in w's unit coordinates: no environment is
built), so each run takes seconds.
"""
from __future__ import annotations

import csv
import functools
import json
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

from experiments import cli
from experiments.runs import run as run_mod, runner
from experiments.store import provenance, results
from optim import checkpoint
from optim.search import Search

from fakes import FakeMeasures, FakeScenario, columns, stand_in

# a w search of the smoke kind, fixed here (the packaged smoke config changes with the README's needs)
BASE = {"name": '"faults"', "search": '"w"', "algorithm": '"Sep_CMA_ES"', "population": "8", "generations": "3",
        "sigma0": "0.05", "seed": "0", "dt": "5e-4", "backend": '"planar"', "t_sim": "1.5", "settle": "0.5",
        "v_tgt": "[3.0]", "checkpoint_every": "1", "min_steps": "2"}


def sphere(w, dc):
    """Steady running at 3 m/s with C_E = |u(w) - 0.55|^2 in w's unit coordinates."""
    space, _ = runner.w_table()
    u = jax.vmap(jax.vmap(space.to_unit))(w[:, :, 0, :])
    c_e = jnp.sum((u - 0.55) ** 2, axis=-1)
    P, C = c_e.shape
    z = jnp.zeros((P, C))
    return FakeMeasures(fallen=jnp.zeros((P, C), bool), x_fall=z, t_ds=z, v_avg=jnp.full((P, C, 1), 3.0),
                        cost_of_transport=c_e, d_steady=z, t_reach=jnp.zeros((P, C, 1)),
                        n_steps=jnp.full((P, C), 20, jnp.int32), v_wrong=z, lim_mean=z, grf_exc_mean=z)


@pytest.fixture
def fake_env(monkeypatch):
    """run.run scores with `sphere` on stand-in columns (one per scenario of the config)."""
    def build_columns(cfg, specs=None):
        n = sum(len(per) for per in cfg.scenario_specs())
        v = jnp.full((n, 1), 3.0)
        return columns(FakeScenario(v_tgt=v, seg_start=jnp.zeros_like(v), win_end=jnp.full_like(v, 1.5)))
    monkeypatch.setattr(runner, "build_columns", build_columns)
    monkeypatch.setattr(run_mod, "Search", functools.partial(Search, evaluate=stand_in(sphere)))


def config(tmp_path: Path, init_w: str | Path | None = None, name: str = "cfg.toml", **changes) -> Path:
    """BASE with top-level keys changed (TOML literals) and an optional [init] w, written to tmp_path."""
    text = "".join(f"{k} = {v}\n" for k, v in {**BASE, **{k: str(v) for k, v in changes.items()}}.items())
    if init_w is not None:
        text += f'\n[init]\nw = "{init_w}"\n'
    p = tmp_path / name
    p.write_text(text)
    return p


def go(cfg: Path, out: Path, **kw) -> int:
    return run_mod.run(run_mod.RunArgs(config=str(cfg), out=str(out), **kw))


def history(out: Path) -> list[list[str]]:
    """history.csv without its wall-time column (the one thing two runs may differ in)."""
    rows = list(csv.reader((out / results.HISTORY_FILE).open()))
    col = rows[0].index("wall_s")
    return [r[:col] + r[col + 1:] for r in rows]


def best(out: Path) -> dict:
    d = json.loads((out / "best_w.json").read_text())
    return {"w": d["w"], "J": d["meta"]["best_J"], "generation": d["meta"]["generation"]}


# ---------------------------------------------------------------- a damaged newest checkpoint
def test_a_damaged_newest_checkpoint_is_set_aside_and_the_run_ends_as_an_undamaged_resume(tmp_path, fake_env, capsys):
    cfg = config(tmp_path, checkpoint_every=1, keep_checkpoints=5)
    a = tmp_path / "a"
    assert go(cfg, a, generations=3) == 0
    b = tmp_path / "b"  # the same run, its checkpoint 3 never written: an undamaged resume from 2
    shutil.copytree(a, b)
    shutil.rmtree(b / results.CHECKPOINTS / "3")
    for f in (a / results.CHECKPOINTS / "3").rglob("*"):
        if f.is_file():
            f.write_bytes(b"\0damaged")
    capsys.readouterr()
    assert go(cfg, a, resume=True, generations=5) == 0  # (it used to die saving step 3 again: StepAlreadyExistsError)
    said = capsys.readouterr().err.splitlines()
    assert go(cfg, b, resume=True, generations=5) == 0
    kept = a / results.CHECKPOINTS / f"3{checkpoint.DAMAGED}"
    assert kept.is_dir() and any(f.read_bytes() == b"\0damaged" for f in kept.rglob("*") if f.is_file())
    line = next(s for s in said if "damaged" in s)
    assert str(a / results.CHECKPOINTS / "3") in line and "resuming from generation 2" in line
    assert checkpoint.latest_step(a / results.CHECKPOINTS) == 5
    assert best(a) == best(b) and history(a) == history(b)
    assert len(history(a)) == 1 + 5


def test_every_checkpoint_damaged_is_refused_naming_each_and_renames_nothing(tmp_path, fake_env):
    cfg = config(tmp_path, checkpoint_every=1)
    out = tmp_path / "r"
    assert go(cfg, out, generations=2) == 0
    for f in (out / results.CHECKPOINTS).rglob("*"):
        if f.is_file():
            f.write_bytes(b"\0")
    with pytest.raises(ValueError, match="no readable checkpoint") as e:
        go(cfg, out, resume=True, generations=3)
    assert str(out / results.CHECKPOINTS) in str(e.value) and "--overwrite" in str(e.value)
    assert "\n" not in str(e.value)
    assert sorted(p.name for p in (out / results.CHECKPOINTS).iterdir() if p.is_dir()) == ["1", "2"]


# ---------------------------------------------------------------- Ctrl-C
def test_ctrl_c_leaves_the_best_and_history_of_the_finished_generations(tmp_path, fake_env, monkeypatch):
    cfg = config(tmp_path, checkpoint_every=10)
    out = tmp_path / "c"
    real = Search.step

    def step(self, state, g):
        if g == 3:
            raise KeyboardInterrupt
        return real(self, state, g)
    monkeypatch.setattr(Search, "step", step)
    with pytest.raises(KeyboardInterrupt):
        go(cfg, out, generations=8)
    assert best(out)["generation"] == 3 and [r[0] for r in history(out)[1:]] == ["0", "1", "2"]
    assert json.loads((out / provenance.PROVENANCE_FILE).read_text())["cost"]["generations"] == 3
    monkeypatch.setattr(Search, "step", real)
    assert go(cfg, out, resume=True, generations=8) == 0  # and it goes on from there
    whole = tmp_path / "w"
    assert go(cfg, whole, generations=8) == 0
    assert best(out) == best(whole) and history(out) == history(whole)


def test_ctrl_c_through_the_command_line_says_what_is_in_place(tmp_path, fake_env, monkeypatch, capsys):
    cfg = config(tmp_path, checkpoint_every=10)
    real = Search.step
    monkeypatch.setattr(Search, "step", lambda self, s, g: (_ for _ in ()).throw(KeyboardInterrupt) if g == 2
                        else real(self, s, g))
    assert cli.main(["run", str(cfg), "--out", str(tmp_path / "o"), "--generations", "5"]) == cli.EXIT_INTERRUPTED
    err = capsys.readouterr().err
    assert "saving generation 2" in err and "`--resume` continues" in err and "Traceback" not in err
    assert (tmp_path / "o" / "best_w.json").is_file() and (tmp_path / "o" / results.HISTORY_FILE).is_file()


# ---------------------------------------------------------------- a refused run writes nothing
def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else b"<dir>") for p in sorted(root.rglob("*"))}


def _refusals(tmp_path: Path):
    """(label, argv, files to set up) of every way a run is refused before it starts."""
    smoke = str(config(tmp_path, checkpoint_every=1))
    trunc = tmp_path / "trunc.json"
    trunc.write_text('{"w": {"G_SOL": 1.')
    binary = tmp_path / "binary.toml"
    binary.write_bytes(bytes(range(256)))
    nan = config(tmp_path, name="nan.toml", v_tgt="[nan]")
    with_init = lambda name, w: str(config(tmp_path, init_w=w, name=name))
    return [
        ("--devices 0", [smoke, "--devices", "0"], "devices"),
        ("--devices 5", [smoke, "--devices", "5"], "devices"),
        ("missing init.w", [with_init("miss.toml", tmp_path / "nowhere.json")], "init.w"),
        ("truncated init.w", [with_init("trunc.toml", trunc)], "init.w"),
        ("--resume --overwrite", [smoke, "--resume", "--overwrite"], "--resume"),
        ("binary config", [str(binary)], str(binary)),
        ("v_tgt = [nan]", [str(nan)], "v_tgt"),
        ("--max-minutes 0", [smoke, "--max-minutes", "0"], "--max-minutes"),
        ("population 1", [smoke, "--population", "1"], "population"),
        ("unknown config", ["no_such_config"], "no_such_config"),
    ]


@pytest.mark.parametrize("existing", [False, True], ids=["fresh out", "empty out"])
def test_a_refused_run_writes_nothing(tmp_path, fake_env, capsys, existing):
    for label, argv, named in _refusals(tmp_path):
        out = tmp_path / "out" / "deeper"
        if existing:
            out.mkdir(parents=True, exist_ok=True)
        before = _tree(tmp_path)
        assert cli.main(["run", *argv, "--out", str(out)]) == 2, label
        err = capsys.readouterr().err.strip()
        assert _tree(tmp_path) == before, f"{label} left {set(_tree(tmp_path)) - set(before)}"
        assert len(err.splitlines()) == 1 and named in err and "Traceback" not in err, (label, err)


def test_a_refused_run_into_a_folder_with_a_result_changes_nothing(tmp_path, fake_env, capsys):
    cfg = config(tmp_path, checkpoint_every=1)
    out = tmp_path / "r"
    assert go(cfg, out, generations=2) == 0
    bad = config(tmp_path, init_w=tmp_path / "gone.json", name="bad.toml", checkpoint_every=1)
    before = _tree(out)
    # --overwrite with a missing init file: refused before anything of the old result is removed
    assert cli.main(["run", str(bad), "--out", str(out), "--overwrite"]) == 2
    assert "init.w" in capsys.readouterr().err and _tree(out) == before
    assert cli.main(["run", str(cfg), "--out", str(out), "--devices", "0"]) == 2  # a resume refused too
    assert cli.main(["run", str(cfg), "--out", str(out), "--resume", "--devices", "0"]) == 2
    other_seed = config(tmp_path, name="seed1.toml", checkpoint_every=1, seed=1)
    assert cli.main(["run", str(other_seed), "--out", str(out), "--resume"]) == 2
    assert "config differs" in capsys.readouterr().err
    assert _tree(out) == before


# ---------------------------------------------------------------- other folders
def test_a_folder_of_other_output_is_refused_without_overwrite(tmp_path, fake_env, capsys):
    cfg = config(tmp_path, checkpoint_every=1)
    out = tmp_path / "speedmap_folder"
    (out / "refined").mkdir(parents=True)
    (out / "cal_0.json").write_text("{}")
    for extra in ([], ["--resume"]):
        assert cli.main(["run", str(cfg), "--out", str(out), *extra]) == 2
        err = capsys.readouterr().err
        assert str(out) in err and "cal_0.json" in err and "--overwrite" in err, err
    assert sorted(p.name for p in out.iterdir()) == ["cal_0.json", "refined"]
    assert go(cfg, out, overwrite=True, generations=1) == 0  # asked: it writes, and keeps what is not ours
    assert (out / "best_w.json").is_file() and (out / "cal_0.json").is_file()


def test_a_resume_of_a_run_stopped_before_its_first_checkpoint_starts_it_again(tmp_path, fake_env):
    cfg = config(tmp_path, checkpoint_every=1)
    out = tmp_path / "s"
    assert go(cfg, out, generations=1) == 0
    shutil.rmtree(out / results.CHECKPOINTS)
    for f in results.holds_result(out):
        if f not in (results.CONFIG_FILE, provenance.PROVENANCE_FILE):
            (out / f).unlink()
    assert go(cfg, out, resume=True, generations=2) == 0  # only its own config, pins, provenance: allowed
    assert best(out)["generation"] == 2
