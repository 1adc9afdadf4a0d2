"""Writes experiments/seeds/K_mix.json, the start of K_search_f32c: the linear K through the w that
`results/K_search_f32` gives at the command 2.46 m/s (taken as 2.4) and the w that `results/K_search_f32b`
gives at 3.9 m/s (`optim.maps.k_from_w` on the two points; still w = K [1, v_tgt], Eq. 1).

Why: each of the two float32 K searches stalled in the Eq. (3) steady branch with one end right and the
other wrong. K_search_f32 runs 2.38 m/s at 2.4 and decelerates, but levels off at 3.77 when asked for
3.9; K_search_f32b accelerates to 3.86, but runs 2.49 m/s at 2.4. The line through the good ends,
replayed on the K search's three courses (`neuromech replay`, 2026-12-17, 2-core CPU), is the first K in
the Eq. (3a) success branch. On ten courses (seeds 0-9, the search's config with generations 0): every
window within 0.05 m/s of its target on all ten, no fall; acceleration 2.40-2.43 -> 3.86 m/s,
deceleration 3.86 -> 2.43-2.44 m/s. The command for the slow end trades falls against speed: with
K_search_f32's w at 2.43 the acceleration falls at the switch on two of the ten courses (seeds 3, 9), at
2.40 on four; at 2.46 none falls, but the deceleration ends 0.04 m/s fast.

    python experiments/seeds/make_K_mix.py
"""
import json
import subprocess
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from neuromech import wparams
from optim import maps

ROOT = Path(__file__).resolve().parents[2]
LOW, HIGH = "results/K_search_f32/best_K.json", "results/K_search_f32b/best_K.json"
# the superseded K searches this reads left the tree; commit 85ad9b1ffbdc still holds them
HISTORY = "85ad9b1ffbdc565751f38794610263d6341c2bbb"


def from_history(rel: str) -> dict:
    """A committed result file as it was at HISTORY (`git show`), e.g. results/K_search_f32/best_K.json."""
    out = subprocess.run(["git", "show", f"{HISTORY}:{rel}"], cwd=ROOT, capture_output=True, text=True, check=True)
    return json.loads(out.stdout)
OUT = Path(__file__).resolve().parent / "K_mix.json"
SPEEDS = (2.4, 3.9)  # m/s
LOW_COMMAND = 2.46  # m/s, the command K_search_f32 is read at for the 2.4 m/s end
V_REF = 3.15  # m/s, as in the K configs

if __name__ == "__main__":
    names, space = tuple(wparams.NAMES), maps.WSpace.from_wparams()
    ends = [maps.k_from_dict(from_history(p), space, names) for p in (LOW, HIGH)]
    ws = [np.asarray(k.w(jnp.float32(v))) for k, v in zip(ends, (LOW_COMMAND, SPEEDS[1]))]
    pol = maps.k_from_w(space, SPEEDS, ws, V_REF)
    meta = {"low": LOW, "high": HIGH, "speeds": SPEEDS, "low_command": LOW_COMMAND,
            "made_by": "experiments/seeds/make_K_mix.py"}
    OUT.write_text(json.dumps({**maps.k_to_dict(pol, names), "meta": meta}, indent=2) + "\n")
    print(f"wrote {OUT}")
