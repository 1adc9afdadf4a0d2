"""IPOP restarts of the CMA-ES search (Auger & Hansen 2005) for the human-gait study (docs/human_gait.md).

Restart r runs `optim.search.Search` with population pop0 * 2^r from the same start (z = 0, the config's
initial w; a new seed per restart), as evosax's `IPOPRestart` does with its default `copy_mean=False`,
until it stagnates (the best-so-far J improved by less than `tol` over the last `stall` generations, a
TolFun-like condition on our noiseless Eq. (2)) or `gens_max` generations pass. The best over all restarts
is kept. Each restart is written to `restarts.json` in the output folder with the best w so far; one cut
off by `--max-minutes` is written too (stopped "time") but runs again from its start on resume.

    python -m experiments.beyond.human_restarts CONFIG --out DIR [--restarts 3] [--pop0 P] [--stall 10]
        [--tol 0.01] [--gens-max 60] [--max-minutes M]

The search side of the study needs a budget past the committed 25 x 64 evaluations: that is a GPU run; a
CPU run at a small pop0 is a slice of it.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

RESTARTS_FILE = "restarts.json"


def stagnated(best_so_far: list[float], stall: int, tol: float) -> bool:
    """True once the best-so-far J gained less than tol over the last `stall` generations."""
    return len(best_so_far) > stall and best_so_far[-1 - stall] - best_so_far[-1] < tol


def ipop(problem, cols, *, pop0: int, sigma0: float, seed: int, restarts: int, stall: int, tol: float,
         gens_max: int, done: list[dict] | None = None, evaluate=None, deadline: float = float("inf"),
         on_restart=None) -> list[dict]:
    """Run the restarts after the `done` ones; returns every restart's record (pop, seed, generations,
    best_J, best_z list, stopped: "stall" / "gens_max" / "time"). `on_restart(record)` after each."""
    from optim.search import Search
    kw = {} if evaluate is None else dict(evaluate=evaluate)
    out = list(done or [])
    for r in range(len(out), restarts):
        pop = pop0 * 2 ** r
        s = Search(problem, cols, population=pop, sigma0=sigma0, seed=seed + 1000 * r, **kw)
        st = s.init()
        hist, why = [], "gens_max"
        for g in range(gens_max):
            st, log = s.step(st, g)
            hist.append(float(np.asarray(log.best_so_far)[0]))
            if stagnated(hist, stall, tol):
                why = "stall"
                break
            if time.time() > deadline:
                why = "time"
                break
        rec = dict(restart=r, population=pop, seed=seed + 1000 * r, generations=len(hist), best_J=hist[-1],
                   history=hist, best_z=np.asarray(st.best_z[0]).tolist(), stopped=why)
        if on_restart is not None:
            on_restart(rec)  # a restart cut by the deadline is reported too (stopped "time")
        if why == "time":
            return out  # ... but not counted as done: it runs again on resume
        out.append(rec)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--restarts", type=int, default=3)
    ap.add_argument("--pop0", type=int, help="first population (default: the config's)")
    ap.add_argument("--stall", type=int, default=10)
    ap.add_argument("--tol", type=float, default=0.01)
    ap.add_argument("--gens-max", type=int, default=60)
    ap.add_argument("--max-minutes", type=float, default=float("inf"))
    a = ap.parse_args(argv)

    from experiments.configs import config
    from experiments.runs import runner
    from neuromech import wparams
    from optim import checkpoint, maps
    cfg = config.load(a.config)
    problem, cols = runner.build(cfg)
    a.out.mkdir(parents=True, exist_ok=True)
    f = a.out / RESTARTS_FILE
    done = json.loads(f.read_text())["restarts"] if f.exists() else []
    done = [r for r in done if r["stopped"] != "time"]  # a cut restart runs again

    def save(rec):
        allr = done_now + [rec]
        best = min(allr, key=lambda x: x["best_J"])
        w = maps.unstack(problem.pmap, 0).w(np.asarray(best["best_z"], np.float32))
        wparams.save(a.out / "best_w.json", np.asarray(w), meta=dict(config=cfg.name, best_J=best["best_J"],
                                                                      restart=best["restart"]))
        checkpoint.write_atomic(f, json.dumps(dict(config=cfg.name, stall=a.stall, tol=a.tol, gens_max=a.gens_max,
                                                   restarts=allr), indent=1) + "\n")
        if rec["stopped"] != "time":
            done_now.append(rec)
        print(f"[{cfg.name}] restart {rec['restart']} pop {rec['population']}: {rec['generations']} generations, "
              f"best J {rec['best_J']:.4g} ({rec['stopped']})", flush=True)

    done_now = list(done)
    ipop(problem, cols, pop0=a.pop0 or cfg.population, sigma0=cfg.sigma0, seed=cfg.seed, restarts=a.restarts,
         stall=a.stall, tol=a.tol, gens_max=a.gens_max, done=done, on_restart=save,
         deadline=time.time() + 60.0 * a.max_minutes)


if __name__ == "__main__":
    main()
