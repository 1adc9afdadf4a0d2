"""One search end to end: config -> result folder, checkpointed and resumable (`neuromech run`).

What it writes is `experiments.store.results`; what it searches is `experiments.runs.runner`; how it searches is
`optim.search`. Progress goes to stderr: a line per generation (a rich progress bar above them on a
terminal), and a note while the first generation compiles.
"""
from __future__ import annotations

import json
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from experiments.configs import config as config_mod
from experiments.progress import say
from experiments.runs import runner
from experiments.store import pinning, provenance, results
from optim import checkpoint, sharding
from optim.search import Search, evaluate_point

# keys that may differ between a checkpointed run and its --resume
RESUMABLE_CHANGES = ("generations", "description", "checkpoint_every", "keep_checkpoints")
EXIT_STOPPED = 3  # `run --max-minutes` stopped before the last generation (checkpointed; --resume continues)
EXIT_USAGE = 2


@dataclass(frozen=True)
class RunArgs:
    """What `neuromech run` was asked (the parsed command line)."""

    config: str
    out: str | None = None
    resume: bool = False
    overwrite: bool = False
    generations: int | None = None
    population: int | None = None
    backend: str | None = None  # override: "mjx", "planar" or "fused"
    devices: int | None = None
    max_minutes: float | None = None


class UsageError(Exception):
    """A run refused before it starts (exit status 2), with the message to show."""


def fmt_time(s: float) -> str:
    s = max(0.0, float(s))
    if s < 60:
        return f"{s:.0f}s"
    if s < 3600:
        return f"{int(s // 60)}m{int(s % 60):02d}s"
    return f"{int(s // 3600)}h{int(s % 3600 // 60):02d}m"


def eval_population(cfg) -> int:
    """Candidates per search in the batch that scored a result: the population, or 1 for an
    evaluation-only config (generations = 0). Replay uses it to reproduce the stored J bit for bit."""
    return cfg.population if cfg.generations > 0 else 1


def _typical_generation(history: list[list]) -> float | None:
    """Median seconds between consecutive generations in stored history rows (column 7 = wall_s)."""
    walls = {int(r[0]): float(r[7]) for r in history}
    d = np.diff([walls[g] for g in sorted(walls)])
    d = d[d > 0]
    return float(np.median(d)) if d.size else None


# ---------------------------------------------------------------- before anything runs (writes nothing)
# what a run of ours may leave in its folder before its first checkpoint: a --resume may start it again
OWN_BEFORE_CHECKPOINT = {results.CONFIG_FILE, provenance.PROVENANCE_FILE, pinning.PIN_DIR}


def _check_writable(out: Path) -> None:
    """UsageError unless `out` (or, when it does not exist yet, its nearest existing parent) takes a new
    file: a real write, removed at once, not a permission guess (read-only mounts and files in the way)."""
    probe = out
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    try:
        if not probe.is_dir():
            raise NotADirectoryError(20, "Not a directory", str(probe))
        with tempfile.TemporaryDirectory(dir=probe):
            pass
    except OSError as e:
        raise UsageError(f"cannot write to {out} ({e.strerror or type(e).__name__}); choose another --out") from None


def _listing(names) -> str:
    names = sorted(names)
    return ", ".join(names[:6]) + (f", ... ({len(names)} entries)" if len(names) > 6 else "")


