"""Sharding of a generation's batched rollout over devices (one host or many); see docs/sharding.md.

The rollout batch of one generation is (P, C): P candidates (the population) by C scenario columns
(`optim.search`). It is laid out on a 2-D mesh ('pop', 'sc') over the devices, P split over 'pop'
and C over 'sc'; each device runs the rollouts of its block and nothing else (the rollouts of
different members never talk to each other, so no collective runs inside the time loop). Everything
else of a generation (ask, the parameter map, the cost, tell, the best-so-far) runs replicated on
the gathered measures, so every device holds the same search state and the per-member results do
not depend on the device count.

A population that the 'pop' axis does not divide is padded with copies of its last candidate
(rollouts that are computed and dropped before the cost); `BatchLayout.padded` says how many.

Multi-host: `maybe_initialize_distributed()` calls `jax.distributed.initialize` from the
NEUROMECH_COORDINATOR / NEUROMECH_NUM_PROCESSES / NEUROMECH_PROCESS_ID environment variables and is a
no-op without them; afterwards `jax.devices()` lists the devices of every host and the same mesh
code spans them.
"""
from __future__ import annotations

import dataclasses
import math
import os
from typing import Any, Mapping, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

ENV_COORDINATOR = "NEUROMECH_COORDINATOR"  # host:port of process 0, or "auto" (SLURM, Open MPI, ...)
ENV_NUM_PROCESSES = "NEUROMECH_NUM_PROCESSES"
ENV_PROCESS_ID = "NEUROMECH_PROCESS_ID"
ENV_LOCAL_DEVICES = "NEUROMECH_LOCAL_DEVICE_IDS"  # optional, e.g. "0,1,2,3": this process's GPUs
POP, SC = "pop", "sc"

_initialized = False


# ---------------------------------------------------------------- multi-host
def maybe_initialize_distributed(environ: Mapping[str, str] | None = None) -> bool:
    """`jax.distributed.initialize` from the NEUROMECH_* variables; True if it ran (now or before).

    None of NEUROMECH_COORDINATOR, NEUROMECH_NUM_PROCESSES, NEUROMECH_PROCESS_ID set: a no-op (False).
    NEUROMECH_COORDINATOR=auto: JAX's cluster auto-detection (SLURM, Open MPI, ...), the other two
    optional. Otherwise all three are required (ValueError naming the missing ones). Optional
    NEUROMECH_LOCAL_DEVICE_IDS="0,1" restricts this process to those local devices.
    Call it before anything touches a JAX device (jax.distributed must come first).
    """
    global _initialized
    env = os.environ if environ is None else environ
    names = (ENV_COORDINATOR, ENV_NUM_PROCESSES, ENV_PROCESS_ID)
    given = {k: env[k].strip() for k in names if env.get(k, "").strip()}
    if not given:
        return False
    if _initialized:
        return True
    coord = given.get(ENV_COORDINATOR)
    if coord is None or (coord != "auto" and len(given) < 3):
        missing = [k for k in names if k not in given]
        raise ValueError(f"multi-host run: {', '.join(missing)} not set (set all of {', '.join(names)}, "
                         f"or {ENV_COORDINATOR}=auto on a cluster JAX detects, or none for one host)")

    def as_int(k):
        if k not in given:
            return None
        try:
            return int(given[k])
        except ValueError:
            raise ValueError(f"{k} must be an integer, got {given[k]!r}") from None

    n, pid = as_int(ENV_NUM_PROCESSES), as_int(ENV_PROCESS_ID)
    if n is not None and n < 1:
        raise ValueError(f"{ENV_NUM_PROCESSES} must be at least 1, got {n}")
    if n is not None and pid is not None and not 0 <= pid < n:
        raise ValueError(f"{ENV_PROCESS_ID} = {pid} is not in [0, {ENV_NUM_PROCESSES} = {n})")
    local = env.get(ENV_LOCAL_DEVICES, "").strip()
    local_ids = [int(x) for x in local.split(",") if x.strip()] if local else None
    jax.distributed.initialize(coordinator_address=None if coord == "auto" else coord, num_processes=n,
                               process_id=pid, local_device_ids=local_ids)
    _initialized = True
    return True


def is_main_process() -> bool:
    """True on process 0 (the one that should write result files in a multi-host run)."""
    return jax.process_index() == 0


# ---------------------------------------------------------------- layout
def select_devices(devices: int | Sequence[Any] | None = None) -> list:
    """None: every visible device (all hosts); an int n: the first n of `jax.devices()`; or a list."""
    every = jax.devices()
    if devices is None:
        return list(every)
    if isinstance(devices, (int, np.integer)):
        n = int(devices)
        if not 1 <= n <= len(every):
            raise ValueError(f"devices = {n}, but {len(every)} device(s) are visible "
                             f"({every[0].platform}); choose 1 ... {len(every)}")
        if jax.process_count() > 1 and n != len(every):
            raise ValueError(f"devices = {n}: a multi-host run ({jax.process_count()} processes) uses every "
                             f"device of every host ({len(every)}); leave the device count unset")
        return list(every[:n])
    devs = list(devices)
    if not devs:
        raise ValueError("devices: an empty list")
    return devs


