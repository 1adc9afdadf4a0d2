"""`neuromech results`: every result folder under a root as one table row, from its stored files only.

Columns: folder; item (the paper item of its stage in experiments/paper/pipeline.toml, or "beyond: " and
the first line of the folder's README.md); speeds (m/s, its targets); outcome (branch counts of the
stored bests, e.g. "26 steady" or "9 success, 1 fall"); provenance (the plant it ran on, from
provenance.json: device, the implementation of the step (jax or fused), dots, muscle substeps; "reconstructed" where that was filled in afterwards;
"none" without one); generations (done / planned); wall (the search's wall time). Nothing is simulated.
"""
from __future__ import annotations

import json
import tomllib
from collections import Counter
from pathlib import Path

from experiments.store import provenance, results

PIPELINE = provenance.REPO_ROOT / "experiments" / "paper" / "pipeline.toml"
COLUMNS = ("folder", "item", "speeds (m/s)", "outcome", "provenance", "generations", "wall")


def stage_items(path: Path = PIPELINE) -> dict[str, str]:
    """{stage name: paper item} of the pipeline file ({} when there is none)."""
    if not path.is_file():
        return {}
    return {s["name"]: s.get("item", "") for s in tomllib.loads(path.read_text()).get("stage", [])}


def folders(root: str | Path) -> list[Path]:
    """Result folders (those holding config.resolved.json) under root, sorted."""
    return sorted(p.parent for p in Path(root).rglob(results.CONFIG_FILE) if results.CHECKPOINTS not in p.parts)


def _item(folder: Path, items: dict[str, str]) -> str:
    parts = folder.resolve().parts
    if "beyond" in parts:
        readme = folder / "README.md"
        first = next((ln.strip("# ").strip() for ln in readme.read_text().splitlines() if ln.strip()), "") \
            if readme.is_file() else ""
        return f"beyond: {first}" if first else "beyond"
    if "paper" in parts:
        return items.get(folder.name, f"paper stage {folder.name}")
    return ""


def _speeds(cfg) -> str:
    v = cfg.speeds if cfg.search == "w" else sorted({x for s in cfg.schedule for x in s.v_tgt})
    if not v:
        return ""
    if len(v) > 3:
        return f"{min(v):g} ... {max(v):g} ({len(v)})"
    return ", ".join(f"{x:g}" for x in v) if cfg.search == "w" else " <-> ".join(f"{x:g}" for x in v)


def _outcome(folder: Path) -> str:
    m = results.read_measures(folder)
    n = Counter(s.get("branch", "?") for s in m.get("searches", []))
    return ", ".join(f"{c} {b}" for b, c in n.most_common()) if n else "no measures"


def _provenance(prov: dict | None) -> str:
    if prov is None:
        return "none"
    p = prov.get("plant", {})
    d = p.get("device") or {}
    dev = "GPU " + d.get("kind", "?") if d.get("platform") not in (None, "cpu") else "CPU"
    dots = "TF32" if "TF32" in str(p.get("dot_precision")) else "f32"
    code = (p.get("code") or {}).get("commit") or "?"
    dirty = "+dirty" if (p.get("code") or {}).get("dirty") else ""
    rec = ", reconstructed" if prov.get("reconstructed") else ""
    step = p.get("step", "jax")  # the implementation of the step (docs/model.md, Implementations)
    return f"{dev}, {step} step, {dots} dots, {p.get('muscle_substeps')} muscle substeps, {code[:7]}{dirty}{rec}"


def _wall(s) -> str:
    if s is None:
        return "?"
    s = float(s)
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.0f} min" if s < 7200 else f"{s / 3600:.1f} h"


def row(folder: Path, items: dict[str, str], root: Path) -> dict[str, str]:
    """One table row of a result folder; a folder that cannot be read says why in its outcome."""
    name = str(folder.relative_to(root)) if folder.is_relative_to(root) else str(folder)
    try:
        cfg = results.read_config(folder)
        prov = provenance.read(folder)
    except ValueError as e:
        return dict.fromkeys(COLUMNS, "") | {"folder": name, "outcome": f"unreadable: {str(e)[:120]}"}
    cost = (prov or {}).get("cost", {})
    hist = results.read_history(folder) if (folder / results.HISTORY_FILE).is_file() else []
    done = cost.get("generations", (max(int(r["generation"]) for r in hist) + 1) if hist else 0)
    wall = cost.get("wall_s", max((float(r["wall_s"]) for r in hist), default=None))
    return {"folder": name, "item": _item(folder, items), "speeds (m/s)": _speeds(cfg), "outcome": _outcome(folder),
            "provenance": _provenance(prov), "generations": f"{done} / {cfg.generations}", "wall": _wall(wall)}


def table(root: str | Path = "results") -> str:
    """The Markdown table of every result folder under root."""
    root = Path(root).resolve()
    items = stage_items()
    rows = [row(f, items, root) for f in folders(root)]
    if not rows:
        return f"no result folders under {root}"
    cell = lambda s: str(s).replace("|", "\\|")
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(cell(r[c]) for c in COLUMNS) + " |" for r in rows]
    return "\n".join(lines)


def as_json(root: str | Path = "results") -> str:
    root = Path(root).resolve()
    items = stage_items()
    return json.dumps([row(f, items, root) for f in folders(root)], indent=2)
