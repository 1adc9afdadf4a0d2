"""Score w vectors for the human-gait study (docs/human_gait.md): the paper's Eq. (2a) J and C_E on the
committed 3.0 m/s runner's courses, beside the cadence, step length and trunk measures and the human data.

    python -m experiments.beyond.human_study W_JSON_OR_RESULT [...] [--config human_wide] [--population 1]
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

ZERO_TERMS = dict(cadence_weight=0.0, lean_weight=0.0, lean_sd_weight=0.0, grf_weight=0.0, limit_weight=0.0,
                  speed_weight=0.0)


def _w_path(p: str) -> Path:
    q = Path(p)
    return q / "best_w.json" if q.is_dir() else q


def score(w_files: list[str], config: str = "human_wide", population: int = 1,
          ws: list[np.ndarray] | None = None, plant: dict | None = None) -> list[dict]:
    """One row per w (files, or the arrays `ws` labelled by `w_files`): J (paper Eq. (2), summed over the
    courses as the search scores it), branch, and per-course means of C_E, v_avg, step frequency, step
    length, trunk mean and sd (degrees). Every w is one search of a single batched evaluation (one compile)."""
    from experiments.configs import config as cfgmod
    from experiments.runs import runner
    from experiments.store.results import load_w
    from optim import costs, maps
    from optim.search import evaluate_point

    base = cfgmod.override(cfgmod.load(config), **ZERO_TERMS, **(plant or {}))
    ws = [load_w(_w_path(f)) for f in w_files] if ws is None else ws
    space, _ = runner.w_table()
    specs = [s for _ in ws for s in base.scenario_specs()[0]]
    cols = runner.build_columns(base, specs)
    pmap = maps.stack([maps.WMap.centred(space, w) for w in ws])
    problem = runner.build_problem(base, pmap).check(cols)
    J, b, m = evaluate_point(problem, cols, np.zeros((len(ws), problem.n_z), np.float32), population)
    rows = []
    for i, f in enumerate(w_files):
        g = lambda x: np.asarray(x)[i]  # noqa: E731  (n_per,) of search i
        rows.append(dict(
            w=str(f), v_tgt=float(base.v_tgt[0]), J=float(J[i]), branch=costs.BRANCH_NAMES[int(b[i])],
            fallen=int(np.sum(g(m.fallen))), C_E=float(np.mean(g(m.cost_of_transport))),
            v_avg=float(np.mean(g(m.v_avg))), step_freq=float(np.mean(g(m.step_freq))),
            step_length=float(np.mean(g(m.step_len_mean))),
            trunk_lean_deg=math.degrees(float(np.mean(g(m.trunk_mean)))),
            trunk_sd_deg=math.degrees(float(np.mean(g(m.trunk_sd)))),
            d_steady=float(np.max(g(m.d_steady))), grf_peak=float(np.max(g(m.grf_peak)))))
    return rows


PROBES = (("alpha_0", -3.0), ("alpha_0", -6.0), ("alpha_0", -9.0), ("theta_ref", -5.0), ("theta_ref", -10.0),
          ("l_clr", -0.03))  # (entry, change in deg for angles, m for l_clr)


def probe(w_file: str, config: str = "human_wide", probes=PROBES) -> list[dict]:
    """`score` of w_file and of copies with one entry moved toward a human gait (a flatter foot placement
    alpha_0, a more upright trunk theta_ref, a shorter clearance length l_clr), all in one evaluation."""
    from experiments.store.results import load_w
    from neuromech import wparams
    w0 = np.asarray(load_w(_w_path(w_file)), np.float64)
    labels, ws = [str(w_file)], [w0]
    for name, d in probes:
        w = w0.copy()
        i = wparams.NAMES.index(name)
        w[i] += math.radians(d) if wparams.TABLE[i].unit == "rad" else d
        labels.append(f"{w_file} with {name} {d:+g}{' deg' if wparams.TABLE[i].unit == 'rad' else ' m'}")
        ws.append(w)
    return score(labels, config, ws=[np.asarray(w, np.float32) for w in ws])


def table(rows: list[dict], speed: float | None = None) -> list[str]:
    """A markdown table of `score` rows with the human means at `speed` m/s (default: the rows' target speed,
    3.0 where they hold none) as the last row (Hamner & Delp 2013, linear between its 2, 3, 4 and 5 m/s)."""
    from experiments.figures.human import human_measure_at
    speed = float(speed if speed is not None else rows[0].get("v_tgt", 3.0) if rows else 3.0)
    head = ("| w | J (Eq. 2) | branch | C_E J/(kg m) | v_avg m/s | steps/s | step m | trunk mean deg | "
            "trunk sd deg | d_steady | vGRF peak BW |")
    out = [head, "|" + "---|" * 11]
    for r in rows:
        if r["fallen"]:
            out.append(f"| {r['w']} | {r['J']:.1f} | {r['branch']} ({r['fallen']} of the courses) |" + " — |" * 8)
            continue
        out.append(f"| {r['w']} | {r['J']:.3f} | {r['branch']} | {r['C_E']:.3f} | {r['v_avg']:.3f} | "
                   f"{r['step_freq']:.2f} | {r['step_length']:.3f} | {r['trunk_lean_deg']:.1f} | "
                   f"{r['trunk_sd_deg']:.1f} | {r['d_steady']:.2f} | {r['grf_peak']:.2f} |")
    h = {q: human_measure_at(q, speed) for q in ("step_frequency", "step_length", "trunk_lean", "vgrf_peak")}
    where = "" if speed in (2.0, 3.0, 4.0, 5.0) else ", interpolated"
    out.append(f"| human {speed:.1f} m/s (Hamner & Delp 2013{where}) | | | | {speed:.1f} | {h['step_frequency']:.2f} | "
               f"{h['step_length']:.3f} | {h['trunk_lean']:.1f} | | | {h['vgrf_peak']:.2f} |")
    return out


def search_rows(folders: list[str]) -> list[dict]:
    """What each search folder cost and found: config, start, sigma0, population, generations run,
    evaluations, wall time (history.csv), machine (provenance.json), best J under its own cost."""
    import csv
    out = []
    for f in folders:
        d = Path(f)
        if not (d / "history.csv").exists():
            continue  # not a `neuromech run` folder (an IPOP folder has `restart_table`)
        cfg = json.loads((d / "config.resolved.json").read_text())
        hist = list(csv.DictReader((d / "history.csv").open()))
        prov = d / "provenance.json"
        machine = json.loads(prov.read_text()).get("cost", {}).get("machine", "?") if prov.exists() else "?"
        init = cfg.get("init", {}).get("w")
        out.append(dict(folder=str(f), config=cfg["name"], start=Path(init).parent.name if init else "wparams.defaults()",
                        sigma0=cfg["sigma0"], population=int(cfg["population"]), generations=len(hist),
                        evaluations=len(hist) * int(cfg["population"]),
                        wall_min=max(float(h["wall_s"]) for h in hist) / 60.0, machine=machine,
                        best_J_own=min(float(h["best_so_far"]) for h in hist)))
    return out


def search_table(rows: list[dict]) -> list[str]:
    out = ["| search | start | sigma0 | pop | generations | evaluations | wall min | machine | best J, own cost |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| `{r['config']}` ({r['folder']}) | {r['start']} | {r['sigma0']:g} | {r['population']} | "
                   f"{r['generations']} | {r['evaluations']} | {r['wall_min']:.0f} | {r['machine']} | {r['best_J_own']:.3f} |")
    return out


def restart_table(folder: str) -> list[str]:
    """The restarts of an `experiments.beyond.human_restarts` folder (its restarts.json), one row each."""
    d = json.loads((Path(folder) / "restarts.json").read_text())
    out = [f"IPOP restarts of `{d['config']}` ({folder}; stall {d['stall']} generations, tol {d['tol']}, "
           f"at most {d['gens_max']} generations each):", "",
           "| restart | population | seed | generations | evaluations | stopped | best J, own cost |",
           "|---|---|---|---|---|---|---|"]
    for r in d["restarts"]:
        out.append(f"| {r['restart']} | {r['population']} | {r['seed']} | {r['generations']} | "
                   f"{r['generations'] * r['population']} | {r['stopped']} | {r['best_J']:.3f} |")
    return out


def render_doc(doc: Path) -> None:
    """Refill every block `<!-- generated: PATH -->` ... `<!-- end generated -->` of doc with the file at PATH
    (relative to the repository root), so the doc's tables are the result files', never retyped."""
    import re

    from optim import checkpoint
    root = Path(__file__).resolve().parents[2]
    text = doc.read_text()
    pat = re.compile(r"(<!-- generated: (\S+) -->\n).*?(<!-- end generated -->)", re.S)
    checkpoint.write_atomic(doc, pat.sub(lambda m: m.group(1) + (root / m.group(2)).read_text() + m.group(3), text))


def _value(text: str):
    """A --plant value: a JSON number or boolean as such, anything else as the string."""
    try:
        v = json.loads(text)
    except json.JSONDecodeError:
        return text
    return v if isinstance(v, (int, float, bool)) else text


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("w", nargs="*", help="w JSON files or result folders (their best_w.json)")
    ap.add_argument("--render", type=Path, help="only refill the generated blocks of this doc and stop")
    ap.add_argument("--config", default="human_wide", help="the courses (a config; its cost terms are zeroed)")
    ap.add_argument("--population", type=int, default=1, help="batch layout of the evaluation")
    ap.add_argument("--json", type=Path, help="write the rows here")
    ap.add_argument("--probe", action="store_true", help="also score one-entry moves of the first w (`PROBES`)")
    ap.add_argument("--md", type=Path, help="write the markdown table here")
    ap.add_argument("--table-from", nargs="+", type=Path, metavar="JSON",
                    help="only write the table (--md) of rows stored by earlier --json runs, in order, and stop")
    ap.add_argument("--plant", action="append", default=[], metavar="KEY=VALUE",
                    help="score on a model variant (a config key: ankle_reference=ball_line, swing_leg_angle=joint)")
    ap.add_argument("--searches", type=Path, help="also write the table of what the given result folders cost here")
    ap.add_argument("--restarts", nargs=2, metavar=("FOLDER", "MD"), help="write FOLDER's restart table to MD")
    a = ap.parse_args(argv)
    from optim import checkpoint
    if a.render:
        render_doc(a.render)
        return
    if a.table_from:
        from optim import checkpoint
        rows = [r for f in a.table_from for r in json.loads(f.read_text())]
        print("\n".join(table(rows)))
        if a.md:
            checkpoint.write_atomic(a.md, "\n".join(table(rows)) + "\n")
        if a.searches:  # the search table of the folders given as positional arguments
            checkpoint.write_atomic(a.searches, "\n".join(search_table(search_rows(a.w))) + "\n")
        return
    plant = {k: _value(v) for k, v in (kv.split("=", 1) for kv in a.plant)}
    rows = probe(a.w[0], a.config) if a.probe else score(a.w, a.config, a.population, plant=plant)
    for r in rows if plant else ():
        r["w"] += " on " + ", ".join(f"{k} = {v}" for k, v in plant.items())
    print("\n".join(table(rows)))
    if a.md:
        checkpoint.write_atomic(a.md, "\n".join(table(rows)) + "\n")
    if a.searches:
        checkpoint.write_atomic(a.searches, "\n".join(search_table(search_rows(a.w))) + "\n")
    if a.restarts:
        checkpoint.write_atomic(Path(a.restarts[1]), "\n".join(restart_table(a.restarts[0])) + "\n")
    if a.json:
        checkpoint.write_atomic(a.json, json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
