"""Paper-style figures of a result folder (Song & Geyer 2015, Figs. 3-6) and the recorded trajectory.

    neuromech plot RESULT [--figs 3,4,5,6] [--record | --no-record] [--t-sim S] [--stride N]

Figures land next to the result: `RESULT/fig3.png`, `fig3.svg`, ... (docs/figures.md).

  Fig. 3  gait cycle of the right leg (trunk lean, hip / knee / ankle angles, joint torques, vertical
          ground force), mean +- sd over the cycles inside each rollout's last v_avg window.
  Fig. 4  (a) commanded vs actual speed, (b) step length vs actual speed. A w result: its
          `sweep.json` + `best_measures.json` (no simulation). A K or dc result: the K policy run at
          constant commands (`RESULT/kcurve.json`, recorded on first use; with the stored speed map
          too, if any), beside the w results its K was fitted to (its config's init.w_sweep).
  Fig. 5  speed over time through a speed change (rollouts with 2 target segments): v_step, v_tgt.
  Fig. 6  tracking (rollouts with 3 or more target segments): v_step vs v_tgt.

Figs. 3, 5 and 6 read `RESULT/trajectory.npz`, written by `experiments.runs.recording.record_result` (it re-simulates the stored
best once with `envs.rollout.record`). A figure whose data the result does not have is skipped with a
message, never an error.

Each figure family is its own module: `experiments.figures.fig3` (with the gait-cycle analysis of
`experiments.figures.gait_cycles` and the human curves), `experiments.figures.fig4`, `experiments.figures.speed`
(Figs. 5 and 6). This one picks the figures of a result and saves them.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

from experiments.runs import recording
from experiments.store import results
from experiments.figures.common import save
from experiments.figures.fig3 import fig3, fig3_measures
from experiments.figures.fig4 import fig4
from experiments.figures.speed import fig5, fig6
from experiments.progress import Progress, say
from optim import checkpoint

FIGS = (3, 4, 5, 6)


def plot_result(result: str | Path, figs: Sequence[int] = FIGS, record: bool | None = None,
                t_sim: float | None = None, stride: int = recording.DEFAULT_STRIDE,
                progress: Progress = say, out_dir: str | Path | None = None,
                speedmap: str | Path | bool | None = None) -> dict[int, list[Path]]:
    """Make the requested figures of a result folder; {figure number: files written} (skipped ones absent).

    out_dir: where the figures (and a new recording, and Fig. 4's K curve) go; default the result folder
    itself. speedmap: the speed map f of Fig. 4's K ∘ f (a speedmap.json; None: RESULT/speedmap.json if
    present; False: none). t_sim: the recording's length, and the K curve's (its settle scaled alike)."""
    res = results.result_dir(result)
    if not res.exists():
        raise FileNotFoundError(f"{res} does not exist")
    dest = res if out_dir is None else Path(out_dir)
    dest.mkdir(parents=True, exist_ok=True)
    save_to = None if out_dir is None else dest / results.TRAJ_FILE
    if not (res / "config.resolved.json").is_file() and not (res / results.TRAJ_FILE).is_file():
        raise FileNotFoundError(f"{res} holds no config.resolved.json (not a result folder of `neuromech run`)")
    bad = [f for f in figs if f not in FIGS]
    if bad:
        raise ValueError(f"unknown figure(s) {bad}; choose from {list(FIGS)}")
    out: dict[int, list[Path]] = {}
    if 4 in figs:
        f = fig4(res, progress, record=record, speedmap=speedmap,
                 kcurve=None if out_dir is None else dest / results.KCURVE_FILE, t_sim=t_sim)
        if f is not None:
            out[4] = save(f, dest, "fig4")
    need = [n for n in figs if n in (3, 5, 6)]
    if need:
        if (res / "config.resolved.json").is_file():
            d = recording.trajectory_for(res, record=record, t_sim=t_sim, stride=stride, progress=progress, save_to=save_to)
        else:
            d = results.load_trajectory(res / results.TRAJ_FILE)
        if d is None:
            progress(f"figs {need}: skipped, no {results.TRAJ_FILE} (run without --no-record to record one)")
        else:
            for n, fn in ((3, fig3), (5, fig5), (6, fig6)):
                if n in need:
                    f = fn(d, progress)
                    if f is not None:
                        out[n] = save(f, dest, f"fig{n}")
            if 3 in out:
                table = fig3_measures(d)
                if table is not None:
                    checkpoint.write_atomic(dest / "fig3_measures.md", table + "\n")
                    out[3].append(dest / "fig3_measures.md")
    for n, paths in sorted(out.items()):
        progress(f"fig{n}: wrote {', '.join(str(p) for p in paths)}")
    return out


def cli_plot(args) -> int:
    """`neuromech plot` (arguments from experiments.cli)."""
    try:
        figs = [int(x) for x in str(args.figs).split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--figs takes numbers from {list(FIGS)} separated by commas, got {args.figs!r}")
    record = True if args.record else (False if args.no_record else None)
    from experiments.runs import replay
    # before it simulates: what, how long
    for line in replay.plot_plan(args.result, figs, record, args.t_sim, out=args.out, speedmap=args.speedmap):
        say(line)
    out = plot_result(args.result, figs, record=record, t_sim=args.t_sim, stride=args.stride, out_dir=args.out,
                      speedmap=args.speedmap)
    if not out:
        say("no figure could be made from this result")
    return 0
