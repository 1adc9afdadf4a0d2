"""The ground-force measures of a stored result at dt, dt/2 and dt/4: does a foot strike converge?

    python benchmarks/grf_dt.py RESULT V_TGT [T_END]

Runs the result's stored best (for a w result of several speeds, the search of the speed nearest
V_TGT) at the constant command V_TGT m/s on flat ground for T_END s (default 6,
window from 2 s) at its config's dt divided by 1, 2 and 4, and prints per step size v_avg, the largest
per-leg normal force of a step in the window (`grf_peak`, BW) and the mean force above 3 BW
(`grf_exc_mean`, BW; envs/measures.py), then all of it as one JSON line (docs/model.md, heel impact).
"""
import json
import sys

import jax.numpy as jnp

from envs import rollout, step
from envs.scenario import stack
from experiments.api import load_result


def main(argv: list[str]) -> dict:
    res, v = load_result(argv[0]), float(argv[1])
    t_end = float(argv[2]) if len(argv) > 2 else 6.0
    search = 0
    if res.cfg.search == "w" and res.n_search > 1:
        search = min(range(res.n_search), key=lambda i: abs(res.cfg.speeds[i] - v))
    out = {}
    for k in (1, 2, 4):
        cfg = res.cfg.model_copy(update={"dt": res.cfg.dt / k})
        spec = res.scenario(v_tgt=v, t_end=t_end, settle=2.0)
        w, dc = res.params(spec, search)
        ec = step.EnvConsts.build(**cfg.env_kwargs())
        n = round(t_end / cfg.dt)
        n -= n % 100
        _, m = rollout.record_columns(ec, jnp.asarray(w)[None], jnp.asarray(dc)[None], stack([spec]), n, 100)
        out[f"dt/{k}"] = dict(dt=cfg.dt, v_avg=float(m.v_avg[0, 0]), grf_peak=float(m.grf_peak[0]),
                              grf_exc_mean=float(m.grf_exc_mean[0]), fallen=bool(m.fallen[0]))
        print(f"dt/{k}", out[f"dt/{k}"], flush=True)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
