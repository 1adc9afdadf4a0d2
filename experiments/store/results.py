"""Every file of a result folder, by name, with its reader and writer.

A result folder of `neuromech run` (default results/<config name>/) holds:
  config.resolved.json  the config as run (init paths relative to the repository root); `read_config`
                        refuses one that lacks a key of today's config (`experiments.store.provenance`)
  provenance.json       the plant it ran on and what it cost (`experiments.store.provenance`)
  history.csv           one row per generation and search (`HISTORY_COLUMNS`); `history_csv`, `read_history`
  best_measures.json    the measures of each best candidate on each of its scenarios
  w search:  sweep.json (index: v_tgt, file, best J, branch per search) and best_w.json (one speed)
             or best_w_v<v>.json (one per speed), each a named w JSON (`neuromech.wparams.save`)
  K search:  best_K.json (`optim.maps.k_to_dict`)
  dc search: best_dc.json, or best_dc_<strategy>_<schedule>.json per search ([dc] separately)
  checkpoints/          orbax checkpoints of the search state (git-ignored); `--resume` continues
  init/, pinned.json    the run's own copy of its [init] files (`experiments.store.pinning`)
  trajectory.npz, kcurve.json, speedmap.json, robustness.json, fig*.png/svg: written by the commands
                        of docs/figures.md and docs/beyond.md
The files of one generation are written together (`optim.checkpoint.write_together`): a stop by signal leaves either the
previous generation's set or the new one.
"""
from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from experiments.configs import config as config_mod
from experiments.store import provenance
from experiments.configs.config import Config
from neuromech import wparams
from optim import checkpoint, costs, maps

CONFIG_FILE = "config.resolved.json"
HISTORY_FILE = "history.csv"
MEASURES_FILE = "best_measures.json"
SWEEP_FILE = "sweep.json"
K_FILE = "best_K.json"
CHECKPOINTS = "checkpoints"
TRAJ_FILE = "trajectory.npz"
KCURVE_FILE = "kcurve.json"
SPEEDMAP_FILE = "speedmap.json"
# a folder holding any of these holds a result: a new run into it needs --resume or --overwrite
RESULT_FILES = (CONFIG_FILE, HISTORY_FILE, MEASURES_FILE, SWEEP_FILE, K_FILE, provenance.PROVENANCE_FILE)

HISTORY_COLUMNS = ("generation", "search", "v_tgt", "best_J", "mean_J", "sigma", "best_so_far", "wall_s",
                   "n_success", "n_steady", "n_double_stance", "n_non_steady", "n_fall")
MEASURE_FIELDS = ("fallen", "x_fall", "t_ds", "t_flight", "v_avg", "cost_of_transport", "d_steady",
                  "t_reach", "n_steps", "v_step", "step_len_mean", "v_wrong", "lim_per_stride",
                  "grf_peak", "grf_exc_mean")


# ---------------------------------------------------------------- the folder and its config
def result_dir(path: str | Path) -> Path:
    """The result folder of `path` (a folder, or a file inside one)."""
    p = Path(path)
    return p.parent if p.is_file() else p


def holds_result(folder: str | Path) -> list[str]:
    """The result files (`RESULT_FILES`, best_*.json) that `folder` holds; [] for none or no folder."""
    f = Path(folder)
    if not f.is_dir():
        return []
    return sorted({p.name for p in f.iterdir() if p.name in RESULT_FILES or
                   (p.name.startswith("best_") and p.suffix == ".json")})


def read_json(path: str | Path, what: str = "a JSON file"):
    """json.loads of `path`; ValueError naming the file when it is missing, unreadable or truncated."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ValueError(f"{path} does not exist") from None
    except OSError as e:
        raise ValueError(f"{path} cannot be read ({e.strerror})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not valid JSON ({what}; damaged or truncated? {e})") from None


def read_config(folder: str | Path) -> Config:
    """The `Config` a result folder was made with (its config.resolved.json), init paths absolute.

    ValueError when the folder does not exist, holds no config.resolved.json, holds a damaged one, or one
    that lacks a key of today's config (one line naming the file and the key: the value it ran with is
    not filled with today's default); ConfigError (naming the file and key) when it does not validate."""
    res = result_dir(folder)
    if not res.exists():
        raise ValueError(f"{res} does not exist")
    path = res / CONFIG_FILE
    if not path.is_file():
        raise ValueError(f"{res} holds no {CONFIG_FILE} (not a result folder of `neuromech run`)")
    data = read_json(path, "the resolved config of a run")
    if not isinstance(data, dict):
        raise ValueError(f"{path}: not a config (a JSON object), got a {type(data).__name__}")
    cfg = config_mod.validate(data, path)
    provenance.require_complete(data, cfg, path)
    return cfg.resolved(provenance.REPO_ROOT)  # stored paths are relative to the repository root


