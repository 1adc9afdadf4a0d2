"""Search configs: frozen pydantic models read from TOML, validated before anything is traced.

A config is looked up by name (`experiments/configs/<name>.toml`) or by path. Every validation
problem (TOML syntax, unknown key, wrong type, out-of-range value, inconsistent keys) raises
`ConfigError` naming the file, the key path and what is allowed. The key reference is docs/search.md.
The section models ([terrain], [sweep], [[schedule]], [push], [dc], [init]) are in
`experiments.configs.sections`; this module holds the whole `Config`, its
cross-section checks and derived values, and the loading and error formatting.
"""
from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, Sequence

import pydantic
from pydantic import BaseModel, Field

from envs.scenario import ScenarioSpec
from experiments.configs.sections import DcConfig, Init, Push, Schedule, Speed, Sweep, Terrain, Strict
from experiments.configs.ensemble import Robust, expand

CONFIG_DIR = Path(__file__).resolve().parent

# the dt table (docs/model.md, made by benchmarks/dt_convergence.py): a plant step (dt / substeps) of
# at most CONVERGED_PLANT_STEP s with at least CONVERGED_MUSCLE_SUBSTEPS muscle substeps keeps every gait
# measure within 2 % of the finest step
CONVERGED_PLANT_STEP = 5e-4
# the keys beside dt and backend that make a result's plant (Config.plant_keys)
PLANT_KEYS = ("substeps", "muscle_substeps", "swing_leg_angle", "ankle_reference", "ankle_dorsiflexion_stop_deg")
CONVERGED_MUSCLE_SUBSTEPS = 8


class ConfigError(ValueError):
    """A config that cannot be used: `source` (file or "command line") and one (key, message) per problem."""

    def __init__(self, source: str | Path, problems: Sequence[tuple[str, str]]):
        self.source, self.problems = str(source), list(problems)
        # one line per problem, each naming the file and the key (a reader may see only one line)
        super().__init__("\n".join(f"invalid config {self.source}: {k or '<top level>'}: {m}" for k, m in self.problems))


