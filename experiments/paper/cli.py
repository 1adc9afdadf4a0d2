"""The `neuromech reproduce` subcommand (parsing only; the work is `experiments.paper.reproduce`)."""
from __future__ import annotations

BUDGETS = ("smoke", "cpu", "paper")  # as experiments.paper.spec, without importing it for --help


def cmd_reproduce(args) -> int:
    from experiments.paper import reproduce
    return reproduce.reproduce(reproduce.ReproduceArgs(stage=args.stage, budget=args.budget, resume=args.resume,
                                                       out=args.out, report=args.report, doc=args.doc, step=args.step,
                                                       max_minutes=args.max_minutes))


def add_commands(sub) -> None:
    """Register `reproduce` on the `neuromech` subparsers."""
    r = sub.add_parser("reproduce", help="the paper as one pipeline: every stage of experiments/paper/pipeline.toml "
                                         "in order, or one (docs/REPRODUCTION.md)")
    r.add_argument("--stage", help="run only this stage (its inputs must exist under --out)")
    r.add_argument("--budget", choices=BUDGETS, default="paper",
                   help="smoke: tiny, end to end (a test); cpu: what fits a 2-core CPU; paper: pop 64 x 400 "
                        "(dc 8 x 400) with the early-stop rule (default)")
    r.add_argument("--step", choices=("fused", "jax"),
                   help="run the budget on this implementation of the step where a stage's plant allows it "
                        "(default: the budget's own, pipeline.toml; the paper budget's is the JAX step)")
    r.add_argument("--resume", action="store_true", help="skip finished stages, continue an unfinished one")
    r.add_argument("--out", help="the pipeline's folder (default results/paper)")
    r.add_argument("--max-minutes", type=float, help="stop (checkpointed; exit status 3) before this many minutes "
                   "of wall time have passed, e.g. inside a time-limited GPU job; --resume continues")
    r.add_argument("--report", action="store_true", help="run nothing; write docs/REPRODUCTION.md from the "
                                                         "result files under --out")
    r.add_argument("--doc", help="with --report: write here instead of docs/REPRODUCTION.md")
    r.set_defaults(func=cmd_reproduce)
