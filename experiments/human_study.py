"""Score w vectors for the human-gait study (docs/human_gait.md): the paper's Eq. (2a) J and C_E on the
committed 3.0 m/s runner's courses, beside the cadence, step length and trunk measures and the human data.

    python -m experiments.human_study W_JSON_OR_RESULT [...] [--config human_wide] [--population 1]
        [--json OUT.json]

Every w is scored on the courses of `--config` (default `human_wide`: the 3 courses of `w_3ms_rough`, 10 s,
a 10 m +-2 cm section) with every optional cost term at 0, i.e. the paper's cost, so w found under
different costs compare on one scale. A result folder stands for its best_w.json.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

HUMAN_3MS = {"step_freq": 2.804, "step_length": 1.072, "trunk_lean_deg": 12.214}  # experiments/data, 3 m/s
ZERO_TERMS = dict(cadence_weight=0.0, lean_weight=0.0, lean_sd_weight=0.0, grf_weight=0.0, limit_weight=0.0)


def _w_path(p: str) -> Path:
    q = Path(p)
    return q / "best_w.json" if q.is_dir() else q


def score(w_files: list[str], config: str = "human_wide", population: int = 1) -> list[dict]:
    """One row per w file: J (paper Eq. (2), summed over the courses as the search scores it), branch, and
    per-course means of C_E, v_avg, step frequency, step length, trunk mean and sd (degrees)."""
    from experiments import config as cfgmod, runner
    from optim import costs, maps
    from optim.search import evaluate_point
    from experiments.runner import load_w

    base = cfgmod.override(cfgmod.load(config), **ZERO_TERMS)
    cols = runner.build_columns(base)
    space, _ = runner.w_table()
    rows = []
    for f in w_files:
        path = _w_path(f)
        pmap = maps.stack([maps.WMap.centred(space, load_w(path))])
        problem = runner.build_problem(base, pmap).check(cols)
        J, b, m = evaluate_point(problem, cols, np.zeros((1, problem.n_z), np.float32), population)
        g = lambda x: np.asarray(x)[0]  # (n_per,) of search 0
        rows.append(dict(
            w=str(f), J=float(J[0]), branch=costs.BRANCH_NAMES[int(b[0])],
            fallen=int(np.sum(g(m.fallen))), C_E=float(np.mean(g(m.cost_of_transport))),
            v_avg=float(np.mean(g(m.v_avg))), step_freq=float(np.mean(g(m.step_freq))),
            step_length=float(np.mean(g(m.step_len_mean))),
            trunk_lean_deg=math.degrees(float(np.mean(g(m.trunk_mean)))),
            trunk_sd_deg=math.degrees(float(np.mean(g(m.trunk_sd)))),
            d_steady=float(np.max(g(m.d_steady))), grf_peak=float(np.max(g(m.grf_peak)))))
    return rows


def table(rows: list[dict]) -> list[str]:
    """A markdown table of `score` rows with the human 3 m/s means as the last row."""
    head = ("| w | J (Eq. 2) | branch | C_E J/(kg m) | v_avg m/s | steps/s | step m | trunk mean deg | "
            "trunk sd deg | d_steady | vGRF peak BW |")
    out = [head, "|" + "---|" * 11]
    for r in rows:
        out.append(f"| {r['w']} | {r['J']:.3f} | {r['branch']} | {r['C_E']:.3f} | {r['v_avg']:.3f} | "
                   f"{r['step_freq']:.2f} | {r['step_length']:.3f} | {r['trunk_lean_deg']:.1f} | "
                   f"{r['trunk_sd_deg']:.1f} | {r['d_steady']:.2f} | {r['grf_peak']:.2f} |")
    h = HUMAN_3MS
    out.append(f"| human 3.0 m/s (Hamner & Delp 2013) | | | | 3.0 | {h['step_freq']:.2f} | {h['step_length']:.3f} | "
               f"{h['trunk_lean_deg']:.1f} | | | 2.40 |")
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("w", nargs="+", help="w JSON files or result folders (their best_w.json)")
    ap.add_argument("--config", default="human_wide", help="the courses (a config; its cost terms are zeroed)")
    ap.add_argument("--population", type=int, default=1, help="batch layout of the evaluation")
    ap.add_argument("--json", type=Path, help="write the rows here")
    a = ap.parse_args(argv)
    rows = score(a.w, a.config, a.population)
    print("\n".join(table(rows)))
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
