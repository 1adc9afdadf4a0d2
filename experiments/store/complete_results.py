"""One-off (re-runnable): complete the committed results' stored configs and write their provenance.json.

    python -m experiments.store.complete_results [--check]

Results committed before `experiments.store.provenance` existed lack two things:
1. Config keys added after they ran. `results.read_config` refuses a stored config that lacks a key
   (today's default may be another plant: `muscle_substeps` 8 against the 1 that results/paper/staging
   ran with), so each missing key is filled here with the value the result ran with, from `KEY_HISTORY`
   (the commit that added the key and the behaviour before it). A key missing from that table stops the
   script: whoever adds a Config key adds its row here and runs this again.
2. provenance.json: written here from `RECONSTRUCTED` (each result's commit, device and wall time as its
   commit message and docs/REPRODUCTION.md at commit 85ad9b1 state them), marked `reconstructed`.
Every other result folder in the checkout (`run_folders`: a config.resolved.json under results/ or
tests/data/ that git does not ignore, stored by a run with its own provenance.json) gets step 1 alone: a
key added after its run is filled from `KEY_HISTORY` as above, its provenance left as the run wrote it.
It also rewrites the absolute paths of config.resolved.json and init/pinned.json relative to the
repository root, through the folder moves of commit 099b3f0 (`MOVED`). --check: change nothing, exit 1
when a file would change.
"""
from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from experiments.configs import config as config_mod  # noqa: E402
from experiments.store import provenance, results  # noqa: E402
from optim import checkpoint  # noqa: E402

# key -> (commit that added it, the value a result made before it ran with, why)
KEY_HISTORY = {
    "substeps": ("ee9d889", 1, "one plant step per dt before plant substeps existed"),
    "muscle_substeps": ("29c3f49", 1, "one muscle update per plant step before muscle substeps existed"),
    "terrain.amp": ("b05e3ff", 0.02, "the rough section was always +-2 cm before the key"),
    "robust": ("d7ebdcf", None, "no ensemble before [robust]"),
    "limit_weight": ("8b684e0", 0.0, "no joint-stop term before the key"),
    "grf_weight": ("7115cc9", 0.0, "no ground-force term before the key"),
    "cadence_weight": ("f8424d2", 0.0, "no cadence term before the key"),
    "cadence_target": ("f8424d2", 2.8, "unused: cadence_weight 0"),
    "lean_weight": ("f8424d2", 0.0, "no trunk-lean term before the key"),
    "lean_target_deg": ("f8424d2", 0.0, "unused: lean_weight 0"),
    "lean_sd_weight": ("f8424d2", 0.0, "no trunk-lean variation term before the key"),
    "speed_weight": ("b8dd806", 0.0, "no speed-hold term before the key"),
    "ankle_reference": ("b8dd806", "sole", "phi_a to the sole, as the plant always measured it"),
    "swing_leg_angle": ("b8dd806", "muscle", "the swing maps read the muscle lengths (NT-lib), as always"),
    "ankle_dorsiflexion_stop_deg": ("cde6c1f", 20.0, "the facts' ankle stop, phi_a < 70 deg, as always"),
}

# the folder moves of 099b3f0 (results/<old> -> new); removed folders stay named as they were (commit 85ad9b1)
MOVED = {
    "results/w_3ms_stage1": "results/paper/staging", "results/w_3ms_rough": "results/paper/runner_3ms",
    "results/w_sweep": "results/paper/w_sweep", "results/K_search_f32c": "results/paper/K",
    "results/dc_table": "results/paper/table1", "results/dc_table_constrained": "results/paper/table1_constrained",
    "results/fig6_tracking": "results/paper/fig6", "results/push_acc": "results/paper/push_acc",
    "results/push_dec": "results/paper/push_dec", "results/dc_combined": "results/beyond/dc_combined",
    "results/w_fig3_soft_cpu": "results/beyond/w_fig3_soft", "results/K_search_f32d_cpu": "results/beyond/K_switch_jitter",
}
OLD_ROOTS = ("/work/main/",)  # the checkout the committed results were made in

