"""Recording a stored result: the strided trajectory of its best (trajectory.npz, Figs. 3, 5, 6, video)
and its K policy at constant commands (kcurve.json, Fig. 4). A recording is kept with the sha256 of the
files it depends on (`source_hash`) and recorded again when they change.
"""
from __future__ import annotations

import hashlib
import json
import threading
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from experiments.progress import Progress, say
from experiments.store import pinning, provenance, results

TRAJ_VERSION = 3  # 2: tau_lim (joint-stop torques), the applied ground force; 3: grf_peak
FRESH_VERSIONS = (2, 3)  # a version-2 recording lacks only grf_peak: Fig. 3's table then reads the samples
DEFAULT_STRIDE = 10  # record every 10th step: 200 Hz at dt = 0.5 ms
FIG3_SPEEDS = (2.4, 3.2, 3.9)  # m/s: the speeds of paper Fig. 3, the default rollouts of a sweep
TRAJ_FIELDS = ("t", "qpos", "qvel", "phi", "tau", "tau_lim", "grf", "grf_peak", "stim", "act", "f_mtu", "vx", "v_step",
               "v_tgt", "phase", "done")
KCURVE_SPEEDS = tuple(round(2.0 + 0.1 * k, 6) for k in range(26))  # m/s, 2.0 ... 4.5 (the w_sweep range)
KCURVE_T_SIM, KCURVE_SETTLE = 10.0, 4.0  # s: as the w searches (v_avg over [4, 10] s); another t_sim scales both
STEADY_BRANCHES = ("success", "steady")

def source_hash(res: Path, speedmap: bool | str | Path = False) -> str:
    """sha256 over the files a recording depends on: the resolved config and the stored best parameters
    (and a dc result's fixed K; with `speedmap`, the speed map: what kcurve.json runs, not what a
    trajectory records; True: RESULT/speedmap.json, a path: that file, e.g. the pipeline's speedmap
    stage). A trajectory.npz or kcurve.json with another hash is stale."""
    res = Path(res)
    smap = [] if speedmap is False else [res / "speedmap.json" if speedmap is True else Path(speedmap)]
    files = ([res / "config.resolved.json"] + sorted(res.glob("best_w*.json")) + [res / "best_K.json"]
             + sorted(res.glob("best_dc*.json")) + smap)
    try:  # the K the dc result runs on: its pinned copy (experiments.store.pinning), else the config's file
        k = pinning.pinned(results.read_config(res), res).init.K
        if k and any(res.glob("best_dc*.json")):
            files.append(Path(k))
    except (OSError, ValueError):
        pass
    h = hashlib.sha256()
    for f in files:
        if f.is_file():
            h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def pick(cfg, searches: Sequence[int] | None, speeds: Sequence[float] | None) -> list[tuple[int, int]]:
    """(search i, scenario j) pairs to record: the first terrain seed of every schedule of the chosen
    searches. Default searches: all if at most 3; else, of a w sweep, those nearest to FIG3_SPEEDS, and of
    a dc table (`[dc] separately`), the searches of its last strategy (C5, the paper's Fig. 5)."""
    specs = cfg.scenario_specs()
    n_search = len(specs)
    if searches is None:
        if cfg.search == "w" and speeds:
            searches = sorted({min(range(n_search), key=lambda i: abs(cfg.speeds[i] - v)) for v in speeds})
        elif n_search <= 3:
            searches = list(range(n_search))
        elif cfg.search == "w":
            searches = sorted({min(range(n_search), key=lambda i: abs(cfg.speeds[i] - v)) for v in FIG3_SPEEDS})
        else:
            groups = cfg.dc_groups()
            searches = [i for i, (strat, _) in enumerate(groups) if strat == groups[-1][0]]
    bad = [i for i in searches if not 0 <= i < n_search]
    if bad:
        raise ValueError(f"search indices {bad} out of range 0..{n_search - 1}")
    n_seeds = len(cfg.terrain.seeds) if cfg.terrain.kind == "rough" else 1
    return [(i, j) for i in searches for j in range(0, len(specs[i]), n_seeds)]


