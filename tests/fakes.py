"""Stand-ins shared by the optimiser tests: Measures-like and Scenario-like pytrees carrying exactly
the fields and read-outs the costs use (the contract of `envs.measures` / `envs.scenario`)."""
import jax
from flax import struct


@struct.dataclass
class FakeMeasures:
    fallen: jax.Array
    x_fall: jax.Array
    t_ds: jax.Array
    v_avg: jax.Array
    cost_of_transport: jax.Array
    d_steady: jax.Array
    t_reach: jax.Array
    n_steps: jax.Array
    v_wrong: jax.Array | None = None  # read only with the §III-C constraint on
    lim_mean: jax.Array | None = None  # read only with limit_weight > 0
    grf_exc_mean: jax.Array | None = None  # read only with grf_weight > 0


@struct.dataclass
class FakeScenario:
    v_tgt: jax.Array
    seg_start: jax.Array
    win_end: jax.Array


def columns(scen):
    """Scenario columns of stand-in scenarios (no environment: no constants, no start states)."""
    from envs.rollout import Columns
    return Columns(ec=None, scen=scen, s0=None, n_steps=0)


def stand_in(fn):
    """A stand-in rollout fn(w (P, C, n_seg, n), dc (P, C, 5)) -> Measures as an `optim.search.Evaluate`."""
    def evaluate(ec, w, dc, scen, s0, n_steps):
        return fn(w, dc)
    return evaluate
