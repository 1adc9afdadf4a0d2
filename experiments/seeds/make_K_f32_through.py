"""Writes experiments/seeds/K_f32_through.json, the start of K_search_f32b: the float32 K of
`results/K_search_f32` run at the commands a + b v_tgt with a + 2.4 b = 2.44 and a + 3.9 b = 4.164 m/s
(`optim.maps.k_through`), still linear in v_tgt (Eq. 1).

Why: that K runs 2.38 m/s at 2.4 and levels off at 3.77 at 3.9, so Eq. (3a) success was out of reach
(the deceleration's first window, at 3.9, is K's alone). 4.164 is its speed map's command for 3.9 m/s
(`results/K_search_f32/speedmap.json`, flat 10 s runs); 2.44 rather than the map's 2.497, which
overshot to 2.46 m/s in the 30 s schedules. Replayed on the K search's three courses
(`neuromech replay`, 2026-12-17, 2-core CPU): the deceleration within 0.05 m/s of both targets on all
three, the acceleration on one (the other two fall just after the switch).

    python experiments/seeds/make_K_f32_through.py
"""
import json
import subprocess
from pathlib import Path

from neuromech import wparams
from optim import maps

ROOT = Path(__file__).resolve().parents[2]
SRC = "results/K_search_f32/best_K.json"
# the superseded K searches this reads left the tree; commit 85ad9b1ffbdc still holds them
HISTORY = "85ad9b1ffbdc565751f38794610263d6341c2bbb"


def from_history(rel: str) -> dict:
    """A committed result file as it was at HISTORY (`git show`), e.g. results/K_search_f32/best_K.json."""
    out = subprocess.run(["git", "show", f"{HISTORY}:{rel}"], cwd=ROOT, capture_output=True, text=True, check=True)
    return json.loads(out.stdout)
OUT = Path(__file__).resolve().parent / "K_f32_through.json"
SPEEDS, COMMANDS = (2.4, 3.9), (2.44, 4.164)  # m/s

if __name__ == "__main__":
    names = tuple(wparams.NAMES)
    src = from_history(SRC)
    pol = maps.k_through(maps.k_from_dict(src, maps.WSpace.from_wparams(), names), SPEEDS, COMMANDS)
    meta = {"from": SRC, "speeds": SPEEDS, "commands": COMMANDS,
            "made_by": "experiments/seeds/make_K_f32_through.py"}
    OUT.write_text(json.dumps({**maps.k_to_dict(pol, names), "meta": meta}, indent=2) + "\n")
    print(f"wrote {OUT}")
