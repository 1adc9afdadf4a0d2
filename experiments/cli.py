"""`neuromech` command line: run a search, replay a result, list the configs.

    neuromech run CONFIG [--resume | --overwrite] [--out DIR] [--generations N] [--population N] [--devices N]
                         [--max-minutes M]
    neuromech replay RESULT [--video PATH]
    neuromech plot RESULT [--figs 3,4,5,6] [--record | --no-record] [--t-sim S] [--stride N] [--out DIR]
                          [--speedmap FILE]
    neuromech export RESULT --format c3d|opensim [--speed V] [--t-sim S] [--out DIR] [--overwrite]
    neuromech list
    neuromech results [ROOT] [--json]
    neuromech robustness RESULT | speedmap RESULT | accel RESULT...   (docs/beyond.md)
    neuromech reproduce [--stage NAME] [--budget smoke|cpu|paper] [--resume] [--out DIR] [--report]

CONFIG is a name (`smoke`) or a TOML path. Outputs go to results/<name>/ (or --out): the files of
`experiments.store.results`. A folder that holds a result is refused without --resume or --overwrite. This
module only parses: the commands are `experiments.runs.run`, `experiments.runs.replay`, `experiments.figures.plots`.
"""
from __future__ import annotations

import argparse
import os
import sys

from experiments.robustness import cli as robustness_cli
from experiments.paper import cli as paper_cli
from experiments.progress import say

# jax, mujoco and the runs are imported inside the commands that need them: `--help` and a usage error
# answer in a fraction of a second instead of after seconds of imports (tests/test_readme.py holds it)
EXIT_INTERRUPTED = 130  # the shell's status for a stop by SIGINT
# (module, class) of the errors that mean bad input: the message alone, exit status 2
USAGE_ERRORS = (("experiments.runs.run", "UsageError"), ("experiments.configs.config", "ConfigError"),
                ("experiments.paper.spec", "PipelineError"))


def _err(msg: str) -> None:
    say(f"neuromech: {msg}")


# ---------------------------------------------------------------- run
def cmd_run(args) -> int:
    from experiments.runs import run
    from experiments.store import summary
    status = run.run(run.RunArgs(config=args.config, out=args.out, resume=args.resume, overwrite=args.overwrite,
                                 generations=args.generations, population=args.population, devices=args.devices,
                                 max_minutes=args.max_minutes, backend=args.backend))
    if status == 0:  # what it found, in words, and the commands that look at it
        print("\n".join(summary.lines(summary.run_folder(args.config, args.out))), flush=True)
    return status


# ---------------------------------------------------------------- replay
def cmd_replay(args) -> int:
    from experiments.figures import video
    from experiments.runs import replay
    from experiments.store import results
    if args.video:  # the headless OpenGL backend, before the replay builds anything
        video.setup_gl()
    for line in replay.replay(args.result, args.member):
        print(line)
    if args.video:
        video.replay_video(results.result_dir(args.result), args.video)
    return 0


# ---------------------------------------------------------------- plot
def cmd_plot(args) -> int:
    from experiments.figures import plots
    return plots.cli_plot(args)


# ---------------------------------------------------------------- export
def cmd_export(args) -> int:
    from experiments.beyond import export
    export.export(args.result, args.format, out=args.out, speed=args.speed, t_sim=args.t_sim,
                  overwrite=args.overwrite, log=say)
    return 0


# ---------------------------------------------------------------- list
def cmd_list(args) -> int:
    from experiments.configs import config as config_mod
    rows = config_mod.describe()
    width = max((len(n) for n, _ in rows), default=0)
    for n, d in rows:
        print(f"{n:<{width}}  {d}")
    return 0


