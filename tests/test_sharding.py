"""The population split over devices (`optim.sharding`): a search on N devices equals the one-device
search bit for bit, padding included, also over two processes (`jax.distributed`), and a checkpoint
moves between device counts.

XLA_FLAGS must be set before JAX starts its backend, so the multi-device runs are subprocesses
(`--xla_force_host_platform_device_count`, CPU) that write their results as JSON: one process with 4
devices, and two processes with 2 devices each joined through NEUROMECH_COORDINATOR (gloo collectives);
this process (one device) runs the same search and compares. The stand-in rollout is built like
`envs.rollout.evaluate`: a `lax.scan` per member, vmapped over the scenario columns (reading a
per-column value from the scenario batch) and over the population. The real environment is not run here (4 compiles of
it take minutes on a 2-core CPU); docs/sharding.md says how it was checked.
"""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from optim import checkpoint, maps, sharding
from optim.search import Problem, Search

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fakes import FakeMeasures, FakeScenario, columns  # noqa: E402

# one worker runs this module: its module-scoped fixture is built once, not once per xdist worker
pytestmark = pytest.mark.xdist_group("sharding")

ROOT = Path(__file__).resolve().parent.parent
N_DEV = 4
POP, GENS, CK_AT = 10, 5, 3  # 10 candidates: 4 devices -> blocks of 3 (2 padding rows); 2 -> blocks of 5
N = 6  # parameters of the synthetic table


def space():
    lo = np.array([-1.0, 0.0, 0.1, -2.0, 1.0, 0.5])
    hi = np.array([1.0, 2.0, 10.0, 2.0, 3.0, 50.0])
    log = np.array([False, False, True, False, False, True])
    return maps.WSpace.from_arrays(lo, hi, log)


@struct.dataclass
class BumpScenario(FakeScenario):
    bump: jax.Array = None  # (C,) a per-column term of the stand-in rollout


W0 = np.array([0.0, 1.0, 1.0, 0.0, 2.0, 5.0], np.float32)
U_STAR = np.array([0.62, 0.31, 0.55, 0.40, 0.71, 0.47], np.float32)


def problem_and_evaluate(n_search=2, n_per=2):
    """A w search per speed, each on n_per "terrains"; the rollout is a 60-step relaxation of a state
    towards the unit position of w, pushed by a terrain term; C_E is its mean distance to U_STAR."""
    ws = space()
    C = n_search * n_per
    v = jnp.asarray(np.repeat([2.8, 3.2], n_per)[:C, None], jnp.float32)
    bump = jnp.asarray(np.linspace(0.0, 0.3, C), jnp.float32)  # per-column value, like a terrain seed
    sc = BumpScenario(v_tgt=v, seg_start=jnp.zeros_like(v), win_end=jnp.full_like(v, 10.0), bump=bump)

    def one(w1, dc1, b):  # one member on one scenario: w1 (n_seg, N), dc1 (5,)
        u = ws.to_unit(w1[0])

        def body(x, t):
            x = x + 0.2 * (u - x) + 0.02 * jnp.tanh(3.0 * x + b + 0.01 * t) + 0.001 * jnp.sum(dc1)
            return x, jnp.sum((x - U_STAR) ** 2)

        _, d = jax.lax.scan(body, jnp.full((N,), 0.5, u.dtype), jnp.arange(60.0, dtype=u.dtype))
        return jnp.mean(d), jnp.exp(-jnp.sum(u))

    per_sc = jax.vmap(one, in_axes=(0, 0, 0))

    def evaluate(ec, w, dc, scen, s0, n_steps):  # w (P, C, n_seg, N), dc (P, C, 5) -> FakeMeasures (P, C)
        c_e, x = jax.vmap(per_sc, in_axes=(0, 0, None))(w, dc, scen.bump)
        P = c_e.shape[0]
        return FakeMeasures(fallen=jnp.zeros((P, C), bool), x_fall=x, t_ds=jnp.zeros((P, C)),
                            v_avg=jnp.broadcast_to(v[None, :, :], (P, C, 1)), cost_of_transport=c_e,
                            d_steady=jnp.zeros((P, C)), t_reach=jnp.zeros((P, C, 1)),
                            n_steps=jnp.full((P, C), 20, jnp.int32))

    pm = maps.stack([maps.WMap.centred(ws, W0)] * n_search)
    return Problem(pmap=pm, weight=jnp.full((n_per,), 1.0 / n_per, jnp.float32), kind="w"), columns(sc), evaluate


