"""The `neuromech robustness`, `speedmap` and `accel` commands (docs/beyond.md):

    neuromech robustness RESULT [--speeds 2.4,3.0,3.9] [--seeds 1000-1009] [--t-sim S] [--speedmap PATH|none]
                                [--dc PATH] [--no-dc] [--conditions unseen_rough,flat,half_dt]
    neuromech speedmap RESULT [--targets 2.4:3.9:0.1] [--tol 0.05] [--max-evals 5] [--t-sim S]
                              [--refine-generations N]
    neuromech accel RESULT [RESULT ...]

The argparse types report a bad range as a usage error naming the flag. Only parsing and printing
live here; the work is in `experiments.robustness.trials`, `experiments.robustness.report`,
`experiments.runs.policies` and `optim.speedmap`.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from experiments.progress import say
from experiments.robustness.report import CONDITIONS, SETTLE, T_SIM, markdown, speed_change_rows, speed_change_table


STEPS = ("fused", "jax")  # as experiments.configs.config.STEPS, without importing it for --help
STEP_HELP = ("the implementation of the step: fused (default: the numba kernel, the same plant and faster on a CPU, "
             "where the result's plant allows it: planar skeleton, one plant step per dt, no sensor noise; the JAX "
             "step elsewhere) or jax (the definition; docs/model.md, Implementations)")


def _floats(s: str) -> list[float]:
    """Speeds (m/s), '2.4,3.0' or '2.4:3.9:0.1' (start:stop:step, inclusive); an argparse type, so a bad
    value is reported as `argument --speeds: ...`."""
    try:
        if ":" in s:
            parts = s.split(":")
            if len(parts) != 3:
                raise ValueError
            a, b, st = (float(x) for x in parts)
            if not st > 0 or b < a:
                raise argparse.ArgumentTypeError(f"{s!r}: need start <= stop and step > 0 in start:stop:step")
            n = (b - a) / st + 1e-9
            if not n < 1000:
                raise argparse.ArgumentTypeError(f"{s!r}: at most 1000 speeds (a finite stop, a larger step)")
            out = [round(a + k * st, 6) for k in range(int(math.floor(n)) + 1)]
        else:
            out = [float(x) for x in s.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r}: give speeds as '2.4,3.0' or start:stop:step '2.4:3.9:0.1'") from None
    if not out or not all(0.0 < v < 10.0 for v in out):
        raise argparse.ArgumentTypeError(f"{s!r}: speeds must lie in (0, 10) m/s, at least one")
    return out


def _ints(s: str) -> list[int]:
    """Terrain seeds, '1000-1009' (inclusive) or '1000,1003'; an argparse type."""
    try:
        if "-" in s and "," not in s:
            a, b = (int(x) for x in s.split("-"))
            out = list(range(a, b + 1))
        else:
            out = [int(x) for x in s.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r}: give seeds as 'first-last' (first <= last) or 'a,b,c', "
                                         "each >= 0") from None
    if not out or min(out) < 0:
        raise argparse.ArgumentTypeError(f"{s!r}: give seeds as 'first-last' (first <= last) or 'a,b,c', each >= 0")
    return out


def _at_least(lo: int):
    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{s!r} is not an int") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got {s}")
        return v
    return parse


def _positive(kind):
    def parse(s: str):
        try:
            v = kind(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{s!r} is not a {kind.__name__}") from None
        if not v > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {s}")
        return v
    return parse


def _on_step(cfg, step: str):
    """A stored config on the implementation `step` where its plant allows it (`experiments.configs.config.on_step`)."""
    from experiments.configs import config as config_mod
    return config_mod.validate(config_mod.on_step(cfg.model_dump(mode="json"), step), f"{cfg.name} on {step}")


def cmd_robustness(args) -> int:
    if args.conditions is None:
        from experiments.robustness.trials import CHANGE_ONLY
        args.conditions = ",".join(CONDITIONS + (CHANGE_ONLY if args.change else ()))
    if args.isas:
        from experiments.robustness import isa
        bad = [i for i in args.isas if i not in isa.ISAS]
        if bad:
            raise SystemExit(f"neuromech robustness: --isas {','.join(bad)}: not one of {','.join(isa.ISAS)}")
        out = Path(args.out) if args.out else Path(args.result)
        files = isa.run_isas(args, args.isas, out)
        say(f"[robustness] wrote {', '.join(str(f) for f in files)}")
        return 0
    names = [c.strip() for c in args.conditions.split(",")]
    from experiments.store import provenance, results
    res = results.result_dir(args.result)  # the plant it re-simulates on, and whether it is the result's own
    say(provenance.statement(res, _on_step(results.read_config(res), args.step), "robustness runs"))
    if args.change:
        from experiments.robustness import change as rc
        report, files = rc.run_change(args.result, seeds=args.seeds, condition_names=names, out=args.out, log=say,
                                      step=args.step)
        print(rc.markdown(report))
        say(f"[robustness] wrote {', '.join(str(f) for f in files)}")
        return 0
    from experiments.robustness.trials import run_result
    sm = False if args.speedmap == "none" else args.speedmap
    report, files = run_result(args.result, speeds=args.speeds, seeds=args.seeds, t_sim=args.t_sim,
                               settle=args.settle,
                               condition_names=names, speedmap=sm,
                               dc=args.dc, use_dc=not args.no_dc, out=args.out, log=say, step=args.step)
    print(markdown(report))
    say(f"[robustness] wrote {', '.join(str(f) for f in files)}")
    return 0


def cmd_speedmap(args) -> int:
    from experiments.configs import config as config_mod
    from experiments.runs import policies
    from optim import checkpoint
    from optim import speedmap as sm

    from experiments.store import results
    res = results.result_dir(args.result)
    out = Path(args.out) if args.out else res
    targets = args.targets
    if args.refine_generations:  # the refinement's config is checked before hours of calibration, not after
        policies.refine_config(policies.load_policy(res, speedmap=False, use_dc=False).cfg,
                               args.hold_speeds or policies.HOLD_SPEEDS, population=args.refine_population,
                               generations=args.refine_generations)
    terrain, seeds = "flat", (0,)
    if args.terrain == "result":  # the course the result was searched on (first seed)
        c = policies.load_policy(res, speedmap=False, use_dc=False).cfg
        terrain, seeds = c.terrain.kind, tuple(c.terrain.seeds[:1])
    from experiments.store import provenance, results
    here = _on_step(results.read_config(res), args.step)  # the plant the calibration runs on
    say(provenance.statement(res, here, "speedmap runs"))
    ev, fp = policies.env_speed_evaluator(res, targets, t_sim=args.t_sim, settle=args.settle, terrain=terrain,
                                          seeds=seeds, use_dc=args.use_dc, accept=args.accept, log=say,
                                          step=args.step)
    f0 = sm.load(args.f0) if args.f0 else None
    cal = sm.calibrate(ev, targets, tol=args.tol, max_evals=args.max_evals, f0=f0, log=say)
    meta = {"result": str(res), "converged": cal.converged, "tol": cal.tol, "terrain": terrain, "seeds": list(seeds),
            "step": config_mod.step_of({"backend": here.backend}),
            "accept": args.accept, "f0": args.f0,
            "max_abs_error": cal.iterations[cal.best].max_abs_error, "t_sim": args.t_sim, "settle": args.settle}
    # only a converged map becomes RESULT/speedmap.json, which robustness picks up by default
    path = out / ("speedmap.json" if cal.converged else "speedmap_unconverged.json")
    sm.save(path, cal.smap, meta)
    checkpoint.write_json(out / "speedmap_calibration.json", cal.as_dict())
    say(f"[speedmap] {'converged' if cal.converged else 'NOT converged'}: max |actual - target| = "
         f"{cal.iterations[cal.best].max_abs_error:.4f} m/s; wrote {path}")
    if args.refine_generations:
        holds = args.hold_speeds or policies.HOLD_SPEEDS
        meta = policies.refine(res, out / "refined", speedmap=path, generations=args.refine_generations,
                               population=args.refine_population, hold_speeds=holds, log=say)
        say(f"[speedmap] refined K + f: {meta}; wrote {out / 'refined'}")
    return 0 if cal.converged else 1


def cmd_accel(args) -> int:
    from experiments.store import provenance, results
    rows = [r for res in args.results for r in speed_change_rows(res)]  # (reads each config strictly)
    for res in args.results:  # what the table comes from: stored measures, and the plant they were found on
        say(provenance.stored_statement(results.result_dir(res)))
    print(speed_change_table(rows))
    return 0


def add_commands(sub) -> None:
    """Register `robustness`, `speedmap` and `accel` on the `neuromech` subparsers."""
    r = sub.add_parser("robustness", help="final policy on unseen terrain, flat ground and dt/2 (docs/beyond.md)")
    r.add_argument("result", help="a result folder (one-speed w, K or dc)")
    r.add_argument("--speeds", type=_floats, help="commanded speeds, '2.4,3.0' or '2.4:3.9:0.3' (default: w: its v_tgt; "
                                    "K, dc: 2.4:3.9:0.3)")
    r.add_argument("--seeds", type=_ints, default="1000-1009", help="unseen terrain seeds, '1000-1009' or '1000,1005'")
    r.add_argument("--conditions", help=f"subset of {','.join(CONDITIONS)} (default: all), with --change also "
                                        "switch_phase,half_dt_switch_phase")
    r.add_argument("--t-sim", type=_positive(float), default=T_SIM, help=f"rollout length, s (default {T_SIM:g})")
    r.add_argument("--settle", type=float, default=SETTLE, help=f"v_avg window start, s (default {SETTLE:g})")
    r.add_argument("--speedmap", help="a speed map JSON, or 'none' (default: RESULT/speedmap.json if present)")
    r.add_argument("--dc", help="a best_dc.json to add to a K result")
    r.add_argument("--no-dc", action="store_true", help="leave a dc result's Δc out")
    r.add_argument("--out", help="output folder (default: the result folder)")
    r.add_argument("--change", action="store_true",
                   help="a K, dc or push result on its own speed-change schedules instead of constant speeds "
                        "(writes robustness_change.json/.md; --speeds, --t-sim, --settle, --speedmap, --dc do not apply)")
    r.add_argument("--isas", type=lambda t: [x.strip() for x in t.split(",") if x.strip()],
                   help="run the conditions once per XLA:CPU ISA in child processes, e.g. SSE4_2,AVX,AVX2, on the "
                        "JAX step (the ISA is XLA's; writes robustness_isa.json/.md)")
    r.add_argument("--step", choices=STEPS, default="fused", help=STEP_HELP)
    r.set_defaults(func=cmd_robustness)
    s = sub.add_parser("speedmap", help="fit the monotone speed map f of w = K [1, f(v_tgt)] (docs/beyond.md)")
    s.add_argument("result", help="a K or dc result folder")
    s.add_argument("--targets", type=_floats, default="2.4:3.9:0.1", help="wanted speeds (default 2.4:3.9:0.1)")
    s.add_argument("--tol", type=_positive(float), default=0.05, help="m/s (default 0.05)")
    s.add_argument("--max-evals", type=_positive(int), default=5, help="evaluations of the policy (default 5)")
    s.add_argument("--t-sim", type=_positive(float), default=T_SIM)
    s.add_argument("--settle", type=float, default=SETTLE)
    s.add_argument("--accept", choices=("steady", "running"), default="steady",
                   help="which rollouts give a speed: steady (Eq. 2 success/steady, default) or running "
                        "(also non-steady: upright, no double stance)")
    s.add_argument("--f0", help="start the calibration from this speed map JSON (default: the identity), e.g. "
                                "the refined RESULT/speedmap.json of --refine-generations")
    s.add_argument("--use-dc", action="store_true", help="keep a dc result's Δc in the calibration rollouts")
    s.add_argument("--terrain", choices=("flat", "result"), default="flat",
                   help="calibrate on flat ground (default) or on the result's own course (its first seed)")
    s.add_argument("--refine-generations", type=_at_least(0), default=0,
                   help="then CMA-ES over K and f together for N generations (writes OUT/refined/)")
    s.add_argument("--refine-population", type=_at_least(4), default=16)
    s.add_argument("--hold-speeds", type=_floats, help="constant-speed schedules the refinement also scores (default 2.4:3.9:0.3)")
    s.add_argument("--out", help="output folder (default: the result folder)")
    s.add_argument("--step", choices=STEPS, default="fused", help=STEP_HELP)
    s.set_defaults(func=cmd_speedmap)
    a = sub.add_parser("accel", help="Table I average accelerations of K / dc / push results (no simulation)")
    a.add_argument("results", nargs="+", help="result folders")
    a.set_defaults(func=cmd_accel)
