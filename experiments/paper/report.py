"""`neuromech reproduce --report`: docs/REPRODUCTION.md from the stage folders under results/paper/.

Every number comes from a result file (`experiments.paper.rows`); the provenance of a stage comes from its
stage.json (made by `neuromech reproduce`) or, for a folder moved in from before the pipeline, from
`experiments/paper/legacy.toml` plus the folder's own config.resolved.json and history.csv. The text is
a pure function of those files: a test regenerates it and fails on any difference.
"""
from __future__ import annotations

import csv
import json
import tomllib
from pathlib import Path

from experiments.configs.config import CONVERGED_MUSCLE_SUBSTEPS
from experiments.paper import rows as R
from experiments.paper.spec import BUDGETS, REPO, Pipeline, load

DOC = Path("docs") / "REPRODUCTION.md"
LEGACY = Path(__file__).resolve().parent / "legacy.toml"
SUPERSEDED_AT = "85ad9b1"
PREVIOUS_DOC_AT = "099b3f0"  # the hand-written REPRODUCTION.md before this table (its narrative: docs/findings.md)


def _minutes(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.0f} min"


def _history(res: Path) -> list[dict]:
    f = res / "history.csv"
    if not f.is_file():
        return []
    with f.open() as fh:
        return list(csv.DictReader(fh))


def budget_text(res: Path, record: dict | None = None) -> str:
    """population × generations run (of those planned), from the folder's own files; a stage record
    (stage.json) gives the generations its budget planned and whether the early-stop rule ended it."""
    f = res / "config.resolved.json"
    if not f.is_file():
        return "–"
    cfg = json.loads(f.read_text())
    hist = _history(res)
    if int(cfg["generations"]) == 0 or not hist:
        return f"evaluation (no search), {len(cfg['terrain']['seeds'])} course(s)"
    done = 1 + max(int(r["generation"]) for r in hist)
    planned = (record or {}).get("generations_planned", cfg["generations"])
    early = ", ended by the early-stop rule" if (record or {}).get("early_stop") else ""
    return f"pop {cfg['population']} × {done} of {planned} generations{early}"


def changed_inputs(res: Path) -> list[str]:
    """The [init] files a result pinned (init/pinned.json) that differ now from its copy: it was made from an
    earlier version of them (e.g. a K searched again after it ran), which its copy in init/ still holds."""
    import hashlib
    from experiments.store import provenance as prov
    f = res / "init" / "pinned.json"
    if not f.is_file():
        return []
    out = []
    for k, ent in json.loads(f.read_text()).items():
        if k not in ("w", "K", "dc"):  # one file each (w_sweep names folders)
            continue
        src = Path(prov.from_stored(ent["source"]))
        if src.is_file() and hashlib.sha256(src.read_bytes()).hexdigest() != ent["sha256"]:
            out.append(ent["source"])
    return out


def provenance(out: Path, stage: str, legacy: dict) -> tuple[str, str, str]:
    """(command, machine and wall time, budget) of a stage folder; the budget cell names an input that
    changed since the stage ran (`changed_inputs`)."""
    cmd, mach, bud = _provenance(out, stage, legacy)
    old = changed_inputs(out / stage)
    return cmd, mach, bud + "".join(f"; made from an earlier `{p}` (its copy in init/), not rerun since" for p in old)


LEGACY_COMMIT = "85ad9b1"  # holds the tree from which the moved-in folders came (legacy.toml's header)


def _moved_from(src: str) -> str:
    """Where a moved-in folder was: a path of the commit that still holds it (`git show 85ad9b1:PATH`)."""
    return f"{LEGACY_COMMIT}:{src}" if src.startswith("results/") else src