def config_text(cfg: Config) -> str:
    """config.resolved.json's text of `cfg`: every key, init paths relative to the repository root."""
    i = cfg.init
    rel = provenance.to_stored
    sw = tuple(rel(p) for p in i.w_sweep) if isinstance(i.w_sweep, tuple) else rel(i.w_sweep)
    stored = cfg.model_copy(update={"init": i.model_copy(update=dict(w=rel(i.w), K=rel(i.K), w_sweep=sw,
                                                                     dc=rel(i.dc)))})
    return stored.model_dump_json(indent=2) + "\n"


def write_config(out: Path, cfg: Config) -> None:
    checkpoint.write_atomic(Path(out) / CONFIG_FILE, config_text(cfg))


# ---------------------------------------------------------------- history.csv
def history_csv(rows: list[list]) -> str:
    """history.csv text of rows (one per generation and search, `HISTORY_COLUMNS`)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(HISTORY_COLUMNS)
    w.writerows(rows)
    return buf.getvalue()


def read_history(folder: str | Path) -> list[dict]:
    """The rows of a result's history.csv as dicts (strings)."""
    with open(Path(folder) / HISTORY_FILE) as f:
        return list(csv.DictReader(f))


# ---------------------------------------------------------------- best parameters and measures
def load_w(path: str | Path) -> np.ndarray:
    """A named w JSON (`neuromech.wparams.load`) as float32 (64,)."""
    return np.asarray(wparams.load(path), np.float32)



def read_sweep(folder: str | Path | Sequence[str | Path], steady_only: bool = True
               ) -> list[tuple[float, np.ndarray, float, int]]:
    """[(v_tgt, w, best J, branch)] of a w-sweep result folder (its sweep.json), or of several pooled.

    steady_only: keep the speeds whose best was steady running (Eq. (2a)); ValueError if none.
    """
    folders = [Path(folder)] if isinstance(folder, (str, Path)) else [Path(f) for f in folder]
    rows = []
    for fo in folders:
        idx = fo / "sweep.json"
        if not idx.is_file():
            raise ValueError(f"{fo} holds no sweep.json (the result folder of a w search)")
        d = read_json(idx, "the index of a w search")
        rows += [(float(v), load_w(fo / f), float(J), costs.BRANCH_NAMES.index(b))
                 for v, f, J, b in zip(d["v_tgt"], d["files"], d["best_J"], d["branch"])]
    if steady_only:
        rows = [r for r in rows if r[3] <= costs.STEADY]
        if not rows:
            raise ValueError(f"{[str(f) for f in folders]}: no speed reached steady running (branch 'steady'); "
                             "nothing to fit")
    return sorted(rows, key=lambda r: r[0])


def _jsonable(x):
    a = np.asarray(x)
    if a.dtype == bool:
        return a.tolist()
    if np.issubdtype(a.dtype, np.integer):
        return a.astype(int).tolist()
    a = a.astype(np.float64)
    return [v if math.isfinite(v) else str(v) for v in a.reshape(-1)] if a.ndim else (
        float(a) if math.isfinite(float(a)) else str(float(a)))


def measures_dict(m, i: int, j: int) -> dict:
    """The contract read-outs of measures m[(i, j)] as a JSON-ready dict (inf/nan as strings)."""
    return {f: _jsonable(np.asarray(getattr(m, f))[i, j]) for f in MEASURE_FIELDS if hasattr(m, f)}


def w_file(cfg: Config, i: int) -> str:
    return "best_w.json" if cfg.n_search == 1 else f"best_w_v{cfg.speeds[i]:.2f}.json"


def dc_file(cfg: Config, i: int) -> str:
    return "best_dc.json" if cfg.n_search == 1 else f"best_dc_{cfg.search_label(i)}.json"


def _json_text(obj) -> str:
    return json.dumps(obj, indent=2, allow_nan=True) + "\n"




def found_generation(history: list[list] | None, i: int, best_J: float) -> int | None:
    """The first generation of search i (history.csv's numbering, from 0) whose best-so-far J reached
    best_J: where the stored best was found. `generation` in a meta counts the generations done at the
    checkpoint that wrote the file, and moves on while the best stays. None without history rows for
    search i (an evaluation-only run)."""
    gs = [int(r[0]) for r in history or () if int(r[1]) == i and float(r[6]) <= best_J]
    return min(gs) if gs else None