def hexes(state, logs) -> dict:
    """Every float of the result as the hex of its bytes (exact comparison across processes)."""
    h = lambda x: np.asarray(x).tobytes().hex()
    leaves = {f"es.{i}": h(x) for i, x in enumerate(jax.tree.leaves(state.es))}
    return {**leaves, "best_z": h(state.best_z), "best_J": h(state.best_J), "best_branch": h(state.best_branch),
            "best_m": [h(x) for x in jax.tree.leaves(state.best_m)],
            "log_best": [h(lg.best) for lg in logs], "log_mean": [h(lg.mean) for lg in logs]}


def run(devices, start=0, stop=GENS, state=None, saving=None):
    """The search from `state` (None: fresh) for generations start..stop-1; saving: a folder for a
    checkpoint after CK_AT generations."""
    problem, cols, evaluate = problem_and_evaluate()
    s = Search(problem, cols, population=POP, sigma0=0.2, seed=11, devices=devices, evaluate=evaluate)
    logs = []

    def on_generation(g, st, lg, sec):
        logs.append(lg)
        if saving is not None and g + 1 == CK_AT:
            checkpoint.save(saving, CK_AT, st, s.k_run, {})

    state = s.run(s.init() if state is None else state, start, stop, on_generation)
    return s, state, logs


def child(out: str) -> None:
    """Runs in the 4-device subprocess: the search on 4 and on 2 devices, a checkpoint written on 4."""
    assert len(jax.devices()) == N_DEV, jax.devices()
    res = {"splits": {str(p): [(sp.n_devices, sp.block, sp.padded) for sp in
                               [sharding.PopulationSplit(p, jax.devices())]][0] for p in (3, 4, 10, 12)}}
    for d in (4, 2):
        s, state, logs = run(d, saving=Path(out).parent / "ck" if d == N_DEV else None)
        res[str(d)] = {"result": hexes(state, logs), "n_devices": s.split.n_devices, "block": s.split.block,
                       "compiled_on": s.split.compiled_on(), "n_traces": s.n_traces,
                       "state_on": sorted(x.id for x in state.best_J.devices())}
    Path(out).write_text(json.dumps(res))


def multihost_child(out: str) -> None:
    """Runs in each of two processes with 2 devices each: the search over all 4 devices of both
    (`jax.distributed` was initialised before this module was imported: `_launch`)."""
    assert (jax.process_count(), len(jax.devices()), len(jax.local_devices())) == (2, 4, 2)
    s, state, logs = run(None)
    Path(out).write_text(json.dumps({"result": hexes(state, logs), "n_devices": s.split.n_devices,
                                     "compiled_on": s.split.compiled_on()}))


def _launch(fn: str, out: Path, n_dev: int, **env_extra) -> subprocess.Popen:
    """`fn(out)` of this module in a fresh CPU process with n_dev devices; stderr goes to out.err."""
    flags = (os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={n_dev}").strip()
    base = {k: v for k, v in os.environ.items() if not k.startswith("NEUROMECH_")}
    env = dict(base, XLA_FLAGS=flags, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(ROOT / ".jax_cache"),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="1", **env_extra)
    # jax.distributed first: importing optim.search (evosax) already starts the backend
    code = (f"import sys; sys.path[:0] = [{str(ROOT)!r}, {str(ROOT / 'tests')!r}]; import jax; "
            "jax.config.update('jax_cpu_collectives_implementation', 'gloo'); "
            "from optim import sharding; sharding.maybe_initialize_distributed(); "
            f"import test_sharding; test_sharding.{fn}({str(out)!r})")
    with open(out.with_suffix(".err"), "w") as err:
        return subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                                stderr=err)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def subprocesses(tmp_path_factory):
    """Starts the 4-device process and the two 2-device processes at once; their JSON results."""
    d = tmp_path_factory.mktemp("sharding")
    coord = f"localhost:{_free_port()}"
    procs = {"four": _launch("child", d / "four.json", N_DEV)}
    for i in range(2):
        procs[f"host{i}"] = _launch("multihost_child", d / f"host{i}.json", 2, NEUROMECH_COORDINATOR=coord,
                                    NEUROMECH_NUM_PROCESSES="2", NEUROMECH_PROCESS_ID=str(i))
    errors = {}
    for name, p in procs.items():
        try:
            p.wait(timeout=600)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        if p.returncode != 0:
            errors[name] = (d / f"{name}.err").read_text()[-3000:]
    assert not errors, errors
    return {name: json.loads((d / f"{name}.json").read_text()) for name in procs}, d / "ck"