def _provenance(out: Path, stage: str, legacy: dict) -> tuple[str, str, str]:
    res = out / stage
    sj = res / "stage.json"
    if sj.is_file():
        d = json.loads(sj.read_text())
        bud = budget_text(res, d) if (res / "config.resolved.json").is_file() else "–"
        start = "".join(f", started from `{p}`" for p in (d.get("start") or {}).values())
        # a budget run on the other implementation of the step than the pipeline file gives it (--step)
        own = load().budget(d["budget"]).get("step", "jax") if d["budget"] in BUDGETS else None
        ran = d.get("step") or ("fused" if d.get("backend") == "fused" else None)  # before stage.json had `step`
        flag = f" --step {ran}" if ran and own and ran != own else ""
        return (f"`neuromech reproduce --stage {stage} --budget {d['budget']}{flag}`",
                f"{d['machine']}, {_minutes(d['wall_s'])}, {d['date']}",
                f"**{d['budget']}**: {bud}{start}" + ("" if d["status"] == "done" else
                                                     ", stopped by its time budget (`--resume` continues it)"))
    hist = _history(res)
    if out.resolve() != (REPO / "results" / "paper").resolve() or stage not in legacy:
        # no stage.json and not moved in: a stage `neuromech reproduce` has started and not finished
        return ("–", "–", f"not finished: {budget_text(res)} so far (`neuromech reproduce --stage {stage} --resume` "
                          "continues it)")
    lg = legacy[stage]
    wall = _minutes(max(float(r["wall_s"]) for r in hist)) if hist else lg.get("wall", "–")
    note = f" ({lg['note']})" if lg.get("note") else ""
    return (f"`{lg.get('commands', '–')}`", f"{lg.get('machine', '–')}, {wall}, {lg.get('date', '–')}",
            f"moved in from `{_moved_from(lg.get('from', '?'))}`: {budget_text(res)}{note}")


def table_rows(out: Path, pipe: Pipeline) -> list[R.Row]:
    """Every paper item's row, in the pipeline's order, from the stage folders that exist."""
    mf, isas = float(pipe.counting["min_fraction"]), list(pipe.counting["isas"])
    rob = out / "robustness"
    have = lambda s: (out / s).is_dir()
    rows: list[R.Row] = []
    cnt = lambda stage, change: R.counted(rob / stage, change, mf, isas)
    if have("staging"):
        rows.append(_with(R.staging(out / "staging"), cnt("staging", False)))
    if have("runner_3ms"):
        rows.append(_with(R.runner(out / "runner_3ms"), cnt("runner_3ms", False)))
    if have("w_sweep"):
        rows.append(_with(R.sweep(out / "w_sweep", R.counted_speeds(rob / "w_sweep", mf)), cnt("w_sweep", False)))
    if have("K"):
        rows += [_with(r, cnt("K", True)) for r in R.k_rows(out / "K")]
    if have("speedmap"):
        rows.append(_with(R.speedmap(out / "speedmap"), cnt("K", False)))
    if have("table1"):
        rows += [_with(r, cnt("table1", True)) for r in R.table_rows(out / "table1", "table1")]
    if have("table1_constrained"):
        rows += [_with(r, cnt("table1_constrained", True))
                 for r in R.table_rows(out / "table1_constrained", "table1_constrained", constrained=True)]
    if have("fig6"):
        rows.append(_with(R.fig6(out / "fig6"), cnt("fig6", True)))
    for p in ("push_acc", "push_dec"):
        if have(p):
            rows.append(_with(R.push(out / p, p), cnt(p, True)))
    f3 = R.fig3(out / "figures" / "w_sweep")
    if f3 is not None:
        rows.append(f3)
    return [plant_checked(out, r) for r in rows]


def _with(row: R.Row, counted: str) -> R.Row:
    return R.Row(row.stage, row.item, row.paper, row.ours, row.status, counted)


def plant_checked(out: Path, row: R.Row) -> R.Row:
    """A row whose result ran on another plant than today's converged one (muscle_substeps, config.resolved.json)
    is at most partly reproduced, and says so."""
    f = out / row.stage / "config.resolved.json"
    if not f.is_file():
        return row
    ms = json.loads(f.read_text()).get("muscle_substeps")
    if ms == CONVERGED_MUSCLE_SUBSTEPS:
        return row
    return R.Row(row.stage, row.item, row.paper, f"on the coarse plant ({ms} muscle update per step): " + row.ours,
                 R.worst(row.status, "partly"), row.counted)