CPU = {"platform": "cpu", "kind": "2-core x86-64 CPU (model not recorded)", "isa": "native", "count": 1}
H100 = {"platform": "gpu", "kind": "NVIDIA H100", "isa": None, "count": 1}
SRC = "docs/REPRODUCTION.md at 85ad9b1"
# folder -> commit that stored it, device, dots, wall time (s; None: history.csv's last wall_s), where from
RECONSTRUCTED = {
    "results/paper/staging": ("1cfb2af", CPU, provenance.DOT_PRECISION, None, f"{SRC}: 2-core CPU (shared), 17 min"),
    "results/paper/runner_3ms": ("6fd5c1e", CPU, provenance.DOT_PRECISION, None,
                                 f"{SRC}: 2-core CPU (shared), 46 min, 2026-12-17"),
    "results/paper/w_sweep": ("25b55cc", H100, provenance.DOT_TF32, None,
                              f"{SRC}: one NVIDIA H100, 508 s of search, searched with TF32 dots"),
    "results/paper/K": ("d0e400d", CPU, provenance.DOT_PRECISION, 36.0,
                        f"{SRC}: 2-core CPU, 36 s (evaluation at generation 0 of a constructed K)"),
    "results/paper/table1": ("2acc663", CPU, provenance.DOT_PRECISION, None, f"{SRC}: 2-core CPU, 92 min"),
    "results/paper/table1_constrained": ("94ed3eb", CPU, provenance.DOT_PRECISION, None, f"{SRC}: 2-core CPU, 22 min"),
    "results/paper/fig6": ("2acc663", CPU, provenance.DOT_PRECISION, 120.0, f"{SRC}: 2-core CPU, 2 min (evaluation)"),
    "results/paper/push_acc": ("86d31d8", CPU, provenance.DOT_PRECISION, 60.0,
                               f"{SRC}: 2-core CPU beside a search, 1 min (evaluation)"),
    "results/paper/push_dec": ("86d31d8", CPU, provenance.DOT_PRECISION, 60.0,
                               f"{SRC}: 2-core CPU beside a search, 1 min (evaluation)"),
    "results/beyond/dc_combined": ("697f708", CPU, provenance.DOT_PRECISION, None, f"{SRC}: 2-core CPU, 24 min"),
    "results/beyond/w_fig3_soft": ("4c329c7", CPU, provenance.DOT_PRECISION, None, f"{SRC}: 2-core CPU, 53 min"),
    "results/beyond/K_switch_jitter": ("18130b2", CPU, provenance.DOT_PRECISION, None,
                                       f"{SRC}: 2-core CPU, about 6 min per generation"),
}
CONTACT_FIX = "6eb43fd"  # one-sided contact; every result above was made at or after it (checked below)


def git(*a) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *a], capture_output=True, text=True, check=True).stdout.strip()


def stored_path(p: str | None) -> str | None:
    """An old absolute path as the repository-relative path of today's tree."""
    if p is None:
        return None
    for r in OLD_ROOTS:
        if p.startswith(r):
            p = p[len(r):]
    for old, new in MOVED.items():
        if p == old or p.startswith(old + "/"):
            return new + p[len(old):]
    return p


def complete(data: dict, where: str) -> tuple[dict, list[str]]:
    """The stored config with every missing key filled from KEY_HISTORY; (config dict, notes)."""
    cfg = config_mod.validate(data, where)
    notes = []
    for key in provenance.missing_keys(data, json.loads(cfg.model_dump_json())):
        if key not in KEY_HISTORY:
            raise SystemExit(f"{where}: lacks {key}, which KEY_HISTORY does not know: add the value results made "
                             f"before it ran with")
        commit, value, why = KEY_HISTORY[key]
        *parents, leaf = key.split(".")
        node = data
        for p in parents:
            node = node[p]
        node[leaf] = value
        notes.append(f"{key} = {json.dumps(value)} ({why}; key added in {commit})")
    init = data["init"]
    for k in ("w", "K", "dc"):
        init[k] = stored_path(init[k])
    sw = init["w_sweep"]
    init["w_sweep"] = [stored_path(x) for x in sw] if isinstance(sw, list) else stored_path(sw)
    return data, notes


def history_cost(folder: Path) -> tuple[int, float | None]:
    rows = list(csv.DictReader((folder / results.HISTORY_FILE).open())) if (folder / results.HISTORY_FILE).is_file() else []
    if not rows:
        return 0, None
    return max(int(r["generation"]) for r in rows) + 1, max(float(r["wall_s"]) for r in rows)


def jax_version(commit: str) -> str | None:
    """The jax requirement of pyproject.toml at `commit` (the version itself was not recorded)."""
    for line in git("show", f"{commit}:pyproject.toml").splitlines():
        if line.strip().startswith('"jax>=') or line.strip().startswith('"jax=='):
            return f"{line.strip().strip(chr(34) + ',')} (pyproject.toml; version not recorded)"
    return None


NOTES_START = "made before provenance.json existed"  # how the notes of a provenance.json written here begin