def check_out(out: Path, args: RunArgs, cfg) -> bool:
    """Refuse an output folder that cannot be used, writing nothing; returns whether a checkpoint is there
    to resume.

    UsageError: a folder that cannot be written; --resume with --overwrite; without --overwrite, a folder
    that holds checkpoints or a result (without --resume), any other non-empty folder that is not this
    config's own checkpointed run, or a --resume whose config differs in a key that may not change."""
    if args.resume and args.overwrite:
        raise UsageError("--resume continues a run and --overwrite replaces it; give one of them")
    _check_writable(out)
    ck = out / results.CHECKPOINTS
    have_ck = checkpoint.latest_step(ck) is not None
    if args.overwrite or not out.is_dir():
        return False
    entries = {p.name for p in out.iterdir()}
    held = results.holds_result(out)
    if have_ck and not args.resume:
        raise UsageError(f"{ck} holds checkpoints; pass --resume to continue, --overwrite to start again, "
                         "or choose another --out")
    if held and not args.resume:
        raise UsageError(f"{out} holds a result ({', '.join(held)}); pass --resume to continue it, --overwrite "
                         "to replace it, or choose another --out")
    if entries and not args.resume:
        raise UsageError(f"{out} is not empty ({_listing(entries)}) and holds no run to continue; pass --overwrite "
                         "to write into it anyway, or choose another --out")
    if args.resume and not have_ck and entries - OWN_BEFORE_CHECKPOINT:
        raise UsageError(f"--resume: {out} holds no checkpoint to continue, but other files "
                         f"({_listing(entries - OWN_BEFORE_CHECKPOINT)}); pass --overwrite to replace them, or "
                         "choose another --out")
    resolved = out / results.CONFIG_FILE
    if args.resume and resolved.is_file():
        # read strictly (a key the stored config lacks is refused, experiments.store.provenance)
        old = json.loads(results.read_config(out).model_dump_json())
        new = json.loads(cfg.model_dump_json())
        diff = sorted(k for k in set(old) | set(new) if k not in RESUMABLE_CHANGES and old.get(k) != new.get(k))
        if diff:
            raise UsageError(f"--resume: the config differs from {resolved} in {diff}; only "
                             f"{list(RESUMABLE_CHANGES)} may change")
    return have_ck


def _check_init(cfg, where: str) -> None:
    """ValueError naming the config, the [init] key and the file when a file it names is missing, damaged
    or not what the key takes (read, not copied)."""
    pinning.check(cfg, where)
    read = {"w": results.load_w, "K": lambda f: results.read_json(f, "a K policy file"),
            "dc": lambda f: results.read_json(f, "a dc file"),
            "w_sweep": lambda f: results.read_sweep(f, steady_only=False)}
    for k, reader in read.items():
        v = getattr(cfg.init, k)
        if v is not None:
            try:
                reader(v)
            except (ValueError, KeyError, TypeError) as e:
                raise ValueError(f"{where}: init.{k}: {e}") from None


def clear_previous(out: Path) -> list[str]:
    """--overwrite: remove what a previous run of ours left in `out` (checkpoints, pinned init, result and
    provenance files); other files stay. Returns the names removed."""
    gone = []
    for name in (results.CHECKPOINTS, pinning.PIN_DIR, *results.holds_result(out)):
        p = out / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
        else:
            continue
        gone.append(name)
    return gone


def _search(cfg, problem, cols, devices) -> Search:
    return Search(problem, cols, population=cfg.population, sigma0=cfg.sigma0, seed=cfg.seed,
                  algorithm=cfg.algorithm, devices=devices)


def _same_tree(a, b) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


# ---------------------------------------------------------------- progress
class _Generations:
    """A rich progress bar over generations (on a terminal) and one log line per generation."""

    def __init__(self, name: str, g0: int, G: int):
        self.console = Console(stderr=True, highlight=False, soft_wrap=True, markup=False, emoji=False)
        self.live = self.console.is_terminal
        self.name = name
        self.bar = Progress(TextColumn(f"[{name}]", markup=False), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                            console=self.console, transient=True, disable=not self.live)
        self.task = self.bar.add_task("generations", total=G, completed=g0)
        self.first = True

    def __enter__(self):
        self.bar.start()
        return self

    def __exit__(self, *exc):
        self.bar.stop()
        return False

    def compiling(self) -> None:
        self.console.print(f"[{self.name}] compiling the generation (the first one; tens of seconds on a CPU) ...")

    def done(self, g: int, line: str) -> None:
        if self.first:  # the remaining-time estimate starts after the compile
            self.bar.reset(self.task, completed=g + 1)
            self.first = False
        else:
            self.bar.update(self.task, completed=g + 1)
        self.console.print(line)


