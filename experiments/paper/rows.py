"""The rows of the reproduction table, each computed from the files of one stage folder (no simulation).

A row: the paper item, the paper's number, ours, a status (reproduced / partly / missed by `TOLERANCE`),
and how many speeds or strategies count (on unseen courses and under every CPU ISA, `counted`).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

# the paper's numbers (Song & Geyer 2015: §III-A, Table I)
PAPER_RANGE = (2.35, 4.00)  # m/s, steady running by w alone (Fig. 4a)
PAPER_TABLE = {  # strategy: (dc acc, acceleration, dc dec, deceleration); dc in N m or deg per m/s
    "C1": (-18, 0.25, -7, -0.33), "C2": (8, 0.19, 5, -0.52), "C3": (10, 0.23, 8, -0.31),
    "C4": (3, 0.27, -3, -0.43), "C5": (28, 0.35, 21, -0.37)}
PAPER_SPECIAL = {("C2", "dec"), ("C4", "dec")}  # the paper's parenthesised "special case" decelerations
PAPER_K = (0.18, -0.26)  # m/s², K alone ("no ctrl")
PAPER_PUSH = (0.96, -0.86)  # m/s², ext push
STRATEGY = {"C1": "Δτ_h", "C2": "Δτ_k", "C3": "Δτ_a", "C4": "Δα_tgt", "C5": "Δθ_tgt"}
UNIT = {"C1": "N m", "C2": "N m", "C3": "N m", "C4": "°", "C5": "°"}
REL_TOL = 0.25  # a number within 25 % of the paper's is reproduced
V_TOL = 0.05  # m/s, a speed within Eq. (3a)'s tolerance
TOLERANCE = (f"**reproduced**: every number within {REL_TOL:.0%} of the paper's and every speed within {V_TOL} m/s "
             "of its target (Eq. (3a)); **partly**: the same sign or branch but outside that, or only some of "
             "the speeds or courses; **missed**: the opposite sign, a fall, or never reached.")
ACCEL = ("An acceleration is a = Δv_tgt / Δt (Table I's): the change of the target over the time from the switch "
         "until the run is within 0.05 m/s of the new target (Eq. (3a)); a run that never gets there counts 0. "
         "`neuromech accel RESULT` also prints Δv_avg / Δt from the window speeds.")


@dataclass(frozen=True)
class Row:
    stage: str
    item: str
    paper: str
    ours: str
    status: str
    counted: str = "–"


def _json(p: Path):
    return json.loads(p.read_text())


def _f(x) -> float:
    return float(x)


def within(ours: float, paper: float) -> bool:
    return abs(ours - paper) <= REL_TOL * abs(paper)


def grade(ours: float, paper: float) -> str:
    if within(ours, paper):
        return "reproduced"
    return "partly" if ours * paper > 0 else "missed"


def worst(*statuses: str) -> str:
    order = ("missed", "partly", "reproduced")
    return min(statuses, key=order.index)


def _rng(xs, spec=".2f") -> str:
    lo, hi = min(xs), max(xs)
    return format(lo, spec) if format(lo, spec) == format(hi, spec) else f"{format(lo, spec)} … {format(hi, spec)}"


# ---------------------------------------------------------------- counting (robustness stage files)
def counted_speeds(rob: Path, min_fraction: float) -> list[float] | None:
    """The constant speeds on speed in at least `min_fraction` of their unseen ±2 cm runs (None: not run)."""
    f = rob / "robustness.json"
    if not f.is_file():
        return None
    conds = [c for c in _json(f)["conditions"] if c["name"] == "unseen_rough"]
    if not conds:
        return None
    return [round(float(r["v_tgt"]), 2) for r in conds[0]["per_speed"] if r["n_on_speed"] / r["n_runs"] >= min_fraction]


IMPL = {"jax": "JAX step", "fused": "fused kernel"}  # the implementations of the step (docs/model.md)


def _impl(c: dict) -> str:
    """The implementation a robustness condition ran on (reports before the key: the JAX step)."""
    return IMPL[c.get("step") or ("fused" if c.get("backend") == "fused" else "jax")]


def counted(rob: Path, change: bool, min_fraction: float, isas) -> str:
    """How many speeds (constant) or strategies (schedules) are on speed / in Eq. (3a) success in at least
    `min_fraction` of the unseen ±2 cm runs, and each ISA's fraction over the same condition; each part
    names the implementation of the step it ran on (the ISA runs: the JAX step)."""
    stem = "robustness_change" if change else "robustness"
    f = rob / f"{stem}.json"
    if not f.is_file():
        return "not run"
    conds = [c for c in _json(f)["conditions"] if c["name"] == "unseen_rough"]
    if not conds:
        return "no unseen-course run"
    c = conds[0]
    if change:
        items = [(r["schedule"], r["n_success"] / r["n_runs"]) for r in c["per_schedule"]]
        what = "strategies" if any("_" in n for n, _ in items) else "schedules"
    else:
        items = [(r["v_tgt"], r["n_on_speed"] / r["n_runs"]) for r in c["per_speed"]]
        what = "speeds"
    ok = [n for n, fr in items if fr >= min_fraction]
    per_item = max((r["n_runs"] for r in (c.get("per_schedule") or c.get("per_speed"))), default=0)
    impl = _impl(c)
    text = f"{len(ok)} of {len(items)} {what} (≥ {min_fraction:.0%} of {per_item} unseen courses each, {impl})"
    fi = rob / f"{stem}_isa.json"
    if not fi.is_file():
        return text + "; ISAs not run"
    isa_json = _json(fi)
    isa_impl = IMPL[isa_json.get("step", "jax")]  # reports before the key ran the JAX step
    rows = [r for r in isa_json["rows"] if r["condition"] == "unseen_rough"]
    per = {r["isa"]: r for r in rows}
    if rows and all("items" in r for r in rows):  # per speed / strategy under each ISA (runs since 2026-12-22)
        fine = set(ok)
        for r in rows:
            fine &= {x["item"] for x in r["items"] if x["n_on"] / x["n_runs"] >= min_fraction}
        also = f"and so on the {isa_impl} under {', '.join(per)}" if isa_impl != impl else \
            f"and so under {', '.join(per)}"
        return f"{len(fine)} of {len(items)} {what} (≥ {min_fraction:.0%} of {per_item} unseen courses each, {impl}, {also})"
    missing = [i for i in isas if i not in per]
    fr = " / ".join(f"{100 * per[i]['frac_on_speed']:.0f}" for i in isas if i in per)
    all_ok = not missing and all(per[i]["frac_on_speed"] >= min_fraction for i in isas)
    on = f" on the {isa_impl}" if isa_impl != impl else ""
    return (text + f"; {'/'.join(i for i in isas if i in per)}{on}: {fr} % " + ("(each ≥ the bound)" if all_ok else
            "(not each ≥ the bound)") + (f"; {', '.join(missing)} not run" if missing else ""))


# ---------------------------------------------------------------- the w stages
def staging(res: Path) -> Row:
    s = _json(res / "best_measures.json")["searches"][0]
    (lab, m), = list(s["scenarios"].items())[:1]
    v = _f(m["v_avg"][0])
    ok = s["branch"] in ("success", "steady") and not m["fallen"]
    ours = (f"{s['branch']} (Eq. 2), J = {s['best_J']:.2f}: v_avg {v:.3f} m/s, {m['n_steps']} steps, "
            f"C_E {_f(m['cost_of_transport']):.2f} J/(kg m)")
    return Row("staging", "§III-A staging: a w that runs", "a seed that runs 2–3 steps, then a steady run", ours,
               "reproduced" if ok else "missed")


def runner(res: Path) -> Row:
    s = _json(res / "best_measures.json")["searches"][0]
    ms = list(s["scenarios"].values())
    vs = [_f(m["v_avg"][0]) for m in ms]
    steady = s["branch"] in ("success", "steady") and not any(m["fallen"] for m in ms)
    on = all(abs(v - 3.0) < V_TOL for v in vs)
    ours = (f"{s['branch']} on all {len(ms)} courses, J = {s['best_J']:.2f}: v_avg {_rng(vs, '.3f')} m/s, "
            f"C_E {_rng([_f(m['cost_of_transport']) for m in ms])} J/(kg m)")
    return Row("runner_3ms", "§III-A, Fig. 2: steady running at 3.0 m/s, ±2 cm rough ground", "steady", ours,
               "reproduced" if steady and on else "partly" if steady else "missed")


def sweep(res: Path, counted_v: list[float] | None = None) -> Row:
    """The range: speeds steady and on target on every search course, and (where the robustness stage ran)
    also on speed on the unseen courses; the contiguous range around 3.0 m/s."""
    sw = _json(res / "sweep.json")
    meas = _json(res / "best_measures.json")["searches"]
    good = []
    for v, br, m in zip(sw["v_tgt"], sw["branch"], meas):
        ms = list(m["scenarios"].values())
        if br in ("success", "steady") and not any(x["fallen"] for x in ms) and \
                all(abs(_f(x["v_avg"][0]) - v) < V_TOL for x in ms):
            good.append(round(float(v), 2))
    n_search = len(good)
    if counted_v is not None:
        good = [v for v in good if v in counted_v]
    grid = [round(float(v), 2) for v in sw["v_tgt"]]
    by = (f", {len(good)} of them also on speed on the unseen courses" if counted_v is not None
          else " (the unseen courses not run yet)")
    if good:
        lo, hi = min(good), max(good)
        gaps = [v for v in grid if lo < v < hi and v not in good]
        ours = (f"steady and within {V_TOL} m/s on every search course at {n_search} of {len(grid)} speeds"
                f"{by}: {lo:.1f} … {hi:.1f} m/s"
                + (f" except {', '.join(f'{v:.1f}' for v in gaps)}" if gaps else ""))
    else:
        lo = hi = None
        ours = "no speed steady"
    inside = [v for v in grid if PAPER_RANGE[0] - V_TOL < v < PAPER_RANGE[1] + V_TOL]  # the paper's range on the grid
    cover = bool(good) and all(v in good for v in inside)
    return Row("w_sweep", "§III-A, Fig. 4a: the speed range by w", f"{PAPER_RANGE[0]:.2f} – {PAPER_RANGE[1]:.2f} m/s",
               ours, "reproduced" if cover else "partly" if good else "missed")


# ---------------------------------------------------------------- speed changes
def _accels(res: Path, label: str) -> list[dict]:
    from experiments.robustness.report import speed_change_rows
    return [r for r in speed_change_rows(res) if r["scenario"].startswith(label + "_") or r["scenario"] == label]


def _accel_cell(rows: list[dict]) -> tuple[str, list[float], bool]:
    fell = any(r["fallen"] for r in rows)
    a = [r["a_tgt"] for r in rows]
    return (f"{_rng(a, '+.2f')} m/s²" + (" (falls)" if fell else "")), a, fell


def _a_status(a: list[float], fell: bool, paper: float) -> str:
    if fell or not a or any(x == 0.0 for x in a):
        return "missed" if fell or all(x == 0.0 for x in a) else "partly"
    return worst(*(grade(x, paper) for x in a))


def k_rows(res: Path) -> list[Row]:
    out = []
    for lab, paper in (("acc", PAPER_K[0]), ("dec", PAPER_K[1])):
        rows = _accels(res, lab)
        cell, a, fell = _accel_cell(rows)
        br = rows[0]["branch"] if rows else "–"
        out.append(Row("K", f"Table I, K alone (no ctrl), {'2.4 → 3.9' if lab == 'acc' else '3.9 → 2.4'} m/s",
                       f"{paper:+.2f} m/s²", f"{cell} on {len(rows)} courses; Eq. (3) {br}", _a_status(a, fell, paper)))
    return out


def speedmap(res: Path) -> Row:
    f = res / "speedmap.json"
    if not f.is_file():
        return Row("speedmap", "§III-B: the speed map f", "S-shaped, not quantified", "not converged (no speedmap.json)",
                   "missed")
    m = _json(f)["meta"]
    cal = _json(res / "speedmap_calibration.json") if (res / "speedmap_calibration.json").is_file() else {}
    n = len(cal.get("iterations", []))
    ours = (f"converged: K ∘ f runs every command within {m['max_abs_error']:.3f} m/s (tol {m['tol']:g}; "
            f"{m['terrain']} ground, {n} evaluations)")
    return Row("speedmap", "§III-B: the speed map f of w = K [1, f(v_tgt)]", "S-shaped, not quantified", ours,
               "reproduced" if m.get("converged") else "missed")


def table_rows(res: Path, stage: str, constrained: bool = False) -> list[Row]:
    out = []
    for f in sorted(res.glob("best_dc_C*_*.json")):
        strat, d = f.stem.split("_")[2], f.stem.split("_")[3]
        dc = _f(_json(f)["dc"][strat])
        pa = PAPER_TABLE[strat]
        p_dc, p_a = (pa[0], pa[1]) if d == "acc" else (pa[2], pa[3])
        rows = _accels(res, f"{strat}_{d}")
        cell, a, fell = _accel_cell(rows)
        vw = [r["v_wrong"] for r in rows if r["v_wrong"] is not None and math.isfinite(r["v_wrong"])]
        wrong = f"; wrong way ≤ {max(vw):.2f} m/s" if vw else ""
        st = worst(_a_status(a, fell, p_a), grade(dc, p_dc))
        special = " (special case)" if (strat, d) in PAPER_SPECIAL else ""
        item = (f"§III-C constrained (v_wrong_max), {strat} {STRATEGY[strat]} {d}" if constrained
                else f"Table I, {strat} {STRATEGY[strat]}, {d}")
        paper = "—" if constrained else f"{p_dc:+g} {UNIT[strat]}/(m/s); {p_a:+.2f} m/s²{special}"
        if constrained:
            st = "reproduced" if not fell and a and all(x != 0.0 for x in a) and all(x * p_a > 0 for x in a) else "missed"
        out.append(Row(stage, item, paper, f"{dc:+.1f} {UNIT[strat]}/(m/s); {cell}{wrong}", st))
    return out


def fig6(res: Path) -> Row:
    s = _json(res / "best_measures.json")["searches"][0]
    cfg = _json(res / "config.resolved.json")
    (m,) = list(s["scenarios"].values())[:1]
    tgt = cfg["schedule"][0]["v_tgt"]
    v = [_f(x) for x in m["v_avg"]]
    on = sum(abs(a - b) < V_TOL for a, b in zip(v, tgt))
    ours = (f"{'falls' if m['fallen'] else 'runs all ' + format(cfg['t_sim'], 'g') + ' s'}; window speeds "
            f"{', '.join(f'{x:.2f}' for x in v)} for {', '.join(f'{x:g}' for x in tgt)} m/s: {on} of {len(tgt)} within {V_TOL}")
    st = "missed" if m["fallen"] else "reproduced" if on == len(tgt) else "partly"
    return Row("fig6", "Fig. 6: K + C5 tracking a target changed every 6 s", "tracks each target", ours, st)


def push(res: Path, stage: str) -> Row:
    lab, paper = ("acc", PAPER_PUSH[0]) if stage == "push_acc" else ("dec", PAPER_PUSH[1])
    rows = _accels(res, lab)
    cell, a, fell = _accel_cell(rows)
    return Row(stage, f"Table I, ext push, {'2.4 → 3.9' if lab == 'acc' else '3.9 → 2.4'} m/s", f"{paper:+.2f} m/s²",
               f"{cell} on {len(rows)} courses", _a_status(a, fell, paper))


def fig3(fig_dir: Path) -> Row | None:
    """Fig. 3's vGRF peak per speed, from fig3_measures.md of the sweep's figures."""
    f = fig_dir / "fig3_measures.md"
    if not f.is_file():
        return None
    lines = f.read_text().splitlines()
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    speeds = [h.split("(")[-1].rstrip(")") for h in head[1::2]]
    peak = at = None
    for ln in lines:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        if cells[0] == "vGRF peak (BW)":
            peak = [float(x) for x in cells[1::2]]
        if cells[0] == "vGRF peak at (% stance)":
            at = [float(x) for x in cells[1::2]]
    if peak is None or at is None:
        return None
    hump = [p <= 3.0 and 30 <= a <= 55 for p, a in zip(peak, at)]
    ours = "; ".join(f"{s}: {p:.1f} BW at {a:.0f} %" for s, p, a in zip(speeds, peak, at)) + " of stance (vGRF peak)"
    st = "reproduced" if all(hump) else "partly" if any(hump) else "missed"
    return Row("figures", "Fig. 3: gait at three speeds, a single vGRF hump", "one hump, ≈ 2.1–2.6 BW at ≈ 40–46 %",
               ours, st)
