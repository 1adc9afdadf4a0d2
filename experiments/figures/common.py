"""What every figure module of `experiments.figures.plots` shares: a matplotlib figure made without pyplot (no
global state, no display needed), and its saving as PNG and SVG side by side. Apart so that each figure family imports it without importing `experiments.figures.plots`,
which imports them all.
"""
from __future__ import annotations

from pathlib import Path


def figure(w: float, h: float):
    from matplotlib.figure import Figure
    return Figure(figsize=(w, h), layout="constrained")


def save(fig, res: Path, name: str) -> list[Path]:
    paths = [res / f"{name}.png", res / f"{name}.svg"]
    for p in paths:
        fig.savefig(p, dpi=150 if p.suffix == ".png" else None)
    return paths