@pytest.fixture(scope="module")
def four_devices(subprocesses):
    return subprocesses[0]["four"], subprocesses[1]


@pytest.fixture(scope="module")
def one_device():
    s, state, logs = run(None)  # every visible device: this process has one
    assert s.split is None
    return hexes(state, logs)


@pytest.mark.parametrize("n", [4, 2])
def test_search_on_n_devices_is_bit_identical_to_one_device(four_devices, one_device, n):
    got = four_devices[0][str(n)]
    assert got["n_devices"] == n and got["compiled_on"] == list(range(n))  # a block really ran on each
    assert got["n_traces"] == 1 and got["state_on"] == [0]  # ask/tell traced once, state on the home device
    for k, v in one_device.items():
        assert got["result"][k] == v, f"{n} devices: {k} differs from the one-device run"


def test_population_blocks_and_padding(four_devices):
    # P -> (devices used, candidates per device, rows scored) on 4 devices
    assert four_devices[0]["splits"] == {"3": [3, 1, 3], "4": [4, 1, 4], "10": [4, 3, 12], "12": [4, 3, 12]}


@pytest.mark.parametrize("host", [0, 1])
def test_two_processes_with_two_devices_each_equal_one_device(subprocesses, one_device, host):
    got = subprocesses[0][f"host{host}"]
    assert got["n_devices"] == 4 and len(got["compiled_on"]) == 2  # each process compiles for its own 2
    assert got["result"] == one_device


def test_checkpoint_of_a_4_device_run_resumes_on_one_device(four_devices, one_device):
    problem, cols, evaluate = problem_and_evaluate()
    s = Search(problem, cols, population=POP, sigma0=0.2, seed=11, evaluate=evaluate)
    step, state, _ = checkpoint.restore(four_devices[1], s.init(), s.k_run)
    assert step == CK_AT
    _, state, logs = run(None, CK_AT, GENS, state)
    got = hexes(state, logs)
    for k in ("best_z", "best_J", "best_m") + tuple(k for k in got if k.startswith("es.")):
        assert got[k] == one_device[k], k


def test_one_device_and_bad_device_counts():
    assert sharding.make_split(POP, None) is None and sharding.make_split(POP, 1) is None
    with pytest.raises(ValueError, match=r"devices = 2, but 1 cpu device\(s\) are visible"):
        sharding.select_devices(2)
    problem, cols, evaluate = problem_and_evaluate()
    with pytest.raises(ValueError, match="devices = 0"):
        Search(problem, cols, population=POP, sigma0=0.2, seed=0, devices=0, evaluate=evaluate)


def test_distributed_initialization_is_a_no_op_without_the_variables(monkeypatch):
    calls = []
    monkeypatch.setattr(jax.distributed, "initialize", lambda **kw: calls.append(kw))
    assert sharding.maybe_initialize_distributed({}) is False
    assert sharding.maybe_initialize_distributed({"NEUROMECH_NUM_PROCESSES": " "}) is False
    with pytest.raises(ValueError, match="NEUROMECH_PROCESS_ID not set"):
        sharding.maybe_initialize_distributed({"NEUROMECH_COORDINATOR": "10.0.0.1:1234",
                                               "NEUROMECH_NUM_PROCESSES": "2"})
    with pytest.raises(ValueError, match=r"NEUROMECH_PROCESS_ID = 2 is not in \[0, "):
        sharding.maybe_initialize_distributed({"NEUROMECH_COORDINATOR": "h:1", "NEUROMECH_NUM_PROCESSES": "2",
                                               "NEUROMECH_PROCESS_ID": "2"})
    assert calls == []
    monkeypatch.setattr(sharding, "_initialized", False)
    env = {"NEUROMECH_COORDINATOR": "h0:1234", "NEUROMECH_NUM_PROCESSES": "2", "NEUROMECH_PROCESS_ID": "1",
           "NEUROMECH_LOCAL_DEVICE_IDS": "0,1"}
    assert sharding.maybe_initialize_distributed(env) is True
    assert sharding.maybe_initialize_distributed(env) is True  # once only
    assert calls == [dict(coordinator_address="h0:1234", num_processes=2, process_id=1, local_device_ids=[0, 1])]
    monkeypatch.setattr(sharding, "_initialized", False)
    assert sharding.maybe_initialize_distributed({"NEUROMECH_COORDINATOR": "auto"}) is True
    assert calls[-1] == dict(coordinator_address=None, num_processes=None, process_id=None, local_device_ids=None)
