"""The sections of a search config: [terrain], [sweep], [[schedule]], [push], [dc] and [init].

Each is a frozen, strict pydantic model with its own ranges and cross-key checks; `experiments.configs.config.Config`
composes them with the top-level keys and the checks that span sections. They live apart from `Config`
so that a section can be read, and its rules changed, without the loading and error formatting around
it.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import pydantic
from pydantic import BaseModel, ConfigDict, Field

Speed = Annotated[float, Field(gt=0.0, lt=10.0)]  # m/s
Strategy = Literal["C1", "C2", "C3", "C4", "C5"]


class Strict(BaseModel):
    # strict: a wrong type is an error, not a conversion ("64" is no population, true no seed); validate()
    # goes through JSON, where strict mode still takes an array for a tuple and an integer for a float
    model_config = ConfigDict(frozen=True, extra="forbid", strict=True)


class Sweep(Strict):
    """Target speeds start, start + step, ..., stop (m/s, inclusive)."""

    start: Speed
    stop: Speed
    step: float = Field(gt=0.0, le=5.0)

    @pydantic.model_validator(mode="after")
    def _order(self):
        if self.stop < self.start:
            raise ValueError(f"stop ({self.stop} m/s) must be >= start ({self.start} m/s)")
        return self

    @property
    def values(self) -> tuple[float, ...]:
        n = int(math.floor((self.stop - self.start) / self.step + 1e-9)) + 1
        return tuple(round(self.start + k * self.step, 9) for k in range(n))


class Schedule(Strict):
    """One speed-change rollout: target v_tgt[k] (m/s) from t_switch[k-1] (s) on; t_switch[-1] = 0."""

    label: str = Field(min_length=1, max_length=40, pattern=r"^[A-Za-z0-9_.-]+$")
    v_tgt: tuple[Speed, ...] = Field(min_length=2, max_length=64)
    t_switch: tuple[Annotated[float, Field(gt=0.0)], ...]

    @pydantic.model_validator(mode="after")
    def _switches(self):
        if len(self.t_switch) != len(self.v_tgt) - 1:
            raise ValueError(f"t_switch needs len(v_tgt) - 1 = {len(self.v_tgt) - 1} entries (s), "
                             f"got {len(self.t_switch)}")
        if any(b <= a for a, b in zip(self.t_switch, self.t_switch[1:])):
            raise ValueError(f"t_switch must increase, got {list(self.t_switch)}")
        return self


class Terrain(Strict):
    """flat ground, or a 10 m rough section (+-2 cm) from each seed, starting at rough_start (m)."""

    kind: Literal["flat", "rough"] = "flat"
    seeds: tuple[Annotated[int, Field(ge=0, lt=2**31)], ...] = Field((0,), min_length=1, max_length=64)
    rough_start: float = Field(10.0, ge=0.0, le=90.0)
    amp: float = Field(0.02, gt=0.0, le=0.1)  # m, height bound of the rough section (paper: +-2 cm)


class Init(Strict):
    """Where the search starts (paths; relative ones are taken from the current directory).

    w: a named w JSON (`neuromech.wparams.save`); K: a K JSON (`best_K.json`); w_sweep: the result
    folder of a w sweep (its `sweep.json`), or a list of them (their speeds pooled), for a K
    least-squares warm start or per-speed w starts;
    dc: a dc JSON (`best_dc.json`) to start a dc search from (instead of [dc] init).
    Nothing given: `neuromech.wparams.defaults()` (slope 0 for K).
    """

    w: str | None = None
    K: str | None = None
    w_sweep: str | Annotated[tuple[str, ...], Field(min_length=1)] | None = None  # one folder, or several (pooled)
    dc: str | None = None

    @pydantic.model_validator(mode="after")
    def _one(self):
        given = [k for k in ("w", "K", "w_sweep") if getattr(self, k) is not None]
        if len(given) > 1:
            raise ValueError(f"give at most one of w, K, w_sweep, got {given}")
        return self

    def resolved(self, base: Path) -> "Init":
        f = lambda p: None if p is None else str((base / p).resolve())
        sw = tuple(f(p) for p in self.w_sweep) if isinstance(self.w_sweep, tuple) else f(self.w_sweep)
        return Init(w=f(self.w), K=f(self.K), w_sweep=sw, dc=f(self.dc))


class DcConfig(Strict):
    """Speed-change strategies: `search` the searched entries; `init` (5,) the start, config units
    C1-C3 N m/(m/s) (hip, knee, ankle torque), C4-C5 deg/(m/s) (alpha_tgt, theta_tgt)."""

    search: tuple[Strategy, ...] = Field(min_length=1, max_length=5)
    init: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    # true: one independent one-parameter search per (strategy of `search`, schedule), all scored in
    # one batched rollout (Table I: C1..C5 x acc/dec in one run); false: one search of all of them
    separately: bool = False

    @pydantic.field_validator("search")
    @classmethod
    def _distinct(cls, v):
        if len(set(v)) != len(v):
            raise ValueError(f"strategies must be distinct, got {list(v)}")
        return v

    @pydantic.field_validator("init")
    @classmethod
    def _finite(cls, v):
        if not all(math.isfinite(x) and abs(x) <= 1e3 for x in v):
            raise ValueError(f"init entries must be finite and within +-1000, got {list(v)}")
        return v


class Push(Strict):
    """An external horizontal push on the trunk (HAT CoM; `envs.scenario.push_force`): `force` N
    (forward +, backward -), from `start` s for `duration` s. Table I "ext push" (docs/beyond.md)."""

    force: float = Field(ge=-1000.0, le=1000.0)  # N; 1000 N is 1.3 g on the 80 kg body
    start: float = Field(ge=0.0, le=600.0)  # s
    duration: float = Field(gt=0.0, le=10.0)  # s

    @pydantic.field_validator("force")
    @classmethod
    def _nonzero(cls, v):
        if v == 0.0:
            raise ValueError("a push of 0 N does nothing; leave [push] out instead")
        return v

    @property
    def end(self) -> float:
        return self.start + self.duration
