"""Every physical number of the body in one typed, immutable place (SI units, radians).

Sources are the keys of `shared/reference/model_facts.md` (S14 = Song 2014 `nms_MechInit.m`,
G06 = Geyer 2006). Where the facts sheet has a gap, the choice is marked CHOICE and listed in
`docs/model.md`.

Angle convention (facts, "inner angles"): ankle phi_a = 90 deg neutral, larger = plantarflexion;
knee phi_k = 180 deg straight, smaller = flexed; hip phi_h = 180 deg straight, larger = extension;
trunk pitch theta > 0 = forward lean. MuJoCo's hinge coordinates q relate to them as
phi_h = pi + q_hip, phi_k = pi - q_knee, phi_a = pi/2 + q_ankle (see `skeleton.py`).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

G = 9.81  # m/s^2

MUSCLES = ("HFL", "GLU", "HAM", "RF", "VAS", "BFSH", "GAS", "SOL", "TA")
N_MUS = len(MUSCLES)  # per leg
LEGS = ("r", "l")
JOINTS = ("hip", "knee", "ankle")
DEG = math.pi / 180.0


@dataclasses.dataclass(frozen=True)
class Segments:
    """Segment geometry and inertia (facts §1.1, S14 2D variant)."""

    # HAT: hip joint to top 0.80 m; CoM 0.35 m above hip (S14 = G06).
    m_hat: float = 53.5  # kg
    i_hat: float = 2.5  # kg m^2 (S14; G06 has 3.0 -- CHOICE: S14, facts gap 4)
    hat_com: float = 0.35  # m above hip
    hat_len: float = 0.80  # m
    # thigh: hip to knee 0.46 m (S14), CoM 0.28 m from the knee.
    m_thigh: float = 8.5
    i_thigh: float = 0.15
    l_thigh: float = 0.46
    thigh_com_from_distal: float = 0.28
    # shank: knee to ankle 0.46 m (S14), CoM 0.28 m from the ankle.
    m_shank: float = 3.5
    i_shank: float = 0.05
    l_shank: float = 0.46
    shank_com_from_distal: float = 0.28
    # foot: ankle 0.08 m above the sole (S14); heel-ball 0.20 m.
    # CHOICE: the ankle's projection on the sole lies 0.16 m behind the ball (G06's ball-ankle
    # distance kept as the horizontal lever arm) and so 0.04 m in front of the heel.
    m_foot: float = 1.25
    i_foot: float = 0.005
    ankle_height: float = 0.08
    ball_x: float = 0.16  # m, forward of the ankle projection
    heel_x: float = -0.04  # m
    foot_com_x: float = 0.02  # m (0.14 m from the ball along the sole)
    foot_com_z: float = -0.01  # m below the ankle (CoM height 0.07 m above the sole)

    @property
    def mass(self) -> float:
        return self.m_hat + 2 * (self.m_thigh + self.m_shank + self.m_foot)

    @property
    def weight(self) -> float:
        return self.mass * G


@dataclasses.dataclass(frozen=True)
class Contact:
    """Geyer–Herr ground contact, one point at heel and ball of each foot (facts §3, G06/S14)."""

    k_n: float = 80.0 * G / 0.01  # N/m, 78 480
    v_n_max: float = 0.03  # m/s
    k_t: float = 80.0 * G / 0.1  # N/m, 7 848
    v_t_max: float = 0.03  # m/s
    mu_slide: float = 0.8
    mu_stick: float = 0.9
    v_limit: float = 0.01  # m/s, slide -> stick


@dataclasses.dataclass(frozen=True)
class JointLimits:
    """Soft joint limits on the inner angles (facts §1.3, G06/S14)."""

    ankle_lo: float = 70.0 * DEG
    ankle_hi: float = 130.0 * DEG
    knee_hi: float = 175.0 * DEG
    hip_hi: float = 230.0 * DEG
    c: float = 0.3 / DEG  # N m / rad (0.3 N m / deg)
    w_max: float = 1.0 * DEG  # rad/s


def _arr(*v) -> np.ndarray:
    return np.asarray(v, dtype=np.float64)


@dataclasses.dataclass(frozen=True, eq=False)
class MuscleTable:
    """The 9 MTUs of one leg (facts §2.1–2.3, S14). Arrays are (9,) or (9, 3) = (muscle, joint).

    Joint columns: hip, knee, ankle. `a` is +1 where the muscle's torque increases the inner
    angle, -1 where it decreases it, 0 where it does not span the joint. `s == 0` marks a constant
    moment arm r = r_max; otherwise r(phi) = r_max cos(s (phi - phi_max)).
    """

    f_max: np.ndarray = dataclasses.field(default_factory=lambda: _arr(2000, 1500, 3000, 1200, 6000, 350, 1500, 4000, 800))
    l_opt: np.ndarray = dataclasses.field(default_factory=lambda: _arr(0.11, 0.11, 0.10, 0.08, 0.08, 0.12, 0.05, 0.04, 0.06))
    v_max: np.ndarray = dataclasses.field(default_factory=lambda: _arr(12, 12, 12, 12, 12, 12, 12, 6, 12))  # l_opt/s
    l_slack: np.ndarray = dataclasses.field(default_factory=lambda: _arr(0.10, 0.13, 0.31, 0.35, 0.23, 0.10, 0.40, 0.26, 0.24))
    # metabolic inputs (SA11): fast-twitch fraction; mass from rho*l_opt*F_max/sigma (facts §2.1).
    ft_frac: np.ndarray = dataclasses.field(default_factory=lambda: _arr(0.45, 0.50, 0.40, 0.55, 0.50, 0.35, 0.50, 0.25, 0.30))
    a: np.ndarray = dataclasses.field(default_factory=lambda: np.array([
        # hip knee ankle
        [-1, 0, 0],   # HFL
        [+1, 0, 0],   # GLU
        [+1, -1, 0],  # HAM
        [-1, +1, 0],  # RF
        [0, +1, 0],   # VAS
        [0, -1, 0],   # BFSH
        [0, -1, +1],  # GAS
        [0, 0, +1],   # SOL
        [0, 0, -1],   # TA
    ], dtype=np.float64))
    r_max: np.ndarray = dataclasses.field(default_factory=lambda: np.array([
        [0.08, 0, 0], [0.08, 0, 0], [0.08, 0.05, 0], [0.08, 0.06, 0], [0, 0.06, 0],
        [0, 0.04, 0], [0, 0.05, 0.06], [0, 0, 0.06], [0, 0, 0.04]], dtype=np.float64))
    r_min: np.ndarray = dataclasses.field(default_factory=lambda: np.array([
        [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0.04, 0], [0, 0.04, 0],
        [0, 0, 0], [0, 0.02, 0.02], [0, 0, 0.02], [0, 0, 0.01]], dtype=np.float64))
    phi_max_deg: np.ndarray = dataclasses.field(default_factory=lambda: np.array([
        [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 165, 0], [0, 165, 0],
        [0, 0, 0], [0, 140, 100], [0, 0, 100], [0, 0, 80]], dtype=np.float64))
    phi_min_deg: np.ndarray = dataclasses.field(default_factory=lambda: np.array([
        [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 45, 0], [0, 45, 0],
        [0, 0, 0], [0, 45, 180], [0, 0, 180], [0, 0, 180]], dtype=np.float64))
    phi_ref_deg: np.ndarray = dataclasses.field(default_factory=lambda: np.array([
        [160, 0, 0], [120, 0, 0], [150, 180, 0], [170, 125, 0], [0, 120, 0],
        [0, 160, 0], [0, 165, 80], [0, 0, 90], [0, 0, 110]], dtype=np.float64))
    rho: np.ndarray = dataclasses.field(default_factory=lambda: np.array([
        [0.5, 0, 0], [0.5, 0, 0], [0.5, 0.5, 0], [0.3, 0.5, 0], [0, 0.6, 0],
        [0, 0.7, 0], [0, 0.7, 0.7], [0, 0, 0.5], [0, 0, 0.7]], dtype=np.float64))

    def _content(self) -> tuple:
        return tuple((f.name, np.asarray(getattr(self, f.name)).shape, np.asarray(getattr(self, f.name)).tobytes())
                     for f in dataclasses.fields(self))

    # equal and hashed by value: a Body is a static (hashed) field of the jitted env constants, and two
    # tables with equal arrays must select the same compiled function
    def __eq__(self, other) -> bool:
        return type(other) is type(self) and self._content() == other._content()

    def __hash__(self) -> int:
        return hash(self._content())

    @property
    def s(self) -> np.ndarray:
        """(9, 3) cosine-arm shape factor s = arccos(r_min/r_max)/(phi_min - phi_max); 0 = constant arm."""
        var = self.r_min > 0
        safe_rmax = np.where(var, self.r_max, 1.0)
        dphi = np.where(var, (self.phi_min_deg - self.phi_max_deg) * DEG, 1.0)
        return np.where(var, np.arccos(np.where(var, self.r_min / safe_rmax, 1.0)) / dphi, 0.0)

    @property
    def mass(self) -> np.ndarray:
        """(9,) kg, m = rho_tissue l_opt F_max / sigma (facts §2.1)."""
        return 1059.7 * self.l_opt * self.f_max / 0.25e6


@dataclasses.dataclass(frozen=True)
class MuscleShared:
    """Constants shared by all MTUs (facts §2.2, identical in G06, S14 and the ports)."""

    w: float = 0.56
    c: float = 0.05
    N: float = 1.5
    K: float = 5.0
    eps_ref: float = 0.04
    tau_act: float = 0.01  # s (CHOICE: the single 10 ms lag of the Simulink lineage, facts §2.5)
    a_min: float = 0.01  # stimulation floor and initial activation


@dataclasses.dataclass(frozen=True)
class Delays:
    """One-way neural delays in seconds (facts §4, S14 / NT-model)."""

    short: float = 0.0025  # hip muscles (HFL, GLU, HAM, RF), leg load
    mid: float = 0.005  # knee muscles (VAS, BFSH), foot contact
    long: float = 0.010  # ankle muscles (GAS, SOL, TA)
    trunk: float = 0.0175  # theta, dtheta to M3; alpha_tgt - theta to the swing modules

    def muscle(self) -> np.ndarray:
        """(9,) afferent = efferent delay per muscle, in s."""
        return np.array([self.short] * 4 + [self.mid] * 2 + [self.long] * 3)


@dataclasses.dataclass(frozen=True)
class Body:
    seg: Segments = Segments()
    contact: Contact = Contact()
    limits: JointLimits = JointLimits()
    mtu: MuscleTable = MuscleTable()
    mus: MuscleShared = MuscleShared()
    delays: Delays = Delays()


DEFAULT = Body()


# ---------------------------------------------------------------- the ankle-angle reference (facts gap 4)
ANKLE_REFERENCES = ("sole", "ball_line")


def ball_line_offset(seg: Segments = Segments()) -> float:
    """rad, the angle between the sole and the ankle-ball line of S14's raised ankle: atan(0.08 / 0.16) = 26.6 deg."""
    return math.atan2(seg.ankle_height, seg.ball_x)