class Config(Strict):
    """One search of the paper (see docs/search.md for every key, unit and range)."""

    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")
    description: str = Field("", max_length=200)
    search: Literal["w", "K", "dc"]
    algorithm: Literal["CMA_ES", "Sep_CMA_ES"] = "CMA_ES"
    population: int = Field(64, ge=4, le=1 << 20)
    generations: int = Field(400, ge=0, le=100_000)
    sigma0: float = Field(0.05, gt=0.0, le=10.0)  # z units (w, K: fraction of range; dc: DC_SCALE)
    seed: int = Field(0, ge=0, lt=2**31)
    dt: float = Field(5e-4, gt=0.0, le=5e-4)  # s; a divisor of 0.5 ms (the `_dt` check)
    # skeleton dynamics: MJX, or the planar Lagrangian of neuromech/planar.py (the same model to
    # 1e-13; fewer kernels per step, see benchmarks/NOTES.md); "fused": the planar skeleton's whole step as one
    # numba kernel per member (envs/fused, docs/model.md "Implementations"), the JAX step one key away
    backend: Literal["mjx", "planar", "fused"] = "mjx"
    # plant substeps per dt (muscles, skeleton, ground, stops at dt/substeps; controller and delays at
    # dt): 4 at dt = 0.5 ms gives the gait measures of dt = 0.125 ms (docs/model.md, the dt table)
    substeps: Annotated[int, Field(ge=1, le=16, strict=True)] = 1
    # muscle substeps per plant step (the CE and activation ODEs at plant step / muscle_substeps): 8 keep
    # a 0.5 ms step within 2 % of the finest (docs/model.md, the dt table); 1 is the plant that the
    # results committed before 2026-12-17 were found on
    muscle_substeps: Annotated[int, Field(ge=1, le=32, strict=True)] = CONVERGED_MUSCLE_SUBSTEPS
    t_sim: float = Field(10.0, gt=0.0, le=600.0)  # s
    settle: float = Field(4.0, ge=0.0, le=600.0)  # s, v_avg window starts this long after a segment starts
    v_tgt: tuple[Speed, ...] | None = Field(None, min_length=1, max_length=1024)  # w searches
    sweep: Sweep | None = None  # w searches
    v_ref: Speed = 3.0  # m/s, reference speed of the K policy
    # CHOICE (the paper does not say): the forward speed of the mid-flight running start. None: the
    # pose's 3.0 m/s (envs.step.Pose; None, not 3.0, so resolved configs of earlier runs still match);
    # "v_tgt": each rollout starts at its first segment's target speed (a sweep away from 3.0 m/s)
    start_speed: Annotated[float, Field(gt=0.0, lt=10.0, strict=True)] | Literal["v_tgt"] | None = None
    schedule: tuple[Schedule, ...] = Field((), max_length=64)  # K and dc searches
    terrain: Terrain = Terrain()
    # [robust]: every scenario run over an ensemble of perturbed courses (experiments.configs.ensemble). None
    # when absent, so the resolved config of a run made before it existed equals a fresh one.
    robust: Robust | None = None
    init: Init = Init()
    dc: DcConfig | None = None
    # [push] (one) or [[push]] (several), in every rollout. None (not ()) when absent, so the resolved
    # config of a run made before pushes existed still equals a fresh one (--resume compares them).
    push: tuple[Push, ...] | None = Field(None, max_length=64)
    checkpoint_every: int = Field(10, ge=1, le=100_000)  # generations
    keep_checkpoints: int = Field(3, ge=1, le=1000)
    d_steady_max: float = Field(0.5, gt=0.0, le=100.0)  # 1, the unit of Measures.d_steady
    min_steps: int = Field(6, ge=0, le=10_000)
    t_ds_max: float = Field(0.0, ge=0.0, le=10.0)  # s
    v_tol: float = Field(0.05, gt=0.0, le=1.0)  # m/s, Eq. (3) success
    # m/s, the §III-C constraint against "first the wrong way" speed changes (optim.costs.Thresholds);
    # None: off (the paper's Eq. (3)). Only K and dc searches change speed.
    v_wrong_max: float | None = Field(None, gt=0.0, le=10.0)
    # 1/(N m), the optional joint-stop term of Eq. (2a), (3a), (3b) (optim.costs.Thresholds.limit_weight); 0: off
    limit_weight: float = Field(0.0, ge=0.0, le=10.0)
    # 1/BW, the optional ground-force term of Eq. (2a), (3a), (3b) (optim.costs.Thresholds.grf_weight); 0: off
    grf_weight: float = Field(0.0, ge=0.0, le=1000.0)
    # the optional human-gait terms of Eq. (2a), (3a), (3b) (optim.costs.Thresholds, docs/human_gait.md); 0: off.
    # cadence_weight in s (per step/s off cadence_target, 1/s); lean_* in per degree, lean_target_deg in degrees
    cadence_weight: float = Field(0.0, ge=0.0, le=1000.0)
    cadence_target: float = Field(2.8, gt=0.5, le=6.0)
    lean_weight: float = Field(0.0, ge=0.0, le=100.0)
    lean_target_deg: float = Field(0.0, ge=-30.0, le=45.0)
    lean_sd_weight: float = Field(0.0, ge=0.0, le=100.0)
    # s/m, the optional speed-hold term of Eq. (2a), w searches only (optim.costs.Thresholds.speed_weight); 0: off
    speed_weight: float = Field(0.0, ge=0.0, le=10000.0)
    # model variants where the sources are ambiguous (docs/human_gait.md); the defaults are the plant every
    # committed result ran on. ankle_reference: what S14's ankle numbers are measured to (neuromech.body.
    # with_ankle_reference: "sole", or "ball_line", 26.6 deg apart); swing_leg_angle: what the swing modules'
    # position maps read (neuromech.reflex.swing_lengths: "muscle" lengths, NT-lib; "joint" angles, OR/MA)
    ankle_reference: Literal["sole", "ball_line"] = "sole"
    swing_leg_angle: Literal["muscle", "joint"] = "muscle"
    # deg of dorsiflexion past 90 deg at which the ankle's lower stop engages (facts §1.3, G06 and S14: 20, phi_a <
    # 70 deg; a human 3 m/s stance dorsiflexes 24.6 +- 3.6 deg); a variant beyond the paper, docs/human_gait.md
    ankle_dorsiflexion_stop_deg: float = Field(20.0, ge=10.0, le=45.0)

    def plant_step_warning(self) -> str | None:
        """A warning when the plant step dt / substeps or its muscle substeps are coarser than the converged
        ones, else None."""
        h = self.dt / self.substeps
        if h <= CONVERGED_PLANT_STEP * (1 + 1e-9) and self.muscle_substeps >= CONVERGED_MUSCLE_SUBSTEPS:
            return None
        return (f"plant step dt/substeps = {1e3 * h:g} ms with muscle_substeps = {self.muscle_substeps} is coarser "
                f"than {1e3 * CONVERGED_PLANT_STEP:g} ms with {CONVERGED_MUSCLE_SUBSTEPS}, the coarsest whose gait "
                f"measures lie within 2 % of the finest step (docs/model.md, the dt table); set muscle_substeps = "
                f"{CONVERGED_MUSCLE_SUBSTEPS} for converged measures")

    def thresholds(self):
        """The `optim.costs.Thresholds` of this config's branch selection."""
        from optim import costs
        return costs.Thresholds(d_steady_max=self.d_steady_max, min_steps=self.min_steps, t_ds_max=self.t_ds_max,
                                v_tol=self.v_tol, limit_weight=self.limit_weight, grf_weight=self.grf_weight,
                                cadence_weight=self.cadence_weight, cadence_target=self.cadence_target,
                                lean_weight=self.lean_weight * 180.0 / math.pi,
                                lean_target=math.radians(self.lean_target_deg),
                                lean_sd_weight=self.lean_sd_weight * 180.0 / math.pi,
                                speed_weight=self.speed_weight,
                                v_wrong_max=float("inf") if self.v_wrong_max is None else self.v_wrong_max)

    @pydantic.field_validator("dt")
    @classmethod
    def _dt(cls, v):
        # the neural delays (neuromech.sensors) are whole multiples of 0.5 ms and the delay buffer counts
        # whole steps, so dt must divide 0.5 ms
        n = 5e-4 / v
        if abs(n - round(n)) > 1e-6 * n:
            raise ValueError(f"dt must divide 0.5 ms (5e-4 s / dt a whole number: 5e-4, 2.5e-4, 1e-4, ...), got {v}")
        return v

    @pydantic.field_validator("push", mode="before")
    @classmethod
    def _one_push(cls, v):
        # a tuple, not a list: what this returns is checked in Python's strict mode, not JSON's
        if isinstance(v, dict):  # [push] is one table, [[push]] a list of them
            return (v,)
        if isinstance(v, (list, tuple)):
            return tuple(v) or None  # no pushes: None, as when absent
        return v

    @pydantic.model_validator(mode="after")
    def _consistent(self):
        n_seg = len(self.schedule[0].v_tgt) if self.schedule else 1
        pushes = self.push or ()
        if len(pushes) > n_seg:
            raise ValueError(f"push: at most one push per target segment ({n_seg} here; envs.scenario keeps "
                             f"n_seg push windows), got {len(pushes)}")
        for i, p in enumerate(pushes):
            if p.end > self.t_sim:
                raise ValueError(f"push.{i}: ends at start + duration = {p.end} s, after t_sim = {self.t_sim} s")
        n = self.t_sim / self.dt
        if abs(n - round(n)) > 1e-6 * max(1.0, n):
            raise ValueError(f"t_sim ({self.t_sim} s) must be a whole number of dt ({self.dt} s) steps")
        if self.search == "w":
            if (self.v_tgt is None) == (self.sweep is None):
                raise ValueError("a w search needs exactly one of v_tgt (list, m/s) or sweep (start, stop, step)")
            if self.schedule:
                raise ValueError("schedule is for K and dc searches; a w search runs at constant v_tgt")
            if self.init.K is not None:
                raise ValueError("init.K is for K and dc searches; a w search starts from init.w or init.w_sweep")
            if self.v_wrong_max is not None:
                raise ValueError("v_wrong_max constrains speed changes (Eq. (3)); a w search runs at constant v_tgt")
        else:
            if self.speed_weight:
                raise ValueError("speed_weight is a term of Eq. (2a), w searches only; Eq. (3) weighs its speeds itself")
            if self.v_tgt is not None or self.sweep is not None:
                raise ValueError(f"a {self.search} search takes its speeds from schedule, not v_tgt/sweep")
            if not self.schedule:
                raise ValueError(f"a {self.search} search needs at least one [[schedule]] entry")
            n_seg = {len(s.v_tgt) for s in self.schedule}
            if len(n_seg) != 1:
                raise ValueError(f"every schedule needs the same number of segments, got {sorted(n_seg)}")
            late = [s.label for s in self.schedule if s.t_switch[-1] >= self.t_sim]
            if late:
                raise ValueError(f"schedules {late} switch at or after t_sim = {self.t_sim} s")
            labels = [s.label for s in self.schedule]
            if len(set(labels)) != len(labels):
                raise ValueError(f"schedule labels must be distinct, got {labels}")
        if self.ankle_dorsiflexion_stop_deg != 20.0 and self.ankle_reference != "sole":
            raise ValueError("ankle_dorsiflexion_stop_deg is measured from the sole: it needs ankle_reference = 'sole'")
        if (self.search == "dc") != (self.dc is not None):
            raise ValueError("[dc] (search, init) is required for a dc search and only allowed there")
        if self.search == "dc" and self.init.K is None:
            raise ValueError("a dc search needs init.K (the fixed speed policy of the K search)")
        if self.init.dc is not None and (self.search != "dc" or any(self.dc.init)):
            raise ValueError("init.dc is for dc searches, and replaces [dc] init (leave that at zeros)")
        return self

    # ------------------------------------------------------------ derived values
    @property
    def n_steps(self) -> int:
        return round(self.t_sim / self.dt)

    @property
    def speeds(self) -> tuple[float, ...]:
        """w searches: the target speed of each independent search (m/s)."""
        if self.search != "w":
            return ()
        return self.v_tgt if self.v_tgt is not None else self.sweep.values

    @property
    def n_search(self) -> int:
        return len(self.speeds) if self.search == "w" else len(self.dc_groups())

    def dc_groups(self) -> tuple[tuple[tuple[str, ...], str | None], ...]:
        """K and dc searches, per search: (searched strategies, schedule label or None = all schedules)."""
        if self.search == "w":
            return ()
        if self.search == "dc" and self.dc.separately:
            return tuple(((c,), sch.label) for c in self.dc.search for sch in self.schedule)
        return ((tuple(self.dc.search) if self.dc else (), None),)

    def search_label(self, i: int) -> str:
        """A short name of search i: its speed (w), its strategy and schedule (dc separately), or ''."""
        if self.search == "w":
            return f"{self.speeds[i]:.2f}"
        strat, sch = self.dc_groups()[i]
        return "" if sch is None else f"{strat[0]}_{sch}"

    @property
    def cost_kind(self) -> str:
        return "w" if self.search == "w" else "change"

    def _seeds(self) -> tuple[int | None, ...]:
        return self.terrain.seeds if self.terrain.kind == "rough" else (None,)

    def push_arrays(self, n_seg: int) -> dict[str, tuple[float, ...]]:
        """push_f, push_start, push_end (n_seg entries, zero-padded) for `envs.scenario.make`; {} if none."""
        if not self.push:
            return {}
        pad = lambda xs: tuple(float(x) for x in xs) + (0.0,) * (n_seg - len(xs))
        return {"push_f": pad([p.force for p in self.push]), "push_start": pad([p.start for p in self.push]),
                "push_end": pad([p.end for p in self.push])}

    def plant_keys(self) -> dict:
        """The config keys that set the plant beside dt and backend (a replay of this result that builds a
        config of its own, e.g. a constant-speed rollout of its policy, carries them: else it would run the
        defaults' plant)."""
        return {k: getattr(self, k) for k in PLANT_KEYS}

    def env_kwargs(self) -> dict:
        """The keywords of `envs.step.EnvConsts.build` this config sets (every run, replay and recording
        builds its environment from them)."""
        fused = self.backend == "fused"
        kw = dict(dt=self.dt, backend="planar" if fused else self.backend, substeps=self.substeps,
                  muscle_substeps=self.muscle_substeps, kernel="fused" if fused else "jax",
                  sensor_noise=self.robust is not None and self.robust.sensor_noise > 0)
        if self.ankle_reference != "sole":  # the default plant's keywords stay as they were
            from neuromech.body import DEFAULT, with_ankle_reference
            kw["body"] = with_ankle_reference(DEFAULT, self.ankle_reference)
        if self.ankle_dorsiflexion_stop_deg != 20.0:
            import dataclasses
            from neuromech.body import DEFAULT
            b = kw.get("body", DEFAULT)
            kw["body"] = dataclasses.replace(b, limits=dataclasses.replace(
                b.limits, ankle_lo=math.radians(90.0 - self.ankle_dorsiflexion_stop_deg)))
        if self.swing_leg_angle != "muscle":
            kw["swing_alpha"] = self.swing_leg_angle
        return kw

    @property
    def n_members(self) -> int:
        """Ensemble members per scenario (`[robust]`; 1 without it)."""
        return 1 if self.robust is None else self.robust.n_members

    def scenario_specs(self) -> tuple[tuple[ScenarioSpec, ...], ...]:
        """(n_search, n_per * n_members) scenarios: each search scores its candidates on its n_per
        scenarios, each run over n_members courses (member e of scenario j at column j * n_members + e)."""
        base = self._base_specs()
        if self.robust is None:
            return base
        return tuple(tuple(m for s in per for m in expand(s, self.robust)) for per in base)

    def _base_specs(self) -> tuple[tuple[ScenarioSpec, ...], ...]:
        """(n_search, n_per) scenarios before the ensemble."""
        seeds, t = self._seeds(), self.terrain
        tag = lambda s: "" if s is None else f"_seed{s}"
        if self.search == "w":
            return tuple(tuple(ScenarioSpec(f"v{v:.2f}{tag(s)}", (v,), (0.0,), self.t_sim, self.settle, s,
                                            t.rough_start, **self.push_arrays(1), v_start=self.start_speed_for((v,)),
                                            rough_amp=t.amp)
                               for s in seeds)
                         for v in self.speeds)
        pa = self.push_arrays(len(self.schedule[0].v_tgt))
        spec = lambda sch, s, pre="": ScenarioSpec(f"{pre}{sch.label}{tag(s)}", tuple(sch.v_tgt),
                                                   (0.0,) + tuple(sch.t_switch), self.t_sim, self.settle, s,
                                                   t.rough_start, **pa, v_start=self.start_speed_for(sch.v_tgt),
                                                   rough_amp=t.amp)
        by_label = {sch.label: sch for sch in self.schedule}
        return tuple(tuple(spec(sch, s) for sch in self.schedule for s in seeds) if lab is None
                     else tuple(spec(by_label[lab], s, f"{strat[0]}_") for s in seeds)
                     for strat, lab in self.dc_groups())

    def start_speed_for(self, v_tgt) -> float:
        """The forward speed (m/s) of the running start of a rollout whose targets are v_tgt (`start_speed`)."""
        if self.start_speed is None:
            return 3.0  # envs.step.Pose.vx
        return float(v_tgt[0]) if self.start_speed == "v_tgt" else float(self.start_speed)

    def cost_weights(self) -> tuple[float, ...]:
        """(n_per,): mean over terrain seeds, sum over a search's schedules (J_acc + J_dec for the K search)."""
        return (1.0 / len(self._seeds()),) * len(self._base_specs()[0])

    def resolved(self, base: Path) -> "Config":
        """A copy with absolute init paths (relative ones taken from `base`)."""
        return self.model_copy(update={"init": self.init.resolved(Path(base))})


