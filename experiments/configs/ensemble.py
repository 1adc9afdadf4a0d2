"""The ensemble of perturbed courses a candidate runs on (config `[robust]`, docs/search.md §Robust gaits).

Every scenario of a search becomes E member scenarios, one per course: its own rough terrain (a seed
from `seeds`, or `members` seeds drawn from `seed`) of height bound `roughness`, a start speed
jittered by up to `start_speed_jitter_pct` percent and start inner angles (hip, knee, ankle of each
leg) jittered by up to `joint_angle_jitter_deg` degrees each, and white noise of std `sensor_noise` on every
sensor sample (units of `neuromech.sensors.noise_scale`: 1 % of F_max, 0.01 rad, 1 cm ... per 0.01), its own
stream per member, and every target switch (with the pushes) moved by up to `switch_jitter_s` seconds,
one shift per member: the gait phase at which a command changes is otherwise the same on every
course (a stride is about 0.7 s), and a speed change found at one phase may fall at another. The same E courses serve every scenario of a run
(common random numbers), and they follow from the config alone, so a resumed run scores on the very
same ensemble. The members are scenario columns of the one batched rollout (`envs.rollout.evaluate`);
`optim.search` aggregates a candidate's E members per scenario: the worst Eq. (2)/(3) branch decides,
then the mean cost of the members on that branch.
"""
from __future__ import annotations

import dataclasses
from typing import Annotated

import numpy as np
import pydantic
from pydantic import BaseModel, ConfigDict, Field

from envs.scenario import ScenarioSpec


class Robust(BaseModel):
    """`[robust]`: members (count) or seeds (explicit terrain seeds), roughness m (0: flat courses; None:
    the config's terrain.amp),
    start_speed_jitter_pct % (uniform in +-pct of each scenario's start speed), joint_angle_jitter_deg
    degrees (uniform in +-deg on each of the 6 start inner angles), sensor_noise (std of the white
    noise on each sensor sample, units of `neuromech.sensors.noise_scale`), switch_jitter_s s (uniform
    in +-s, one shift per member of every target switch and push window), seed (of the draws)."""

    model_config = ConfigDict(frozen=True, extra="forbid", strict=True)

    members: int | None = Field(None, ge=1, le=256)
    seeds: tuple[Annotated[int, Field(ge=0, lt=2**31)], ...] | None = Field(None, min_length=1, max_length=256)
    roughness: float | None = Field(None, ge=0.0, le=0.1)  # m; None: the config's terrain.amp
    start_speed_jitter_pct: float = Field(0.0, ge=0.0, le=50.0)  # %
    joint_angle_jitter_deg: float = Field(0.0, ge=0.0, le=10.0)  # degrees
    sensor_noise: float = Field(0.0, ge=0.0, le=0.1)  # units of neuromech.sensors.noise_scale
    switch_jitter_s: float = Field(0.0, ge=0.0, le=2.0)  # s
    seed: int = Field(0, ge=0, lt=2**31)

    @pydantic.model_validator(mode="after")
    def _one(self):
        if (self.members is None) == (self.seeds is None):
            raise ValueError("give exactly one of members (a count) or seeds (a list of terrain seeds)")
        return self

    @property
    def n_members(self) -> int:
        return self.members if self.seeds is None else len(self.seeds)

    def courses(self) -> list[tuple[int | None, float, tuple[float, ...], int, float]]:
        """(terrain seed or None for flat, start-speed factor, 6 start-angle offsets in degrees or (),
        sensor-noise seed, switch shift in s) of each member. Each kind of draw comes after the kinds older than it, so
        adding one leaves the others unchanged."""
        rng = np.random.default_rng(self.seed)
        seeds = (rng.integers(0, 2**31, self.n_members).tolist() if self.seeds is None else list(self.seeds))
        jitter = rng.uniform(-1.0, 1.0, self.n_members) * self.start_speed_jitter_pct / 100.0
        angles = rng.uniform(-1.0, 1.0, (self.n_members, 6)) * self.joint_angle_jitter_deg
        pose = [tuple(round(float(x), 9) for x in a) if self.joint_angle_jitter_deg > 0 else () for a in angles]
        noise = rng.integers(0, 2**31, self.n_members).tolist()
        shift = rng.uniform(-1.0, 1.0, self.n_members) * self.switch_jitter_s
        return [(None if self.roughness == 0.0 else int(s), float(1.0 + j), p, int(k), round(float(d), 9))
                for s, j, p, k, d in zip(seeds, jitter, pose, noise, shift)]


def _amp(spec: ScenarioSpec, robust: Robust) -> float:
    return spec.rough_amp if robust.roughness is None else robust.roughness


def _shifted(spec: ScenarioSpec, d: float) -> dict:
    """seg_start[1:] and the push windows of `spec` moved by d s (nothing when d = 0)."""
    if d == 0.0 or len(spec.seg_start) < 2:
        return {}
    starts = (spec.seg_start[0],) + tuple(round(x + d, 9) for x in spec.seg_start[1:])
    if starts[1] <= 0.0 or starts[-1] >= spec.t_end:
        raise ValueError(f"{spec.label}: robust.switch_jitter_s moves a target switch to {starts[1:]} s, "
                         f"outside (0, t_sim = {spec.t_end:g} s)")
    move = lambda xs: tuple(round(x + d, 9) if f != 0.0 else x for x, f in zip(xs, spec.push_f))
    return {"seg_start": starts, "push_start": move(spec.push_start), "push_end": move(spec.push_end)}


def expand(spec: ScenarioSpec, robust: Robust) -> tuple[ScenarioSpec, ...]:
    """The E member scenarios of `spec` (labels `<label>_m<e>`)."""
    return tuple(dataclasses.replace(spec, label=f"{spec.label}_m{e}", rough_seed=s,
                                     rough_amp=_amp(spec, robust),
                                     v_start=round(spec.v_start * f, 9), pose_jitter_deg=p,
                                     sensor_noise=robust.sensor_noise, noise_seed=k if robust.sensor_noise > 0 else 0,
                                     **_shifted(spec, d))
                 for e, (s, f, p, k, d) in enumerate(robust.courses()))
