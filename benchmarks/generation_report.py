#!/usr/bin/env python
"""A search generation's wall time on each implementation of the step, from short `neuromech run` folders.

    python benchmarks/generation_report.py --out benchmarks/data/generations_X.json FOLDER...  # collect
    python benchmarks/generation_report.py benchmarks/data/generations_X.json                  # markdown rows

Each FOLDER is `neuromech run CONFIG --backend B --generations G` (`benchmarks/gpu_paper.sh`'s `gen` items,
or a `stage` item's search): history.csv holds the wall time since the run started at the end of each
generation, so generation 0 includes compiling and later ones are the generation alone. The JSON keeps what
the folder says (config, implementation, device, rollouts per generation, the times), not the folder.
"""
from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
from pathlib import Path


def collect(folder: Path) -> dict:
    cfg = json.loads((folder / "config.resolved.json").read_text())
    prov = json.loads((folder / "provenance.json").read_text())
    walls: dict[int, float] = {}
    searches = set()
    with open(folder / "history.csv") as f:
        for r in csv.DictReader(f):
            walls[int(r["generation"])] = float(r["wall_s"])  # one row per search, the same wall time
            searches.add(r["search"])
    g = sorted(walls)
    per_gen = [walls[b] - walls[a] for a, b in zip(g, g[1:])]
    n_search = len(searches) if cfg.get("search") == "w" else 1  # a w sweep: one search per speed
    columns = len(cfg["terrain"].get("seeds") or [0]) * max(1, len(cfg.get("schedule") or []))
    plant = prov["plant"]
    return {"config": cfg["name"], "backend": cfg["backend"], "step": plant.get("step"),
            "device": plant["device"]["kind"], "platform": plant["device"]["platform"],
            "machine": prov["cost"]["machine"], "commit": plant["code"]["commit"], "date": prov["cost"]["runs"][-1]["ended"][:10],
            "population": cfg["population"], "searches": n_search,
            "rollouts_per_generation": cfg["population"] * n_search * columns, "t_sim": cfg["t_sim"],
            "first_generation_s": walls[g[0]], "generation_s": per_gen}


def rows(d: dict) -> list[str]:
    out = ["| config | implementation | device | rollouts per generation × s simulated | first generation (compiles), s "
           "| later generations, s (median) | simulated s / wall s |", "|---|---|---|---|---|---|---|"]
    for r in d["rows"]:
        med = statistics.median(r["generation_s"]) if r["generation_s"] else float("nan")
        impl = "JAX step" if r["step"] == "jax" else "fused kernel"
        out.append(f"| `{r['config']}` | {impl} ({r['backend']}) | {r['device']} | {r['rollouts_per_generation']} × "
                   f"{r['t_sim']:g} | {r['first_generation_s']:.1f} | {med:.1f} (of {len(r['generation_s'])}) | "
                   f"{r['rollouts_per_generation'] * r['t_sim'] / med:.0f} |")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("paths", nargs="+", type=Path)
    p.add_argument("--out", type=Path, help="collect the folders into this JSON file")
    p.add_argument("--command", default="", help="with --out: the command that made the folders")
    a = p.parse_args(argv)
    if a.out:
        d = {"command": a.command, "rows": [collect(f) for f in a.paths]}
        a.out.write_text(json.dumps(d, indent=1) + "\n")
        print("\n".join(rows(d)))
        return 0
    for f in a.paths:
        d = json.loads(f.read_text())
        print(f"Command: `{d['command']}`\n" if d.get("command") else "", end="")
        print("\n".join(rows(d)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