def written_here(prov: dict | None) -> bool:
    """Whether a provenance.json was written by this script (which may write it again): one a run wrote is
    never replaced, even one with a key set after the run (its `reconstructed` names that key)."""
    return prov is not None and str(prov.get("notes", "")).startswith(NOTES_START)


def provenance_of(folder: str, cfg, notes: list[str]) -> dict:
    commit, device, dots, wall, source = RECONSTRUCTED[folder]
    full = git("rev-parse", commit)
    if subprocess.run(["git", "-C", str(ROOT), "merge-base", "--is-ancestor", CONTACT_FIX, full]).returncode != 0:
        raise SystemExit(f"{folder}: stored in {commit}, before the one-sided contact ({CONTACT_FIX}): say which law")
    gens, hist_wall = history_cost(ROOT / folder)
    wall_s = wall if wall is not None else hist_wall
    return {
        "format": provenance.FORMAT, "config": cfg.name,
        "plant": {"code": {"commit": full, "dirty": None}, **{k: getattr(cfg, k) for k in provenance.CONFIG_PLANT_KEYS},
                  "step": "jax", "contact": provenance.CONTACT_MODEL, "dot_precision": dots, "device": device,
                  "jax": jax_version(commit)},
        "cost": {"generations": gens, "generations_planned": cfg.generations, "population": cfg.population,
                 "searches": cfg.n_search, "wall_s": wall_s, "machine": device["kind"], "runs": []},
        "reconstructed": ["plant.code", "plant.contact", "plant.dot_precision", "plant.device", "plant.jax",
                          "cost.wall_s", "cost.machine", *[f"config.{n.split(' = ')[0]}" for n in notes]],
        "notes": (f"{NOTES_START}; reconstructed by python -m experiments.store.complete_results: code = the "
                  f"commit that stored the result (the run used its code or its parent's), contact from the commit "
                  f"order (after {CONTACT_FIX}), device, dots and wall time from {source}; wall_s of history.csv "
                  f"where it has rows; config_filled: the stored config's keys filled with the values it ran with"),
        "config_filled": notes,
    }


def run_folders() -> list[str]:
    """Result folders outside RECONSTRUCTED (repository-relative): each config.resolved.json under results/
    or tests/data/ that git does not ignore."""
    found = sorted(str(p.parent.relative_to(ROOT)) for d in ("results", "tests/data")
                   for p in (ROOT / d).rglob(results.CONFIG_FILE))
    ignored = set(subprocess.run(["git", "-C", str(ROOT), "check-ignore", *found], capture_output=True,
                                 text=True).stdout.split()) if found else set()
    return [f for f in found if f not in RECONSTRUCTED and f not in ignored and "checkpoints" not in f]


def main(check: bool = False) -> int:
    changed = []
    for folder in run_folders():  # step 1 only: the keys added after the run
        cpath = ROOT / folder / results.CONFIG_FILE
        data, notes = complete(json.loads(cpath.read_text()), str(cpath))
        text = results.config_text(config_mod.validate(data, cpath))
        if notes and cpath.read_text() != text:
            changed.append(str(cpath.relative_to(ROOT)))
            if not check:
                checkpoint.write_atomic(cpath, text)
    for folder in RECONSTRUCTED:
        res = ROOT / folder
        cpath = res / results.CONFIG_FILE
        data, notes = complete(json.loads(cpath.read_text()), str(cpath))
        cfg = config_mod.validate(data, cpath)
        files = {cpath: results.config_text(cfg)}
        man = res / "init" / "pinned.json"
        if man.is_file():
            m = json.loads(man.read_text())
            for ent in m.values():
                s = ent["source"]
                ent["source"] = [stored_path(x) for x in s] if isinstance(s, list) else stored_path(s)
            files[man] = json.dumps(m, indent=2) + "\n"
        old_prov = provenance.read(res)
        ours = written_here(old_prov)
        prov = provenance_of(folder, cfg, notes)
        if ours:  # keep what an earlier completion filled
            prov["config_filled"] = old_prov.get("config_filled", []) + notes
            prov["reconstructed"] = list(dict.fromkeys(old_prov["reconstructed"] + prov["reconstructed"]))
        if old_prov is None or ours:
            files[res / provenance.PROVENANCE_FILE] = provenance.text(prov)
        for p, text in files.items():
            if not p.is_file() or p.read_text() != text:
                changed.append(str(p.relative_to(ROOT)))
                if not check:
                    checkpoint.write_atomic(p, text)
    for c in changed:
        print(("would change " if check else "wrote ") + c)
    return 1 if check and changed else 0


if __name__ == "__main__":
    sys.exit(main(check="--check" in sys.argv[1:]))