IMPL_TEXT = ("Which implementation of the closed-loop step each folder ran on, from its `provenance.json` "
             "(docs/model.md, \"Implementations\"): `jax`, the JAX step that defines the plant, or `fused`, the same "
             "plant as one numba kernel per member. The `cpu` budget runs its searches, speed map and robustness "
             "runs on the fused kernel where the plant allows it (`step` in `experiments/paper/pipeline.toml`); "
             "figures and the runs under each ISA run the JAX step. A result replayed on the other implementation "
             "is a replay across implementations, as one across ISAs: its robustness runs say which they ran on.")


def _unrecorded(folder: Path) -> tuple[str, ...]:
    """(step, skeleton, dots, device, provenance) of a folder without provenance.json: a robustness report's
    conditions record the backend they ran on; figures are recordings, which run the JAX step."""
    conds = [c for n in ("robustness.json", "robustness_change.json") if (folder / n).is_file()
             for c in json.loads((folder / n).read_text())["conditions"]]
    if conds:
        steps = sorted({c.get("step") or ("fused" if c.get("backend") == "fused" else "jax") for c in conds})
        backends = sorted({"planar" if c.get("backend") == "fused" else str(c.get("backend")) for c in conds})
        return "/".join(steps), "/".join(backends), "–", "–", "none; step from the report's conditions"
    if folder.parent.name == "figures":
        return "jax", "–", "–", "–", "none; recordings run the JAX step"
    return "–", "–", "–", "–", "none"


def implementations(out: Path, pipe: Pipeline) -> list[tuple[str, ...]]:
    """(folder under out, step, skeleton, dots, device, provenance) of every stage folder and of the
    figures' and robustness reports' sub-folders, from their provenance.json ("–" where there is none)."""
    from experiments.store import provenance
    folders = [out / st.name for st in pipe.stages if (out / st.name).is_dir()]
    for tool in ("figures", "robustness"):  # a chain that has not reached them yet has neither
        if (out / tool) in folders:
            i = folders.index(out / tool) + 1
            folders[i:i] = sorted(p for p in (out / tool).iterdir() if p.is_dir())
    rows = []
    for folder in folders:
        f = folder / provenance.PROVENANCE_FILE
        if folder in (out / "figures", out / "robustness"):
            continue  # their sub-folders are the rows
        if not f.is_file():
            rows.append((folder.relative_to(out).as_posix(), *_unrecorded(folder)))
            continue
        prov = json.loads(f.read_text())
        p = prov.get("plant", {})
        d = p.get("device") or {}
        dots = "TF32" if "TF32" in str(p.get("dot_precision")) else "float32"
        dev = d.get("kind") or "?"
        rec = "reconstructed" if prov.get("reconstructed") else "recorded"
        backend = p.get("backend", "?")
        rows.append((folder.relative_to(out).as_posix(), p.get("step", "jax"),
                     "planar" if backend == "fused" else backend, dots, dev, rec))
    return rows


def _cell(s: str) -> str:
    return s.replace("|", "\\|").replace("\n", " ")