# ---------------------------------------------------------------- loading
def _annotation_model(model: type[BaseModel], loc: Sequence[Any]) -> type[BaseModel] | None:
    """The model class at key path `loc` (for listing allowed keys), or None."""
    import typing
    cur: Any = model
    for part in loc:
        if isinstance(part, int):
            continue
        if not (isinstance(cur, type) and issubclass(cur, BaseModel)) or part not in cur.model_fields:
            return None
        ann = cur.model_fields[part].annotation
        found = None
        for a in (ann, *typing.get_args(ann), *(x for y in typing.get_args(ann) for x in typing.get_args(y))):
            if isinstance(a, type) and issubclass(a, BaseModel):
                found = a
                break
        cur = found
    return cur if isinstance(cur, type) and issubclass(cur, BaseModel) else None


def _problems(e: pydantic.ValidationError, model: type[BaseModel] = None) -> list[tuple[str, str]]:
    model = model or Config
    out = []
    for x in e.errors(include_url=False):
        loc = [p for p in x["loc"] if not (isinstance(p, str) and ("[" in p or p.startswith("function-")))]
        key = ".".join(str(p) for p in loc)
        msg = x["msg"].removeprefix("Value error, ")
        if x["type"] == "extra_forbidden":
            parent = _annotation_model(model, loc[:-1])
            allowed = sorted(parent.model_fields) if parent is not None else []
            msg = f"unknown key; allowed keys here: {', '.join(allowed)}"
        elif x["type"] not in ("value_error", "missing") and "input" in x:
            msg = f"{msg} (got {x['input']!r})"
        out.append((key, msg))
    # a container's own complaint that follows from a bad item (v_tgt = [nan]: "at least 1 item after
    # validation") is not a second problem
    return [(k, m) for k, m in out if not any(o.startswith(f"{k}.") for o, _ in out if k)]