# ---------------------------------------------------------------- results
def cmd_results(args) -> int:
    from experiments.store import table
    print(table.as_json(args.root) if args.json else table.table(args.root))
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="neuromech", description="Song & Geyer 2015 running searches (JAX/MJX)")
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run a search from a config (name or TOML path)")
    r.add_argument("config")
    r.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in the output")
    r.add_argument("--overwrite", action="store_true", help="replace the result (and checkpoints) in the output "
                   "folder instead of refusing to")
    r.add_argument("--out", help="output folder (default results/<name>)")
    r.add_argument("--generations", type=int, help="override the config's generations")
    r.add_argument("--population", type=int, help="override the config's population")
    r.add_argument("--backend", choices=("mjx", "planar", "fused"), help="override the config's backend (the "
                   "skeleton, or the fused kernel of the planar one; the result records it)")
    r.add_argument("--max-minutes", type=float, help="stop (checkpointed, resumable; exit status 3) before this "
                   "many minutes of wall time have passed")
    r.add_argument("--devices", type=int, help="score the population on the first N devices (default: all "
                   "visible; 1 = one device; same result on any N, docs/sharding.md)")
    r.set_defaults(func=cmd_run)
    rp = sub.add_parser("replay", help="re-evaluate a stored result and print its measures")
    rp.add_argument("result", help="a result folder (or a file in it)")
    rp.add_argument("--member", type=int, help="show one member of a [robust] ensemble (0-based; the J printed "
                    "is the whole ensemble's)")
    rp.add_argument("--video", metavar="PATH", help="also render the stored best to a video (mp4; docs/figures.md)")
    rp.set_defaults(func=cmd_replay)
    pl = sub.add_parser("plot", help="paper-style Figs. 3-6 of a result (PNG + SVG in the result folder, or --out)")
    pl.add_argument("result", help="a result folder (or a file in it)")
    pl.add_argument("--figs", default="3,4,5,6", help="figure numbers, comma separated (default 3,4,5,6)")
    rec = pl.add_mutually_exclusive_group()
    rec.add_argument("--record", action="store_true", help="record trajectory.npz again even if it is current")
    rec.add_argument("--no-record", action="store_true", help="never simulate; skip figures without trajectory.npz")
    pl.add_argument("--t-sim", type=float, help="record this long (s) instead of the config's t_sim; Fig. 4's K "
                    "curve runs this long too (default 10 s, v_avg after 4 s; the settle scaled alike)")
    pl.add_argument("--stride", type=int, default=10, help="keep every N-th step when recording (default 10)")
    pl.add_argument("--out", help="write the figures (and a new recording) to this folder instead of the result folder")
    pl.add_argument("--speedmap", metavar="FILE", help="Fig. 4 of a K result: draw K with this speed map "
                    "(a speedmap.json, e.g. results/paper/speedmap/speedmap.json; default RESULT/speedmap.json)")
    pl.set_defaults(func=cmd_plot)
    ex = sub.add_parser("export", help="the recorded motion, ground forces and muscle activations as C3D or OpenSim "
                        "files (docs/export.md)")
    ex.add_argument("result", help="a result folder (or a file in it)")
    ex.add_argument("--format", required=True, choices=("c3d", "opensim"), help="c3d: one .c3d (Mokka, Visual3D); "
                    "opensim: .mot kinematics, .sto activations, GRF .mot + ExternalLoads .xml, .trc markers")
    ex.add_argument("--speed", type=float, help="target speed, m/s (default the result's; a w sweep: its nearest search)")
    ex.add_argument("--t-sim", type=float, help="record this long, s (default the config's t_sim)")
    ex.add_argument("--out", help="output folder (default RESULT/export)")
    ex.add_argument("--overwrite", action="store_true", help="replace export files that are there")
    ex.set_defaults(func=cmd_export)
    ls = sub.add_parser("list", help="the packaged configs with a one-line description")
    ls.set_defaults(func=cmd_list)
    rs = sub.add_parser("results", help="the result folders as a table: paper item or beyond, speeds, outcome, "
                        "provenance, generations, wall time (stored files only)")
    rs.add_argument("root", nargs="?", default="results", help="where to look (default results/)")
    rs.add_argument("--json", action="store_true", help="the rows as JSON")
    rs.set_defaults(func=cmd_results)
    robustness_cli.add_commands(sub)  # beyond the paper: robustness, speedmap, accel (docs/beyond.md)
    paper_cli.add_commands(sub)  # the paper as one pipeline: reproduce (docs/REPRODUCTION.md)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        _err("interrupted; the files of the last finished generation are in place and `--resume` continues "
             "from the last checkpoint")
        return EXIT_INTERRUPTED
    except Exception as e:  # noqa: BLE001  (bad input gets one line; anything else is a bug: its traceback)
        status = _bad_input(e)
        if status is None:
            raise
        return status


def _bad_input(e: Exception) -> int | None:
    """Exit status 2 after a one-line message when `e` is bad input (a refused run, an invalid config, an
    unwritable folder, a bad input file or bound, an environment gap); None for any other exception. The
    usage errors are looked up among the imported modules: a module not imported raised none."""
    usage = tuple(getattr(sys.modules[m], c) for m, c in USAGE_ERRORS if m in sys.modules)
    if isinstance(e, usage):
        _err(str(e))
    elif isinstance(e, PermissionError):
        _err(f"cannot write {e.filename}: {e.strerror}")
    elif isinstance(e, (ValueError, FileNotFoundError, NotImplementedError, ImportError)) and not os.environ.get("NEUROMECH_DEBUG"):
        _err(f"{type(e).__name__}: {e}  (NEUROMECH_DEBUG=1 shows the traceback)")
    else:
        return None
    return 2


if __name__ == "__main__":
    sys.exit(main())
