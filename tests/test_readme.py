"""The README's commands run as written, `neuromech --help` answers without importing JAX, and the words a
finished run prints.

Every line of the README's shell code blocks (``` or ```sh; ```text shows output, ```python is run by
tests/test_api.py) is one of: a `neuromech` command cheap enough to run here (run, exit status 0), a
`make run ...` (expanded with `make -n` and its `neuromech run` line parsed and its config loaded: the
run itself is minutes to hours), or a line in SKIP with the reason it is not run. A README line in none
of these fails the test, and so does a SKIP entry that no README line matches.
"""
from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent  # the virtual environment's bin/ (where `neuromech` is installed)

# (regex on the command line, why it is not run here)
SKIP = (
    (r"^make run$", "the smoke search itself (2 minutes); tests/test_cli.py runs it for 2 generations, resumes "
                    "and replays it, and the Makefile line is checked with `make -n` below"),
    (r"^make test$", "the whole suite, of which this test is part"),
    (r"^make video-deps$", "installs system packages (apt-get)"),
    (r"^source \.venv/bin/activate$", "this test runs with the virtual environment's bin/ first on PATH"),
    (r"^neuromech (plot|replay|export) results/smoke\b", "needs the result of `make run` (2 minutes); "
                                                         "tests/test_plots.py, test_cli.py, test_export.py run "
                                                         "these commands on short results"),
    (r"^source experiments/device_setup\.sh$", "a GPU machine with carried wheels"),
    (r"^neuromech run CONFIG ", "a GPU machine; CONFIG stands for a config name"),
    (r"^BENCH=0 .*gpu_session\.sh$", "a GPU machine, minutes of device time"),
)
CHEAP_TIMEOUT_S = 120


def readme_commands(text: str) -> list[str]:
    """The command lines of the shell code blocks of a Markdown text (comments and blank lines dropped)."""
    out, block = [], None
    for line in text.splitlines():
        m = re.match(r"^```(\w*)\s*$", line)
        if m and block is None:
            block = m.group(1)
            continue
        if line.startswith("```") and block is not None:
            block = None
            continue
        if block in ("", "sh", "bash", "shell"):
            cmd = line.split(" #")[0].strip() if not line.lstrip().startswith("#") else ""
            if cmd:
                out.append(cmd)
    return out


def test_readme_commands_are_found():
    """The parser sees the blocks it should: the first-result block and the GPU block."""
    cmds = readme_commands((ROOT / "README.md").read_text())
    assert cmds[0] == "make run" and "neuromech --help" in cmds and "neuromech list" in cmds
    assert any(c.startswith("neuromech run CONFIG") for c in cmds)
    assert readme_commands("```text\nJ = 5\n```\n```python\nx = 1\n```\n```\na  # b\n# c\n```\n") == ["a"]


def _env() -> dict:
    return dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", JAX_PLATFORMS="cpu")


