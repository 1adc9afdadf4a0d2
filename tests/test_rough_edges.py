"""What a new user hits before a search runs, and the files a stopped run leaves (no environment run).

Each test pins one behaviour of `neuromech`: messages that name the file or folder at fault, refusing to
overwrite a result, a damaged checkpoint falling back to the one before it, result files written
together, a Ctrl-C that says how to continue, plot --out, a quiet MJX import, a re-runnable `make run`.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import cli
from experiments.store import results
from optim import checkpoint

ROOT = Path(__file__).resolve().parent.parent


def test_replay_of_a_folder_that_does_not_exist_says_so(tmp_path, capsys):
    assert cli.main(["replay", str(tmp_path / "nowhere")]) == 2
    assert f"{tmp_path / 'nowhere'} does not exist" in capsys.readouterr().err


def test_a_truncated_resolved_config_is_named(tmp_path, capsys):
    (tmp_path / results.CONFIG_FILE).write_text('{"name": "smoke", "sear')
    assert cli.main(["replay", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / results.CONFIG_FILE) in err and "truncated" in err and "Traceback" not in err


def test_an_unwritable_out_is_refused_naming_it(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    assert cli.main(["run", "smoke", "--out", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err
    assert f"cannot write to {blocker / 'sub'}" in err and "Traceback" not in err


def test_a_folder_holding_a_result_is_refused_without_resume_or_overwrite(tmp_path, capsys):
    out = tmp_path / "res"
    out.mkdir()
    (out / "best_w.json").write_text("{}")
    (out / results.HISTORY_FILE).write_text("generation\n")
    assert cli.main(["run", "smoke", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "holds a result (best_w.json, history.csv)" in err and "--overwrite" in err
    assert (out / "best_w.json").read_text() == "{}"  # untouched
    assert cli.main(["run", "smoke", "--out", str(out), "--resume", "--overwrite"]) == 2
    assert "give one of them" in capsys.readouterr().err


def test_ctrl_c_says_how_to_continue_without_a_traceback(monkeypatch, capsys):
    def stopped(args):
        raise KeyboardInterrupt
    monkeypatch.setattr(cli, "cmd_list", stopped)
    assert cli.main(["list"]) == cli.EXIT_INTERRUPTED
    err = capsys.readouterr().err
    assert "interrupted" in err and "`--resume` continues" in err and "Traceback" not in err


def test_a_damaged_newest_checkpoint_falls_back_to_the_one_before(tmp_path):
    state = {"a": jnp.arange(3.0), "b": jnp.ones((2,), jnp.int32)}
    key = jax.random.key(0)
    ck = tmp_path / "ck"
    checkpoint.save(ck, 1, state, key, {"history": [[0]]})
    checkpoint.save(ck, 2, {"a": state["a"] + 1, "b": state["b"]}, key, {"history": [[0], [1]]})
    for f in (ck / "2").rglob("*"):  # damage every file of the newest checkpoint
        if f.is_file():
            f.write_bytes(b"\0garbage")
    said = []
    step, back, meta = checkpoint.restore_good(ck, state, key, log=said.append)
    assert step == 1 and np.array_equal(np.asarray(back["a"]), np.arange(3.0)) and meta["history"] == [[0]]
    assert len(said) == 1 and str(ck / "2") in said[0] and "damaged" in said[0]
    with pytest.raises(checkpoint.Mismatch, match="another seed"):
        checkpoint.restore_good(ck, state, jax.random.key(1))


def test_files_written_together_are_all_old_or_all_new(tmp_path, monkeypatch):
    a, b = tmp_path / "a.json", tmp_path / "b.csv"
    checkpoint.write_together({a: "old a\n", b: "old b\n"})
    real = os.fsync
    calls = []

    def failing_fsync(fd):  # the second staged file fails while being written
        calls.append(fd)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real(fd)

    monkeypatch.setattr(os, "fsync", failing_fsync)
    with pytest.raises(OSError):
        checkpoint.write_together({a: "new a\n", b: "new b\n"})
    assert a.read_text() == "old a\n" and b.read_text() == "old b\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.csv"]  # no temporaries left


def test_importing_the_environment_prints_nothing():
    r = subprocess.run([sys.executable, "-c", "import envs.rollout"], cwd=ROOT, capture_output=True, text=True,
                       env=dict(os.environ, JAX_PLATFORMS="cpu"), timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Failed to import warp" not in r.stdout + r.stderr


def _make_run(*args: str) -> str:
    """The command `make run ARGS...` would execute (make -n, the venv stamp taken as built)."""
    out = subprocess.run(["make", "-n", "-o", ".venv/.installed", "run", *args], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    return next(line for line in out.splitlines() if "neuromech run" in line)


def test_make_run_can_run_twice_and_its_output_is_ignored():
    assert _make_run().split("neuromech run", 1)[1].split() == ["smoke", "--overwrite"]  # smoke is replaced
    assert "--overwrite" not in _make_run("CONFIG=w_3ms_rough")  # any other result is refused, not replaced
    assert _make_run("CONFIG=w_3ms_rough", "OUT=/tmp/x").split("neuromech run", 1)[1].split() == [
        "w_3ms_rough", "--out", "/tmp/x"]
    assert "--overwrite" not in _make_run("ARGS=--resume")  # a resumed smoke run keeps its checkpoints
    ignored = subprocess.run(["git", "check-ignore", "-q", "results/smoke/best_w.json"], cwd=ROOT)
    assert ignored.returncode == 0


def test_replay_names_a_member_the_result_does_not_have(tmp_path, capsys):
    from experiments.configs import config
    cfg = config.load("smoke")
    (tmp_path / results.CONFIG_FILE).write_text(cfg.model_dump_json())
    assert cli.main(["replay", str(tmp_path), "--member", "1"]) == 2
    err = capsys.readouterr().err
    assert "--member 1" in err and "runs 1 ensemble member(s)" in err