def export(out: Path, cfg: Config, pmap, best_z, best_J, best_branch, best_m, generation: int,
           history: list[list] | None = None, prov: dict | None = None) -> list[Path]:
    """Write the best parameters and their measures (and history.csv of `history` rows, provenance.json of
    `prov`, if given), all together (`optim.checkpoint.write_together`). pmap: the search's stacked parameter map. Returns
    the files written."""
    out = Path(out)
    best_z, best_J, best_branch = np.asarray(best_z), np.asarray(best_J), np.asarray(best_branch)
    names = tuple(wparams.NAMES)
    files: dict[Path, str] = {}
    meta = lambda i: {"config": cfg.name, "generation": generation,
                      "found_generation": found_generation(history, i, float(best_J[i])),
                      "best_J": float(best_J[i]), "branch": costs.BRANCH_NAMES[int(best_branch[i])]}
    if cfg.search == "w":
        names_w = []
        for i in range(cfg.n_search):
            # jitted, as the search maps z inside its jitted generation: eager float32 ops round
            # differently (no fused multiply-add), and a one-ulp w replays another gait
            w = np.asarray(jax.jit(maps.unstack(pmap, i).w)(jnp.asarray(best_z[i])), np.float64)
            files[out / w_file(cfg, i)] = wparams.text(w, {**meta(i), "v_tgt": cfg.speeds[i]}, where=str(out / w_file(cfg, i)))
            names_w.append(w_file(cfg, i))
        files[out / SWEEP_FILE] = _json_text({
            "v_tgt": list(cfg.speeds), "files": names_w, "best_J": [float(J) for J in best_J],
            "branch": [costs.BRANCH_NAMES[int(b)] for b in best_branch]})
    elif cfg.search == "K":
        pol = jax.jit(maps.unstack(pmap, 0).policy)(jnp.asarray(best_z[0]))
        files[out / K_FILE] = _json_text({**maps.k_to_dict(pol, names), "meta": meta(0)})
    else:
        for i, (strat, _) in enumerate(cfg.dc_groups()):
            dc = np.asarray(jax.jit(maps.unstack(pmap, i).dc)(jnp.asarray(best_z[i])))
            files[out / dc_file(cfg, i)] = _json_text({**maps.dc_to_dict(dc, strat), "meta": meta(i)})
    lab = [[s.label for s in per] for per in cfg.scenario_specs()]
    files[out / MEASURES_FILE] = _json_text({
        "generation": generation,
        "searches": [{"best_J": float(best_J[i]), "branch": costs.BRANCH_NAMES[int(best_branch[i])],
                      "scenarios": {lab[i][j]: measures_dict(best_m, i, j) for j in range(len(lab[i]))}}
                     for i in range(len(lab))]})
    if history is not None:
        files[out / HISTORY_FILE] = history_csv(history)
    if prov is not None:
        files[out / provenance.PROVENANCE_FILE] = provenance.text(prov)
    checkpoint.write_together(files)
    return list(files)


def read_measures(folder: str | Path) -> dict:
    """best_measures.json of a result folder ({} when it has none)."""
    p = Path(folder) / MEASURES_FILE
    return read_json(p, "the measures of the best candidates") if p.is_file() else {}


# ---------------------------------------------------------------- trajectory.npz
def save_trajectory(path: str | Path, data: dict) -> Path:
    """Write a trajectory dict (arrays with a leading rollout axis, `meta` a JSON string) atomically."""
    path = Path(path)
    data = {**data, "meta": np.array(json.dumps(meta_of(data)))}
    checkpoint.atomic_via(path, lambda tmp: np.savez_compressed(tmp, **data))
    return path


def meta_of(d: dict) -> dict:
    """A trajectory's meta as a dict (stored as a JSON string in the npz)."""
    m = d.get("meta", {})
    return m if isinstance(m, dict) else json.loads(str(m))


def load_trajectory(path: str | Path) -> dict:
    """trajectory.npz as a dict of arrays (leading axis = rollout) plus `meta` (a dict)."""
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    d["meta"] = meta_of(d)
    missing = [k for k in ("t", "qpos", "phi", "tau", "grf", "v_step", "v_tgt", "label") if k not in d]
    if missing:
        raise ValueError(f"{path}: not a trajectory file (missing {missing})")
    return d