def mesh_shape(population: int, n_scenarios: int, n_devices: int) -> tuple[int, int]:
    """(n_pop, n_sc), n_pop * n_sc = n_devices, n_sc dividing n_scenarios, that needs the fewest
    rollouts per device, ceil(P / n_pop) * (C / n_sc); ties go to the larger n_pop (the population
    split needs no scenario constants on every device... and pads less often)."""
    best = None
    for n_sc in range(1, n_devices + 1):
        if n_devices % n_sc or n_scenarios % n_sc:
            continue
        n_pop = n_devices // n_sc
        work = math.ceil(population / n_pop) * (n_scenarios // n_sc)
        if best is None or (work, -n_pop) < (best[0], -best[1]):
            best = (work, n_pop, n_sc)
    return best[1], best[2]


@dataclasses.dataclass(frozen=True)
class BatchLayout:
    """Where the (P, C) rollout batch lives: the mesh, its split and the population padding."""

    mesh: Mesh
    population: int  # P, real candidates
    n_scenarios: int  # C

    @property
    def n_devices(self) -> int:
        return self.mesh.devices.size

    @property
    def pop_shards(self) -> int:
        return self.mesh.shape[POP]

    @property
    def sc_shards(self) -> int:
        return self.mesh.shape[SC]

    @property
    def padded(self) -> int:
        """P rounded up to a multiple of pop_shards (the rows the rollout really runs)."""
        return -(-self.population // self.pop_shards) * self.pop_shards

    @property
    def batch(self) -> NamedSharding:
        """Sharding of a (P_padded, C, ...) array."""
        return NamedSharding(self.mesh, PartitionSpec(POP, SC))

    @property
    def replicated(self) -> NamedSharding:
        return NamedSharding(self.mesh, PartitionSpec())

    def describe(self) -> str:
        pad = f", population padded {self.population} -> {self.padded}" if self.padded != self.population else ""
        kind = self.mesh.devices.flat[0].platform
        return (f"{self.n_devices} {kind} device(s) over {jax.process_count()} process(es): mesh pop {self.pop_shards} "
                f"x sc {self.sc_shards}, {self.padded // self.pop_shards} x {self.n_scenarios // self.sc_shards} "
                f"rollouts per device{pad}")

    # ------------------------------------------------ inside jit
    def pad(self, x):
        """(P, C, ...) -> (P_padded, C, ...): the extra rows copy the last candidate."""
        extra = self.padded - self.population
        if extra == 0:
            return x
        import jax.numpy as jnp
        return jnp.concatenate([x, jnp.repeat(x[-1:], extra, axis=0)], axis=0)

    def unpad(self, x):
        return x[: self.population]

    def shard_batch(self, tree):
        """Constrain every (P_padded, C, ...) leaf to the ('pop', 'sc') split."""
        spec = lambda x: self.batch if x.ndim >= 2 else self.replicated
        return jax.lax.with_sharding_constraint(tree, jax.tree.map(spec, tree))

    def replicate(self, tree):
        """Constrain every leaf to be whole on every device (an all-gather where it was split)."""
        return jax.lax.with_sharding_constraint(tree, jax.tree.map(lambda _: self.replicated, tree))

    # ------------------------------------------------ host side
    def put_replicated(self, tree):
        """Place a pytree (host values, or arrays on any device) whole on every device of the mesh.

        Arrays already there are kept as they are. Multi-host: every process must pass the same values
        (they do: the search is deterministic and replicated)."""
        rep = self.replicated
        if jax.process_count() == 1:
            return jax.device_put(tree, rep)

        def one(x):
            if isinstance(x, jax.Array) and x.sharding.is_equivalent_to(rep, x.ndim):
                return x
            if isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
                data = one(jax.random.key_data(x))
                return jax.random.wrap_key_data(data, impl=jax.random.key_impl(x))
            local = np.asarray(x)
            return jax.make_array_from_process_local_data(rep, local, local.shape)

        return jax.tree.map(one, tree)


def make_layout(population: int, n_scenarios: int, devices: int | Sequence[Any] | None = None) -> BatchLayout | None:
    """The layout of a (population, n_scenarios) batch over `devices` (see `select_devices`);
    None when that is a single device (then nothing is sharded: the plain one-device program)."""
    devs = select_devices(devices)
    if len(devs) == 1:
        return None
    n_pop, n_sc = mesh_shape(population, n_scenarios, len(devs))
    axis_types = (jax.sharding.AxisType.Auto,) * 2
    mesh = Mesh(np.asarray(devs, dtype=object).reshape(n_pop, n_sc), (POP, SC), axis_types=axis_types)
    return BatchLayout(mesh=mesh, population=int(population), n_scenarios=int(n_scenarios))
