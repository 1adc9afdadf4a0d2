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
    """PNG and SVG of `fig`; the same figure gives the same bytes (no date in either, the SVG's element ids
    from a fixed salt), so a figure made again from the same data leaves a committed file as it was."""
    import matplotlib

    paths = [res / f"{name}.png", res / f"{name}.svg"]
    with matplotlib.rc_context({"svg.hashsalt": "neuromech"}):
        for p in paths:
            meta = {"Date": None} if p.suffix == ".svg" else {"Software": None}
            fig.savefig(p, dpi=150 if p.suffix == ".png" else None, metadata=meta)
    return paths