def _non_json(x: Any, key: str = "") -> list[tuple[str, str, Any]]:
    """(key path, type name, value) of every value in x that JSON cannot carry."""
    if isinstance(x, dict):
        return [b for k, v in x.items() for b in _non_json(v, f"{key}.{k}" if key else str(k))]
    if isinstance(x, (list, tuple)):
        return [b for i, v in enumerate(x) for b in _non_json(v, f"{key}.{i}" if key else str(i))]
    if x is None or isinstance(x, (str, bool, int, float)):
        return []
    return [(key, type(x).__name__, x)]


def validate(data: dict, source: str | Path) -> Config:
    """Config from a dict; ConfigError naming `source` and every bad key."""
    bad = _non_json(data)
    if bad:  # a TOML date or time, or a Python object: no config value is one
        raise ConfigError(source, [(k, f"a {t} is not a config value (got {v!r})") for k, t, v in bad])
    text = json.dumps(data)
    try:
        return Config.model_validate_json(text)
    except pydantic.ValidationError as e:
        raise ConfigError(source, _problems(e)) from None


def available() -> list[str]:
    """Names of the configs in experiments/configs/."""
    return sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))


def find(name_or_path: str | Path) -> Path:
    """The TOML file of a config name (`smoke`) or path; ConfigError listing the names if unknown."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or len(p.parts) > 1:
        if not p.is_file():
            raise ConfigError(p, [("", "no such config file")])
        return p
    q = CONFIG_DIR / f"{p}.toml"
    if not q.is_file():
        raise ConfigError(name_or_path, [("", f"no config of that name; available: {', '.join(available())}")])
    return q


def load(name_or_path: str | Path) -> Config:
    """Read and validate a config by name or path."""
    path = find(name_or_path)
    try:
        data = tomllib.loads(path.read_text())
    except UnicodeDecodeError as e:
        raise ConfigError(path, [("", f"not a text (UTF-8) TOML file: byte {e.start} is {e.object[e.start:e.start + 1]!r}")]) from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(path, [("", f"TOML syntax error: {e}")]) from None
    return validate(data, path)


def override(cfg: Config, **updates) -> Config:
    """A re-validated copy with `updates` (None values are ignored); ConfigError names "command line"."""
    upd = {k: v for k, v in updates.items() if v is not None}
    if not upd:
        return cfg
    return validate({**cfg.model_dump(), **upd}, "command line")


# the implementations of the closed-loop step (docs/model.md, "Implementations"): "jax", the definition of the
# plant, and "fused", the same plant as one numba kernel per member (envs/fused) for the planar skeleton with
# one plant step per dt and no sensor noise (what envs.fused.host.check refuses, read off a config)
STEPS = ("jax", "fused")


def fused_refusal(data: dict) -> str | None:
    """Why the fused kernel cannot run the plant of the config dict `data` (None: it can)."""
    backend = data.get("backend", "mjx")
    if backend not in ("planar", "fused"):
        return f"backend {backend!r} (the fused kernel implements the planar skeleton)"
    if int(data.get("substeps", 1)) != 1:
        return f"substeps = {data['substeps']} (the fused kernel takes one plant step per dt)"
    robust = data.get("robust") or {}
    if float(robust.get("sensor_noise", 0.0) or 0.0) > 0:
        return "sensor noise (its draws are JAX's PRNG)"
    if data.get("swing_leg_angle", "muscle") != "muscle":
        return f"swing_leg_angle = {data['swing_leg_angle']!r} (the kernel's swing modules read the muscle lengths)"
    return None


def on_step(data: dict, step: str) -> dict:
    """The config dict `data` on the implementation `step`: "fused" sets backend = "fused" where the kernel runs
    the plant (`fused_refusal`); "jax", or a plant the kernel does not run, turns a fused backend back into the
    planar skeleton of the JAX step (others stay as they are). The plant is the same (tests/test_fused.py)."""
    if step not in STEPS:
        raise ValueError(f"step {step!r} is not one of {', '.join(STEPS)}")
    if step == "fused" and fused_refusal(data) is None:
        return {**data, "backend": "fused"}
    # the JAX step, or a plant the kernel does not run (a fused result under sensor noise): the planar skeleton
    return {**data, "backend": "planar"} if data.get("backend") == "fused" else dict(data)


def step_of(data: dict) -> str:
    """The implementation a config dict runs on: "fused" or "jax"."""
    return "fused" if data.get("backend") == "fused" else "jax"


def describe() -> list[tuple[str, str]]:
    """(name, description) of every packaged config (invalid ones say why)."""
    out = []
    for n in available():
        try:
            c = load(n)
            out.append((n, f"[{c.search}] {c.description}"))
        except ConfigError as e:
            out.append((n, f"INVALID: {e.problems[0][0]}: {e.problems[0][1]}"))
    return out