def _gen_line(name, g, G, log, wall, eta) -> str:
    br = np.sum(np.asarray(log.branches), axis=0)
    return (f"[{name}] gen {g + 1}/{G}  best {float(np.min(log.best)):.4g}  "
            f"mean {float(np.mean(log.mean)):.4g}  sigma {float(np.mean(log.sigma)):.3g}  "
            f"best-so-far {float(np.min(log.best_so_far)):.4g}  "
            f"[ok {br[0]} run {br[1]} ds {br[2]} unst {br[3]} fall {br[4]}]  "
            f"elapsed {fmt_time(wall)}  ETA {fmt_time(eta)}")


# ---------------------------------------------------------------- the run
def run(args: RunArgs) -> int:
    """`neuromech run`: returns the exit status (0 done, 3 stopped by --max-minutes).

    Everything that can refuse the run (config, output folder, [init] files, devices) is checked before
    anything is written: a refused run leaves no trace. A Ctrl-C after the first finished generation
    writes that generation's checkpoint and result files before it stops."""
    t_process = time.perf_counter()
    sharding.maybe_initialize_distributed()  # multi-host (NEUROMECH_* variables): before anything touches a device
    if args.max_minutes is not None and not args.max_minutes > 0:
        raise UsageError(f"--max-minutes must be > 0 (got {args.max_minutes})")
    if args.resume and args.overwrite:
        raise UsageError("--resume continues a run and --overwrite replaces it; give one of them")
    cfg = config_mod.load(args.config)
    cfg = config_mod.override(cfg, generations=args.generations, population=args.population,
                              backend=args.backend)
    cfg = cfg.resolved(Path.cwd())
    out = (Path(args.out) if args.out else Path("results") / cfg.name).resolve()
    ck = out / results.CHECKPOINTS
    have_ck = check_out(out, args, cfg)
    keep = bool(args.resume and have_ck)
    try:  # --devices 0 / more than are visible: refused here
        sharding.make_split(cfg.population, args.devices)
    except ValueError as e:
        raise UsageError(f"--devices {args.devices}: {e}") from None
    # the [init] files read now (a missing or truncated one is refused before the folder is touched):
    # the run's own copy when it resumes one, else the files the config names
    start_cfg = pinning.pinned(cfg, out) if keep and pinning.read_manifest(out) is not None else cfg
    _check_init(start_cfg, str(args.config))
    cols = runner.build_columns(cfg)
    problem = runner.build_problem(cfg, runner.build_maps(start_cfg)).check(cols)
    if cfg.plant_step_warning():
        say(f"[{cfg.name}] warning: {cfg.plant_step_warning()}")
    search = _search(cfg, problem, cols, args.devices)
    state = search.init()
    g0, history, elapsed0 = 0, [], 0.0
    if keep:  # a damaged newest checkpoint is set aside here (kept as <step>.damaged), nothing else changes
        g0, state, meta = checkpoint.restore_good(ck, state, search.k_run, log=say)
        history, elapsed0 = meta.get("history", []), float(meta.get("elapsed_s", 0.0))
        history = [r for r in history if int(r[0]) < g0]

    # ---- from here on the run writes
    if args.overwrite and out.is_dir():
        gone = clear_previous(out)
        if gone:
            say(f"--overwrite: removed {', '.join(gone)} from {out}")
    # the run reads its own copy of the [init] files (experiments.store.pinning): a resumed search starts
    # where it started even if the upstream result was resumed meanwhile
    pinned = runner.build_problem(cfg, runner.build_maps(pinning.pin(cfg, out, keep=keep, where=str(args.config),
                                                                     log=say))).check(cols)
    if not _same_tree(pinned.pmap, problem.pmap):  # an [init] file changed between reading and copying it
        if keep:
            raise UsageError(f"{out / pinning.PIN_DIR}: the pinned [init] copy changed while the run started")
        problem, search = pinned, _search(cfg, pinned, cols, args.devices)
        state = search.init()
    if search.split is not None:
        say(f"[{cfg.name}] {search.split.describe()}")
    if keep:
        say(f"resuming {cfg.name} from generation {g0} ({ck})")
    elif args.resume:
        say(f"--resume: no checkpoint in {ck}; starting from generation 0")
    out.mkdir(parents=True, exist_ok=True)
    results.write_config(out, cfg)
    t_start = time.perf_counter() - elapsed0
    prov = lambda g_done: provenance.record(out, cfg, generations=g_done, wall_s=time.perf_counter() - t_start,
                                            process_s=time.perf_counter() - t_process, first_generation=g0,
                                            devices=args.devices)
    checkpoint.write_atomic(out / provenance.PROVENANCE_FILE, provenance.text(prov(g0)))

    S, G = problem.n_search, cfg.generations
    if G == 0:  # evaluation only (e.g. fig6_tracking): score the initial parameters
        J, b, m = evaluate_point(problem, cols, np.zeros((S, problem.n_z), np.float32), eval_population(cfg))
        say(f"[{cfg.name}] evaluated the initial parameters: J = {np.asarray(J).tolist()}")
        results.export(out, cfg, problem.pmap, np.zeros((S, problem.n_z)), J, b, m, 0, history, prov(0))
        return 0
    if g0 >= G:
        say(f"[{cfg.name}] already at generation {g0} >= {G}; nothing to run (raise --generations)")
        return 0
    # --max-minutes: stop (checkpointed) before a generation that would end past the budget, counted from
    # the start of this process (compiles included), so a search fits a time-limited command
    budget_s = None if args.max_minutes is None else 60.0 * args.max_minutes
    gen_times: list[float] = []
    resumed_typical = _typical_generation(history)  # before this process's first (compiling) generation
    last_save_s, stopped = [0.0], []
    # the last finished generation not yet saved, as a host copy (the device state is donated to the next
    # generation): what a Ctrl-C saves
    unsaved: dict = {}

    def save(g_done: int, st) -> None:
        t0 = time.perf_counter()
        rows = [r for r in history if int(r[0]) < g_done]
        checkpoint.save(ck, g_done, st, search.k_run, {"history": rows, "elapsed_s": t0 - t_start,
                                                        "config": cfg.name}, keep=cfg.keep_checkpoints)
        st_host = jax.device_get(st)
        results.export(out, cfg, problem.pmap, st_host.best_z, st_host.best_J, st_host.best_branch,
                       st_host.best_m, g_done, rows, prov(g_done))
        last_save_s[0] = time.perf_counter() - t0

    with _Generations(cfg.name, g0, G) as progress:
        def on_generation(g, st, log, seconds):
            gen_times.append(seconds)
            wall = time.perf_counter() - t_start
            for i in range(S):
                history.append([g, i, cfg.search_label(i), float(log.best[i]), float(log.mean[i]),
                                float(log.sigma[i]), float(log.best_so_far[i]), round(wall, 3),
                                *[int(c) for c in log.branches[i]]])
            typical = (float(np.median(gen_times[1:])) if len(gen_times) > 1  # skip the compile
                       else resumed_typical if resumed_typical is not None else seconds)
            progress.done(g, _gen_line(cfg.name, g, G, log, wall, typical * (G - g - 1)))
            # the next generation and the checkpoint after it must both end inside the budget
            out_of_time = (budget_s is not None and g + 1 < G
                           and time.perf_counter() - t_process + typical + last_save_s[0] > budget_s)
            unsaved.clear()
            if (g + 1) % cfg.checkpoint_every == 0 or g + 1 == G or out_of_time:
                save(g + 1, st)
            else:
                unsaved.update(g=g + 1, st=jax.device_get(st))
            if out_of_time:
                say(f"[{cfg.name}] --max-minutes {args.max_minutes:g}: stopping after generation {g + 1} "
                    f"(checkpointed); `--resume` continues it")
                stopped.append(g + 1)
                return True
            return False

        progress.compiling()
        try:
            search.run(state, g0, G, on_generation)
        except KeyboardInterrupt:
            if unsaved:
                say(f"[{cfg.name}] interrupted: saving generation {unsaved['g']} (checkpoint, best and history) ...")
                save(unsaved["g"], unsaved["st"])
            elif checkpoint.latest_step(ck) is None:
                say(f"[{cfg.name}] interrupted before the first generation finished; nothing to keep but the "
                    f"config (a --resume starts it again)")
            raise
    if stopped:
        say(f"[{cfg.name}] stopped at generation {stopped[0]} of {G} (exit status {EXIT_STOPPED}); results so far "
            f"in {out}")
        return EXIT_STOPPED
    say(f"[{cfg.name}] done: results in {out}")
    return 0