class _Heartbeat:
    """Prints `msg (elapsed)` every `every` s while a long call runs."""

    def __init__(self, msg: str, progress: Progress, every: float = 15.0):
        self.msg, self.progress, self.every = msg, progress, every
        self._stop = threading.Event()
        self._t0 = time.perf_counter()
        self._th = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self._stop.wait(self.every):
            self.progress(f"  {self.msg} ... {time.perf_counter() - self._t0:.0f} s")

    def __enter__(self):
        self._th.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._th.join()


def record_result(result: str | Path, t_sim: float | None = None, stride: int = DEFAULT_STRIDE,
                  searches: Sequence[int] | None = None, speeds: Sequence[float] | None = None,
                  save: bool = True, progress: Progress = say, save_to: Path | None = None) -> dict:
    """Re-simulate a result's stored best and record it (`envs.rollout.record`, every `stride`-th step).

    Rebuilds the scenarios from `config.resolved.json` (`cfg.scenario_specs()`, `envs.scenario.stack`:
    pushes and start speed as in the search) and the parameters exactly as `neuromech replay` does (`runner.result_maps`, z = 0). One rollout per
    schedule of each chosen search (first terrain seed), all in one vmapped recording (its scans compile).
    t_sim (s) overrides the config's rollout length. Writes `RESULT/trajectory.npz` if `save`; returns
    its arrays (`load_trajectory` format).
    """
    import jax
    import jax.numpy as jnp

    from envs import rollout, scenario, step
    from experiments.configs import config as config_mod
    from experiments.runs import runner
    from optim import maps

    res = results.result_dir(result)
    cfg = results.read_config(res)
    if t_sim is not None:
        cfg = config_mod.override(cfg, t_sim=t_sim)
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    pairs = pick(cfg, searches, speeds)
    specs = cfg.scenario_specs()
    chosen = [specs[i][j] for i, j in pairs]
    n_steps = (cfg.n_steps // stride) * stride
    if n_steps == 0:
        raise ValueError(f"t_sim = {cfg.t_sim} s is shorter than one stride ({stride} steps of {cfg.dt} s)")
    labels = [s.label for s in chosen]
    progress(f"[{cfg.name}] recording {len(chosen)} rollout(s) {', '.join(labels)}: {n_steps * cfg.dt:g} s at "
             f"dt {cfg.dt * 1e3:g} ms ({n_steps} steps, every {stride}th kept)")

    sc = scenario.stack(chosen)  # as the search built them: pushes and start speeds included
    pmap = runner.result_maps(cfg, res)
    ws, dcs = [], []
    for k, (i, _) in enumerate(pairs):
        pm = maps.unstack(pmap, i)
        w, dc = pm.apply(jnp.zeros(pm.n_z, jnp.float32), sc.v_tgt[k])
        ws.append(w)
        dcs.append(dc)
    w, dc = jnp.stack(ws), jnp.stack(dcs)
    ec = step.EnvConsts.build(**cfg.env_kwargs())
    t0 = time.perf_counter()
    with _Heartbeat("compiling and simulating", progress):
        traj, meas = jax.block_until_ready(rollout.record_columns(ec, w, dc, sc, n_steps, stride))
    progress(f"[{cfg.name}] recorded in {time.perf_counter() - t0:.1f} s (compile included)")

    data = {k: np.asarray(getattr(traj, k)) for k in TRAJ_FIELDS}
    data.update(label=np.array(labels), search=np.array([i for i, _ in pairs], np.int32),
                seg_v_tgt=np.asarray(sc.v_tgt), seg_start=np.asarray(sc.seg_start),
                win_start=np.asarray(sc.win_start), win_end=np.asarray(sc.win_end),
                terrain=np.asarray(sc.terrain))
    for k in ("v_avg", "step_len_mean", "fallen", "x_fall", "t_reach", "cost_of_transport", "d_steady"):
        if hasattr(meas, k):
            data[f"meas_{k}"] = np.asarray(getattr(meas, k))
    meta = {"version": TRAJ_VERSION, "config": cfg.name, "search_kind": cfg.search, "dt": cfg.dt,
            "stride": stride, "t_sim": n_steps * cfg.dt, "body_mass": float(ec.body.seg.mass),
            "source_hash": source_hash(res), "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "plant": provenance.plant(cfg)}  # what it was simulated on (plot says whether it is the result's)
    data["meta"] = np.array(json.dumps(meta))
    for r, lab in enumerate(labels):
        fell = bool(data["done"][r].any())
        v = ", ".join(f"{x:.3f}" for x in np.atleast_1d(data.get("meas_v_avg", np.zeros((len(labels), 1)))[r]))
        progress(f"  {lab}: {'FELL at t = %.2f s' % data['t'][r][data['done'][r]][0] if fell else 'upright'}; "
                 f"v_avg per window = [{v}] m/s")
    if save:
        path = Path(save_to) if save_to is not None else res / results.TRAJ_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        results.save_trajectory(path, data)
        progress(f"[{cfg.name}] wrote {path}")
    return {**data, "meta": meta}


def trajectory_for(res: Path, record: bool | None = None, t_sim: float | None = None,
                   stride: int = DEFAULT_STRIDE, progress: Progress = say, save_to: Path | None = None) -> dict | None:
    """The result's trajectory: the stored trajectory.npz, or a new recording.

    record=None: record if the file is missing or stale (its source hash differs from the result's);
    True: always record; False: never (None if there is no file). save_to: where a new recording is
    written (default RESULT/trajectory.npz), and the stored one read first where it exists (a figures folder
    of its own, `plot --out`).
    """
    path = Path(save_to) if save_to is not None and Path(save_to).is_file() else res / results.TRAJ_FILE
    if record is not True and path.is_file():
        d = results.load_trajectory(path)
        stored = results.meta_of(d).get("source_hash")
        fresh = (stored is None or stored == source_hash(res)) and results.meta_of(d).get("version") in FRESH_VERSIONS
        wanted_t = t_sim is None or abs(float(results.meta_of(d).get("t_sim", -1)) - t_sim) < 1e-9
        if (fresh and wanted_t) or record is False:
            if not fresh:
                progress(f"warning: {path} is older than the result's parameters (re-record with --record)")
            progress(f"using {path} ({', '.join(map(str, d['label']))})")
            return d
        progress(f"{path} is {'stale' if not fresh else 'of another t_sim'}; recording again")
    if record is False:
        return None
    return record_result(res, t_sim=t_sim, stride=stride, progress=progress, save_to=save_to)


def policy_rows(m, v_tgt: Sequence[float], th) -> list[dict]:
    """Fig. 4 rows of constant-command rollouts, Measures m (S, n_seeds): mean v_avg and step length
    over the seeds, and the branch ('steady' only if every seed ran steadily; else the worst seed's)."""
    import jax

    from optim import costs
    b = np.asarray(jax.vmap(jax.vmap(lambda mm: costs.branch_w(mm, th)))(m))
    va = np.asarray(m.v_avg)[..., 0].astype(np.float64)
    sl = np.asarray(m.step_len_mean)[..., 0].astype(np.float64)
    return [{"v_tgt": float(v), "branch": costs.BRANCH_NAMES[int(b[i].max())], "v_avg": float(va[i].mean()),
             "step_len": float(sl[i].mean())} for i, v in enumerate(v_tgt)]


def record_kcurve(res: Path, speeds: Sequence[float] = KCURVE_SPEEDS, rollouts: Callable | None = None,
                  progress: Progress = say, speedmap: str | Path | bool | None = None,
                  save_to: Path | None = None, t_sim: float | None = None) -> dict:
    """Run the K policy of a K or dc result at each constant command (without Δc: Fig. 4a is the
    policy's steady speed), on the result's own course (first terrain seed), start speed and backend;
    with its speed map too: `speedmap` (a speedmap.json, e.g. the pipeline's speedmap stage; False: none),
    None: RESULT/speedmap.json if there is one. Each run lasts `kcurve_time(t_sim)`. Writes `save_to`
    (default RESULT/kcurve.json); returns it.

    rollouts(speeds, cfg) -> run(w (S, 64), dc (S, 5)) -> Measures (S, n): injected by tests; default
    `experiments.runs.policies.constant_speed_rollouts`."""
    import jax
    import jax.numpy as jnp

    from experiments.runs import policies
    from optim import checkpoint, costs
    fp = policies.load_policy(res, speedmap=speedmap, use_dc=False)
    if fp.kind == "w":
        raise ValueError(f"{res}: a K curve needs a K or dc result")
    cfg = fp.cfg
    t_run, settle = kcurve_time(t_sim)
    if rollouts is None:
        def rollouts(v, c):
            return policies.constant_speed_rollouts(
                v, dt=c.dt, t_sim=t_run, settle=settle, terrain=c.terrain.kind,
                seeds=c.terrain.seeds[:1], rough_start=c.terrain.rough_start, name="kcurve", backend=c.backend,
                start_speed=c.start_speed, plant=c.plant_keys())[0]
    th = cfg.thresholds()
    v = jnp.asarray(speeds, jnp.float32)
    run = rollouts([float(x) for x in speeds], cfg)
    dc0 = np.zeros((len(speeds), 5), np.float32)
    progress(f"kcurve: running the K policy of {res} at {len(speeds)} constant commands")
    out = {"source_hash": source_hash(res, speedmap=True if speedmap is None else speedmap),
           "speeds": [float(x) for x in speeds], "t_sim": t_run, "settle": settle,
           "backend": cfg.backend,  # the result's own: on the fused kernel where the result ran on it
           "K": policy_rows(run(np.asarray(jax.vmap(fp.base.w)(v)), dc0), speeds, th)}
    if fp.smap is not None:
        out["K_speedmap"] = policy_rows(run(np.asarray(jax.vmap(fp.policy.w)(v)), dc0), speeds, th)
    checkpoint.write_json(Path(save_to) if save_to is not None else res / results.KCURVE_FILE, out)
    return out


def kcurve_time(t_sim: float | None = None) -> tuple[float, float]:
    """(t_sim, settle) of the K curve's runs: KCURVE_T_SIM and KCURVE_SETTLE, or a shorter t_sim with the
    settle scaled by the same factor (`neuromech plot --t-sim`, the smoke budget's short runs)."""
    if t_sim is None:
        return KCURVE_T_SIM, KCURVE_SETTLE
    return float(t_sim), round(KCURVE_SETTLE * float(t_sim) / KCURVE_T_SIM, 6)


def kcurve_fresh(path: Path, res: Path, speedmap: str | Path | bool | None = None, t_sim: float | None = None) -> bool:
    """Whether the K curve at `path` is the one `record_kcurve` would make now: the result's parameters
    and speed map (source hash) and the run length."""
    if not Path(path).is_file():
        return False
    d = json.loads(Path(path).read_text())
    return (d.get("source_hash") == source_hash(res, speedmap=True if speedmap is None else speedmap)
            and abs(float(d.get("t_sim", KCURVE_T_SIM)) - kcurve_time(t_sim)[0]) < 1e-9)


def kcurve_for(res: Path, record: bool | None = None, progress: Progress = say,
               speedmap: str | Path | bool | None = None, save_to: Path | None = None,
               t_sim: float | None = None) -> dict | None:
    """The K curve at `save_to` (default RESULT/kcurve.json) if current (record=None), else a new recording
    written there; record=False: never record. speedmap, t_sim: as `record_kcurve`."""
    path = Path(save_to) if save_to is not None else res / results.KCURVE_FILE
    if record is not True and path.is_file():
        if record is False or kcurve_fresh(path, res, speedmap, t_sim):
            return json.loads(path.read_text())
        progress(f"{path} is stale; recording again")
    if record is False:
        return None
    return record_kcurve(res, progress=progress, speedmap=speedmap, save_to=path, t_sim=t_sim)
