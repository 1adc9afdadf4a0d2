"""`neuromech reproduce`: the stages of `experiments/paper/pipeline.toml` in order, or one of them.

    neuromech reproduce [--stage NAME] [--budget smoke|cpu|paper] [--resume] [--step fused|jax]
                        [--out DIR] [--max-minutes M] [--report]

Each stage writes OUT/<stage>/ (default OUT = results/paper) from the folders of the stages before it.
A stage folder that exists is refused without --resume; with it, a finished stage (its stage.json at
this budget) is skipped, or refused where an input it read has changed since (an upstream stage ran again),
and an unfinished one continues from its checkpoints. A stage stopped by its
time budget, or by --max-minutes (the wall time of this command, e.g. a 10-minute GPU job), exits with
status 3 like `neuromech run --max-minutes`; `--resume` continues it.
`--report` runs nothing: it writes docs/REPRODUCTION.md from the result files under OUT.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from experiments.paper import spec, stages
from experiments.progress import say

DEFAULT_OUT = Path("results") / "paper"
EXIT_STOPPED = stages.EXIT_STOPPED


@dataclass(frozen=True)
class ReproduceArgs:
    stage: str | None = None
    budget: str = "paper"
    resume: bool = False
    out: str | None = None
    report: bool = False
    max_minutes: float | None = None  # wall time of this command (all its stages)
    step: str | None = None  # the implementation of the step for this command (default: the budget's `step`)
    doc: str | None = None  # --report: where to write (default docs/REPRODUCTION.md)
    pipeline: str | None = None  # another pipeline file (tests)


def _occupied(folder: Path) -> bool:
    return folder.is_dir() and any(folder.iterdir())


def reproduce(args: ReproduceArgs, log=say) -> int:
    """Run the requested stages (0 done, 3 stopped by a time budget); or, with report, write the report."""
    pipe = spec.load(args.pipeline or spec.PIPELINE_FILE)
    out = Path(args.out) if args.out else DEFAULT_OUT
    if args.report:
        from experiments.paper import report
        path = report.write(out, Path(args.doc) if args.doc else report.DOC, pipe)
        log(f"wrote {path}")
        return 0
    pipe.budget(args.budget)  # a bad name is refused before anything runs
    if args.step:
        pipe = pipe.on_step(args.budget, args.step)
    todo = [pipe.stage(args.stage)] if args.stage else list(pipe.stages)
    t_start = time.perf_counter()
    for st in todo:
        folder = out / st.name
        finished = stages.done(out, st, args.budget) if args.resume else None
        if finished and (changed := stages.changed_inputs(out, finished)):
            raise spec.PipelineError(
                f"stage {st.name}: finished at budget {args.budget}, but its input(s) {', '.join(changed)} changed "
                f"since it read them (sha256 in {folder / stages.STAGE_FILE}); remove {folder} to run it again")
        if finished:
            log(f"[reproduce] {st.name}: done at budget {args.budget} ({folder / stages.STAGE_FILE}); skipped")
            continue
        if _occupied(folder) and not args.resume:
            raise spec.PipelineError(f"{folder} exists; pass --resume to continue it, or choose another --out")
        start = st.budgets.get(args.budget, {}).get("start")  # this budget's own start instead of the inputs
        log(f"[reproduce] stage {st.name} ({st.item}), budget {args.budget}, " + (
            f"starting from {', '.join(start.values())}" if start else
            f"reading {', '.join(str(out / p) for p in st.inputs.values()) or 'its own config'}"))
        t0 = time.perf_counter()
        left = None if args.max_minutes is None else args.max_minutes - (t0 - t_start) / 60.0
        if left is not None and left <= 0:
            log(f"[reproduce] --max-minutes {args.max_minutes:g}: stopping before stage {st.name}; `--resume` continues")
            return EXIT_STOPPED
        rec = stages.run_stage(pipe, st, args.budget, out, args.resume, log, max_minutes=left)
        log(f"[reproduce] {st.name}: {rec['status']} in {time.perf_counter() - t0:.0f} s; {folder / stages.STAGE_FILE}")
        if rec["status"] != "done":
            log(f"[reproduce] stopped at stage {st.name} (exit status {EXIT_STOPPED}); `--resume` continues it")
            return EXIT_STOPPED
    return 0