def with_ankle_reference(body: Body, reference: str) -> Body:
    """`body` with its ankle numbers (the GAS, SOL and TA phi_ref, phi_max, phi_min at the ankle, and the two
    ankle stops) read against `reference`.

    "sole" (ours, the default): phi_a is the shank-sole angle, 90 deg with the sole perpendicular to the shank;
    the numbers are used as tabulated. G06 puts the ankle on the sole line, where the sole and the ankle-ball
    line are one, so its numbers (which S14 keeps for the stops) mean this.
    "ball_line": S14's phi_a taken to the ankle-ball line, which S14's 8 cm ankle height tilts
    `ball_line_offset` (26.6 deg) below the sole; that angle is phi_a + 26.6 deg, so in the plant's phi_a every
    ankle number moves 26.6 deg down (the stops become 43.4-103.4 deg: 46.6 deg of dorsiflexion, 13.4 deg of
    plantarflexion). Nothing else changes.
    """
    if reference == "sole":
        return body
    if reference != "ball_line":
        raise ValueError(f"ankle reference {reference!r} is not one of {', '.join(ANKLE_REFERENCES)}")
    d = ball_line_offset(body.seg)
    t = body.mtu
    spans = np.abs(t.a[:, 2]) > 0  # GAS, SOL, TA
    shift = lambda a: np.where(spans, a[:, 2] - d / DEG, a[:, 2])  # noqa: E731  (ankle column, deg)
    col = lambda a: np.concatenate([a[:, :2], shift(a)[:, None]], axis=1)  # noqa: E731
    mtu = dataclasses.replace(t, phi_ref_deg=col(t.phi_ref_deg), phi_max_deg=col(t.phi_max_deg),
                              phi_min_deg=col(t.phi_min_deg))
    lim = dataclasses.replace(body.limits, ankle_lo=body.limits.ankle_lo - d, ankle_hi=body.limits.ankle_hi - d)
    return dataclasses.replace(body, mtu=mtu, limits=lim)