def render(out: Path, pipe: Pipeline, shown_out: str = "results/paper") -> str:
    legacy = tomllib.loads(LEGACY.read_text())
    rows = table_rows(out, pipe)
    lines = ["# Reproducing Song & Geyer 2015: the paper's numbers and ours", "",
             f"Generated by `neuromech reproduce --report` from the stage folders under `{shown_out}/` "
             "(`experiments/paper/`); a test regenerates it and fails on any difference, so edit the results or "
             "the generator, not this file. What the numbers mean and why they are what they are: "
             "`docs/findings.md`; the searches: `docs/search.md`; beyond the paper: `docs/beyond.md`.", "",
             "- Status. " + R.TOLERANCE, "- " + R.ACCEL,
             f"- Counted: a speed or a strategy counts where at least {pipe.counting['min_fraction']:.0%} of its runs "
             f"on the unseen ±2 cm courses (seeds {str(pipe.counting['seeds']).replace('-', '–')}) are on speed "
             "(Eq. (3a) success for a speed change), "
             f"and the same under each CPU ISA ({', '.join(pipe.counting['isas'])}); ISA runs made before 2026-12-22 "
             "recorded only the stage's fraction per ISA, which the column gives beside the count "
             "(`neuromech robustness RESULT [--change] [--isas ...]`, `results/paper/robustness/`).",
             "- Budget: `paper` is the paper's (w and K pop 64 × 400 generations, Δc pop 8 × 400, early stop "
             f"after {pipe.early_stop['patience']} generations without a gain of {pipe.early_stop['min_delta']} in "
             "any search's best J); `cpu` what fits a 2-core CPU; a folder \"moved in\" is the best committed "
             "result of that item from before the pipeline, with the budget it really ran at.",
             "- Running it: `neuromech reproduce --budget paper` runs every stage into `results/paper/` (a stage "
             "stopped by its time budget exits 3 and `--resume` continues it, as `neuromech run --max-minutes`); "
             "`--stage NAME` runs one; `--budget smoke --out DIR` runs the whole chain on tiny budgets, on the fused "
             "kernel: a test of the chain, not a result, and part of `make test` (`tests/test_pipeline.py`; where "
             "its time goes, on either step: `benchmarks/data/smoke_chain_2026-12-22.json`).", "",
             "| paper item | paper | ours | status | counted | command | machine, wall time, date | budget |",
             "|---|---|---|---|---|---|---|---|"]
    last = None
    for r in rows:
        cmd, mach, bud = provenance(out, r.stage, legacy) if r.stage != last else ("as above",) * 3
        cnt = r.counted if r.stage != last else "as above"
        last = r.stage
        lines.append("| " + " | ".join(_cell(x) for x in (r.item, r.paper, r.ours, f"**{r.status}**", cnt,
                                                          cmd, mach, bud)) + " |")
    n = {s: sum(r.status == s for r in rows) for s in ("reproduced", "partly", "missed")}
    lines += ["", f"{len(rows)} rows: {n['reproduced']} reproduced, {n['partly']} partly, {n['missed']} missed.", "",
              "## Stages", "",
              "| stage | folder | reads | budget this folder ran at |", "|---|---|---|---|"]
    for st in pipe.stages:
        folder = out / st.name
        reads = ", ".join(f"`{p}`" for p in st.inputs.values()) or "its config's seed"
        if not folder.is_dir():
            lines.append(f"| {st.name} | – | {reads} | not run |")
            continue
        sj = folder / "stage.json"
        d = json.loads(sj.read_text()) if sj.is_file() else None
        moved = out.resolve() == (REPO / "results" / "paper").resolve() and st.name in legacy
        at = (("moved in" if moved else "not finished (resumable)") if d is None
              else d["budget"] + ("" if d["status"] == "done" else " (stopped, resumable)"))
        if d is not None and d.get("start"):  # the budget's own start instead of the inputs
            reads = ", ".join(f"`{p}`" for p in d["start"].values()) + " (this budget's start)"
        lines.append(f"| {st.name} | `{shown_out}/{st.name}/` | {reads} | {at} |")
    lines += ["", "## Implementations of the step", "", IMPL_TEXT, "",
              "| folder | step | skeleton | dots | device | provenance |", "|---|---|---|---|---|---|"]
    lines += [f"| `{shown_out}/{f}/` | {s} | {b} | {d} | {dev} | {rec} |" for f, s, b, d, dev, rec in implementations(out, pipe)]
    lines += ["", "## Superseded", "",
              f"The CPU ladder route, the results of the body before the contact correction and the K searches "
              f"that `results/paper/K` replaced (`K_search`, `K_search_f32`, `K_search_f32b`) left `results/`; "
              f"commit {SUPERSEDED_AT} holds them (`git show {SUPERSEDED_AT}:results/K_search/best_K.json`), and "
              f"the hand-written version of this page is in commit {PREVIOUS_DOC_AT}. Results beyond the paper are "
              "in `results/beyond/`, each with a README saying what it adds.", ""]
    return "\n".join(lines)


def write(out: Path, doc: Path, pipe: Pipeline) -> Path:
    from optim import checkpoint
    doc.parent.mkdir(parents=True, exist_ok=True)
    shown = out.resolve().relative_to(REPO).as_posix() if out.resolve().is_relative_to(REPO) else out.as_posix()
    checkpoint.write_atomic(doc, render(out, pipe, shown))
    return doc