def _check_make_run(cmd: str) -> None:
    """`make run ...` expands to one `neuromech run` line whose flags parse and whose config loads."""
    from experiments import cli
    from experiments.configs import config
    r = subprocess.run(["make", "-n", *shlex.split(cmd)[1:]], cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, f"{cmd}: {r.stderr}"
    lines = [ln for ln in r.stdout.splitlines() if "neuromech run" in ln]
    assert len(lines) == 1, f"{cmd}: make -n printed {r.stdout!r}"
    argv = shlex.split(lines[0].split("neuromech", 1)[1])
    args = cli.parser().parse_args(argv)  # exits (SystemExit) on a flag `neuromech run` does not have
    assert args.cmd == "run" and config.load(args.config).name


def test_readme_commands_run_as_written():
    cmds = readme_commands((ROOT / "README.md").read_text())
    used, ran = set(), []
    for cmd in cmds:
        skip = [k for k, (pat, _) in enumerate(SKIP) if re.search(pat, cmd)]
        if skip:
            used.update(skip)
        elif cmd.startswith("make run"):
            _check_make_run(cmd)
            ran.append(cmd)
        elif cmd.startswith("neuromech "):
            r = subprocess.run(cmd, shell=True, cwd=ROOT, env=_env(), capture_output=True, text=True,
                               timeout=CHEAP_TIMEOUT_S)
            assert r.returncode == 0, f"README command `{cmd}` exited {r.returncode}: {r.stderr[-2000:]}"
            assert r.stdout.strip(), f"README command `{cmd}` printed nothing"
            ran.append(cmd)
        else:
            pytest.fail(f"README command `{cmd}` is neither run by this test nor in its SKIP list (add it, with "
                        "the reason it is not run)")
    stale = [SKIP[k][0] for k in range(len(SKIP)) if k not in used]
    assert not stale, f"SKIP entries that no README command matches (remove them): {stale}"
    assert {"neuromech --help", "neuromech list"} <= set(ran)


def test_help_answers_without_importing_jax():
    """`neuromech --help` and every subcommand's --help: the parser alone, no JAX, MuJoCo or runs."""
    code = ("import sys; from experiments import cli; p = cli.parser(); "
            "names = list(p._subparsers._group_actions[0].choices); "
            "heavy = [m for m in ('jax', 'mujoco', 'experiments.runs.run', 'experiments.configs.config') if m in sys.modules]; "
            "print(','.join(names)); sys.exit(1 if heavy else 0)")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, f"heavy modules imported by building the parser: {r.stdout} {r.stderr}"
    assert {"run", "replay", "plot", "list", "export"} <= set(r.stdout.strip().split(","))
    for args in (["--help"], ["run", "--help"], ["export", "--help"]):
        r = subprocess.run([sys.executable, "-X", "importtime", "-m", "experiments.cli", *args], cwd=ROOT,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0 and "usage: neuromech" in r.stdout, r.stderr[-2000:]
        imported = {ln.split("|")[-1].strip() for ln in r.stderr.splitlines() if ln.startswith("import time:")}
        assert not imported & {"jax", "mujoco", "experiments.runs.run", "experiments.configs.config"}, args


# ---------------------------------------------------------------- what a finished run prints
def _result(tmp_path: Path, fallen: bool) -> Path:
    """A result folder of the smoke config with a stored best's measures (no simulation)."""
    from experiments.configs import config
    from experiments.store import results
    cfg = config.load("smoke").resolved(ROOT)
    out = tmp_path / "res"
    out.mkdir(parents=True)
    results.write_config(out, cfg)
    m = {"fallen": fallen, "x_fall": 4.25 if fallen else 8.8, "t_ds": 0.0, "v_avg": [2.99], "n_steps": 13,
         "step_len_mean": [0.84], "cost_of_transport": 4.88, "grf_peak": 4.5, "d_steady": 0.2}
    br, J = ("fall", 3000 - 4.25) if fallen else ("steady", 5.88)
    (out / results.MEASURES_FILE).write_text(json.dumps(
        {"generation": 8, "searches": [{"best_J": J, "branch": br, "scenarios": {"v3.00": m}}]}))
    return out


def test_summary_says_speed_steps_fall_and_what_j_is(tmp_path):
    from experiments.store import summary
    text = "\n".join(summary.lines(_result(tmp_path, fallen=False)))
    assert "J = 5.88, branch 'steady': a steady run" in text
    assert "ran 2.99 m/s over 1-3 s (target 3.00 m/s), 13 steps of 0.84 m, did not fall (8.8 m run)" in text
    assert "cost of transport 4.88 J/(kg m)" in text and "peak ground force 4.5 body weights" in text
    assert "lower is better" in text and "2500-3000 a fall" in text
    res = str(tmp_path / "res")
    for nxt in (f"neuromech plot {res}", f"neuromech replay {res} --video {res}/run.mp4",
                f"neuromech export {res} --format opensim"):
        assert nxt in text
    fell = "\n".join(summary.lines(_result(tmp_path / "b", fallen=True)))
    assert "FELL after 4.2 m" in fell and "branch 'fall': fell (Eq. 2d: J = 3000 - the metres run" in fell


def test_summary_of_a_folder_without_a_result_names_the_file(tmp_path):
    from experiments.store import summary
    with pytest.raises(ValueError, match=str(tmp_path)):
        summary.lines(tmp_path)


def test_a_finished_run_prints_its_summary_and_a_stopped_one_does_not(tmp_path, monkeypatch, capsys):
    """`neuromech run` ends with the summary of the folder it wrote (here the run itself is a stand-in)."""
    from experiments import cli
    from experiments.runs import run
    res = _result(tmp_path, fallen=False)
    status = []
    monkeypatch.setattr(run, "run", lambda args: status[0] if status else 0)
    assert cli.main(["run", "smoke", "--out", str(res)]) == 0
    out = capsys.readouterr().out
    assert "smoke: what the search found" in out and "did not fall" in out and f"neuromech plot {res}" in out
    status.append(run.EXIT_STOPPED)
    assert cli.main(["run", "smoke", "--out", str(res)]) == run.EXIT_STOPPED
    assert capsys.readouterr().out == ""
