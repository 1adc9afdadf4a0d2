"""A run's own copy of the files its `[init]` names (`RESULT/init/`).

Why: the files a search starts from belong to other results (`results/K_search/best_K.json`, a w sweep's
`sweep.json` and `best_w_*.json`), and those are rewritten at every checkpoint of their own run. A
search's CMA-ES state and `best_z` are offsets from the start those files give, and a dc result stores
only Δc on top of its init K. So `--resume`, `replay`, `robustness` and the plots read the run's copy,
never the upstream file: an upstream run that moved on cannot change what a result means.

Layout: `RESULT/init/pinned.json` (per init key: `source` as in the config, `copy` relative to
`RESULT/init/`, `sha256` of the copies) and the copies `w.json`, `K.json`, `dc.json`,
`w_sweep/<i>/` (each folder's `sweep.json`, the w files it lists, and its `best_measures.json` for the
plots). A result written before pinning
has no `init/`; readers then fall back to the files the config names.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Callable

from experiments.store.provenance import from_stored, to_stored

PIN_DIR = "init"
MANIFEST = "pinned.json"
_FILE_KEYS = ("w", "K", "dc")  # init keys that name one JSON file; w_sweep names folders


def sha(paths) -> str:
    h = hashlib.sha256()
    for p in paths:
        h.update(Path(p).read_bytes())
    return h.hexdigest()


def _sweep_files(folder: Path, key: str, where: str) -> list[Path]:
    """sweep.json and the w files it lists (what `runner.read_sweep` reads)."""
    idx = folder / "sweep.json"
    if not idx.is_file():
        raise ValueError(f"{where}: {key} = {folder}: holds no sweep.json (the result folder of a w search)")
    files = [idx] + [folder / f for f in json.loads(idx.read_text())["files"]]
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        raise ValueError(f"{where}: {key} = {folder}: the files {missing} of its sweep.json are missing")
    return files


def _live(cfg, where: str) -> dict:
    """{key: (source, [files])} of what cfg.init names now; a missing file names the key."""
    out = {}
    for k in _FILE_KEYS:
        p = getattr(cfg.init, k)
        if p is not None:
            if not Path(p).is_file():
                raise ValueError(f"{where}: init.{k} = {p}: no such file")
            out[k] = (p, [Path(p)])
    sw = cfg.init.w_sweep
    if sw is not None:
        folders = list(sw) if isinstance(sw, tuple) else [sw]
        out["w_sweep"] = (sw, [_sweep_files(Path(f), "init.w_sweep", where) for f in folders])
    return out


def check(cfg, where: str = "config") -> None:
    """ValueError naming `where` and the key when a file cfg.init names is missing (nothing is copied)."""
    _live(cfg, where)


def _same_source(a, b) -> bool:
    # stored sources are relative to the repository root (experiments.store.provenance.to_stored)
    norm = lambda s: [from_stored(x) for x in s] if isinstance(s, (list, tuple)) else from_stored(s)
    return norm(a) == norm(b)


def read_manifest(out: str | Path) -> dict | None:
    f = Path(out) / PIN_DIR / MANIFEST
    return json.loads(f.read_text()) if f.is_file() else None


def pinned(cfg, out: str | Path):
    """cfg with its init pointing at the copies in out/init/ (cfg itself where out has none)."""
    man = read_manifest(out)
    if man is None:
        return cfg
    root = Path(out).resolve() / PIN_DIR
    upd = {}
    for k, ent in man.items():
        if not _same_source(ent["source"], getattr(cfg.init, k)):
            raise ValueError(f"{root / MANIFEST}: init.{k} was pinned from {ent['source']}, but the config names "
                             f"{getattr(cfg.init, k)}")
        c = ent["copy"]
        upd[k] = tuple(str(root / x) for x in c) if isinstance(c, list) and isinstance(ent["source"], list) \
            else str(root / (c[0] if isinstance(c, list) else c))
    for k in (*_FILE_KEYS, "w_sweep"):
        if getattr(cfg.init, k) is not None and k not in upd:
            raise ValueError(f"{root / MANIFEST}: init.{k} is not pinned")
    return cfg.model_copy(update={"init": cfg.init.model_copy(update=upd)})


def _copy_into(root: Path, live: dict) -> dict:
    """Copy the live files into root; the manifest, hashed from the copies (the bytes the run reads)."""
    man = {}
    for k, (src, files) in live.items():
        if k == "w_sweep":
            copies, hashed = [], []
            for i, group in enumerate(files):
                d = root / "w_sweep" / str(i)
                d.mkdir(parents=True)
                for f in group:
                    shutil.copyfile(f, d / f.name)
                    hashed.append(d / f.name)
                bm = group[0].parent / "best_measures.json"  # not read by a search; kept for the Fig. 4 rows
                if bm.is_file():
                    shutil.copyfile(bm, d / bm.name)
                copies.append(f"w_sweep/{i}")
            man[k] = {"source": [to_stored(x) for x in src] if isinstance(src, tuple) else to_stored(src), "copy": copies,
                      "sha256": sha(hashed)}
        else:
            shutil.copyfile(files[0], root / f"{k}.json")
            man[k] = {"source": to_stored(src), "copy": f"{k}.json", "sha256": sha([root / f"{k}.json"])}
    return man


def _report_changes(cfg, out: Path, man: dict, log: Callable[[str], None]) -> None:
    """A resumed run reads its copy; an upstream file that changed or went missing is only reported."""
    for k, ent in man.items():
        try:
            src, files = _live(cfg, "upstream").get(k, (None, []))
            flat = [f for g in files for f in g] if k == "w_sweep" else files
            if flat and sha(flat) != ent["sha256"]:
                log(f"init.{k} ({src}) changed since this run started; it goes on from its own copy "
                    f"({out / PIN_DIR})")
        except (ValueError, OSError):
            log(f"init.{k} ({ent['source']}) is missing now; the run goes on from its own copy ({out / PIN_DIR})")


def pin(cfg, out: str | Path, *, keep: bool = False, where: str = "config",
        log: Callable[[str], None] | None = None):
    """Copy the files cfg.init names into out/init/ and return `pinned(cfg, out)`.

    keep (a resumed run): an existing copy stays, so the search goes on from the start it had, and the
    upstream files are not needed; one that changed or is missing is only reported. Without keep (a fresh
    run) the copy is made anew: built beside out/init/ and renamed into place, so a kill leaves either the
    old copy or the new one, never a part."""
    out = Path(out)
    man = read_manifest(out)
    if keep and man is not None:
        if log is not None:
            _report_changes(cfg, out, man, log)
        return pinned(cfg, out)
    live = _live(cfg, where)
    if keep and log is not None and live:
        log(f"{out} has no pinned init (a run from before pinning): pinning the current files of [init]; if "
            "they changed since its generation 0, the resumed search is not the one it would have been")
    out.mkdir(parents=True, exist_ok=True)
    root = out / PIN_DIR
    tmp = Path(tempfile.mkdtemp(prefix=".init-new-", dir=out))
    try:
        (tmp / MANIFEST).write_text(json.dumps(_copy_into(tmp, live), indent=2) + "\n")
        old = out / f".init-old-{tmp.name.removeprefix('.init-new-')}"
        if root.exists():
            os.replace(root, old)
        os.replace(tmp, root)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    shutil.rmtree(old, ignore_errors=True)
    return pinned(cfg, out)
