"""Re-evaluate a stored result at its search's batch layout and print its measures (`neuromech replay`)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments.runs import runner
from experiments.store import provenance, results
from experiments.runs.run import eval_population
from optim import costs
from optim.search import evaluate_point


def replay(result: str | Path, member: int | None = None) -> list[str]:
    """The replay report of a result folder (or a file in it): first the plant it replays on and whether that
    is the result's own (`experiments.store.provenance.statement`), then one line per search with J (over the whole
    ensemble of `[robust]`, as the search scored it), its branch and the stored best J, then one line per
    scenario with its measures; member: show only that ensemble member's scenarios.

    ValueError when the folder does not exist or is not a result folder (naming the file), or when the
    result has no such member."""
    res_dir = results.result_dir(result)
    cfg = results.read_config(res_dir)
    if member is not None and not 0 <= member < cfg.n_members:
        raise ValueError(f"--member {member}: {res_dir} runs {cfg.n_members} ensemble member(s) per scenario "
                         f"(0 .. {cfg.n_members - 1})")
    cols = runner.build_columns(cfg)
    problem = runner.build_problem(cfg, runner.result_maps(cfg, res_dir)).check(cols)
    J, b, m = evaluate_point(problem, cols, np.zeros((problem.n_search, problem.n_z), np.float32),
                             eval_population(cfg))  # the scoring batch's layout: the stored J exactly
    stored = results.read_measures(res_dir)
    lab = runner.labels(cfg)
    lines = [provenance.statement(res_dir, cfg, "replays")]
    for i in range(problem.n_search):
        was = stored.get("searches", [{}] * problem.n_search)[i].get("best_J") if stored else None
        head = f"search {i}" + (f" (v_tgt {cfg.speeds[i]:.2f} m/s)" if cfg.search == "w"
                                else f" ({cfg.search_label(i)})" if cfg.search_label(i) else "")
        lines.append(f"{head}: J = {float(J[i]):.6g} [{costs.BRANCH_NAMES[int(b[i])]}]"
                     + (f", stored best J = {was:.6g}" if was is not None else ""))
        for j, name in enumerate(lab[i]):
            if member is not None and j % cfg.n_members != member:
                continue
            lines.append(f"  {name}: " + ", ".join(f"{k} = {v}" for k, v in results.measures_dict(m, i, j).items()))
    return lines


# ---------------------------------------------------------------- what `neuromech plot` will simulate
# a recording's rough cost on a 2-core CPU: compile, then per recorded step of the whole batch. Measured
# 2026-12-22 (2-core x86-64 CPU shared with other jobs): one 4 s rollout of results/paper/staging, 8000
# steps, 60 s compile included; the batch of several rollouts costs less than their sum
COMPILE_S = 30.0
STEP_S = 3.7e-3  # s per step of one rollout
STEP_S_MORE = 0.4e-3  # s per step for each further rollout in the batch


def recording_estimate_s(n_rollouts: int, n_steps: int) -> float:
    """Rough wall time (s) of recording n_rollouts rollouts of n_steps steps at once on a 2-core CPU."""
    return COMPILE_S + n_steps * (STEP_S + STEP_S_MORE * max(0, n_rollouts - 1))


def plot_plan(result: str | Path, figs, record: bool | None, t_sim: float | None = None,
              out: str | Path | None = None, speedmap: str | Path | None = None) -> list[str]:
    """What `neuromech plot` will do before it does it: the plant it simulates on (and whether it is the
    result's own), and, for each part it will simulate, what and roughly how long; for a stored recording
    it reads instead, the plant it was recorded on (when the recording says)."""
    from experiments.configs import config as config_mod
    from experiments.runs import recording

    res = results.result_dir(result)
    if not (res / results.CONFIG_FILE).is_file():
        return []
    cfg = results.read_config(res)
    if t_sim is not None:
        cfg = config_mod.override(cfg, t_sim=t_sim)
    todo, read = [], []
    traj = Path(out) / results.TRAJ_FILE if out is not None and (Path(out) / results.TRAJ_FILE).is_file() \
        else res / results.TRAJ_FILE  # what `plot_result` reads (`recording.trajectory_for`)
    if any(f in figs for f in (3, 5, 6)) and record is False and traj.is_file():
        read.append(traj)
    if any(f in figs for f in (3, 5, 6)) and record is not False:
        stale = True
        if record is None and traj.is_file():
            meta = results.meta_of(results.load_trajectory(traj))
            stale = not ((meta.get("source_hash") in (None, recording.source_hash(res)))
                         and meta.get("version") in recording.FRESH_VERSIONS
                         and (t_sim is None or abs(float(meta.get("t_sim", -1)) - t_sim) < 1e-9))
        if not stale:
            read.append(traj)
        else:
            n = len(recording.pick(cfg, None, None))
            todo.append(f"figs 3/5/6: will record {n} rollout(s) of {cfg.t_sim:g} s ({cfg.n_steps} steps), roughly "
                        f"{recording_estimate_s(n, cfg.n_steps):.0f} s on a 2-core CPU (compile included)")
    if 4 in figs and cfg.search != "w" and record is not False:
        kc = (res if out is None else Path(out)) / results.KCURVE_FILE
        if not (record is None and recording.kcurve_fresh(kc, res, speedmap, t_sim)):
            n = len(recording.KCURVE_SPEEDS)
            t = recording.kcurve_time(t_sim)[0]
            todo.append(f"fig 4: will run the K policy at {n} constant commands ({t:g} s each), roughly "
                        f"{recording_estimate_s(n, round(t / cfg.dt)):.0f} s on a 2-core CPU")
    lines = [provenance.statement(res, cfg, "plot simulates"), *todo] if todo else []
    for t in read:  # a stored recording: the plant it was made on, when the recording says
        plant = results.meta_of(results.load_trajectory(t)).get("plant")
        lines.append(f"figs from the stored {provenance.to_stored(t)} (nothing simulated for them): "
                     + (f"recorded on {provenance.describe(plant)}" if plant else "its plant is not recorded in it"))
    return lines
