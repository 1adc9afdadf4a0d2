"""What the reflex controller senses, how it is packed into the delay buffer, and each signal's delay.

The step writes one packed vector of raw (undelayed) sensor values per time step into a ring buffer
(`neuromech.delay`); the controller receives `unpack(read(...))`, every field already late by its
own afferent delay (facts §4). Leg axis first everywhere: index 0 = right, 1 = left; muscles in
`body.MUSCLES` order.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct

from neuromech.body import N_MUS, Body


@struct.dataclass
class Sensors:
    """Sensor values as the spinal/supraspinal layers see them (delayed by `delay_steps`).

    Fields (shapes, units):
      f:       (2, 9) N, MTU force (afferent delay per muscle)
      l_ce:    (2, 9) 1, CE length / l_opt
      v_ce:    (2, 9) l_opt/s, CE velocity, positive = lengthening
      load:    (2,) 1, vertical ground force of the foot / body weight (2.5 ms)
      contact: (2,) 1, 1.0 when any contact point of the foot carries load (5 ms)
      theta:   () rad, trunk pitch, forward lean positive (17.5 ms)
      dtheta:  () rad/s (17.5 ms)
      phi_h:   (2,) rad, hip inner angle (2.5 ms)
      phi_k:   (2,) rad, knee inner angle (5 ms)
      d_ank:   (2,) m, x_hip - x_ankle of each leg (17.5 ms; supraspinal foot placement)
      v_ank:   (2,) m/s, d/dt of d_ank (17.5 ms)
    """

    f: jnp.ndarray
    l_ce: jnp.ndarray
    v_ce: jnp.ndarray
    load: jnp.ndarray
    contact: jnp.ndarray
    theta: jnp.ndarray
    dtheta: jnp.ndarray
    phi_h: jnp.ndarray
    phi_k: jnp.ndarray
    d_ank: jnp.ndarray
    v_ank: jnp.ndarray


# (name, shape) in packing order; the packed vector is their concatenation.
LAYOUT: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("f", (2, N_MUS)),
    ("l_ce", (2, N_MUS)),
    ("v_ce", (2, N_MUS)),
    ("load", (2,)),
    ("contact", (2,)),
    ("theta", ()),
    ("dtheta", ()),
    ("phi_h", (2,)),
    ("phi_k", (2,)),
    ("d_ank", (2,)),
    ("v_ank", (2,)),
)
N_SIG = sum(int(np.prod(s)) for _, s in LAYOUT)


def pack(s: Sensors) -> jnp.ndarray:
    """Sensors -> (N_SIG,) vector."""
    return jnp.concatenate([jnp.reshape(getattr(s, n), (-1,)) for n, _ in LAYOUT])


def unpack(v: jnp.ndarray) -> Sensors:
    """(N_SIG,) vector -> Sensors."""
    out, i = {}, 0
    for n, shape in LAYOUT:
        k = int(np.prod(shape))
        out[n] = jnp.reshape(v[i:i + k], shape)
        i += k
    return Sensors(**out)


# CHOICE (facts sheet: no sensor noise model): the scale of each signal in which `[robust]
# sensor_noise` is given, so sigma = 0.01 is 1 % of F_max, 0.01 l_opt, 0.01 l_opt/s, 0.01 BW,
# 0.01 rad (0.57 deg), 0.01 rad/s, 1 cm and 1 cm/s; the contact switch is not perturbed (its load is)
def noise_scale(body: Body) -> np.ndarray:
    """(N_SIG,) the unit of each packed signal's noise: F_max for forces, 1 in SI (or normalised) units
    for the rest, 0 for the contact flags."""
    per = {"f": np.broadcast_to(body.mtu.f_max, (2, N_MUS)), "contact": np.zeros((2,))}
    return np.concatenate([np.reshape(np.broadcast_to(per.get(n, 1.0), s), (-1,)) for n, s in LAYOUT]).astype(np.float32)


def delays_seconds(body: Body) -> dict[str, np.ndarray]:
    """Afferent delay of every field in seconds, broadcast to the field's shape (facts §4)."""
    d = body.delays
    per_mus = np.broadcast_to(d.muscle(), (2, N_MUS))
    return {
        "f": per_mus, "l_ce": per_mus, "v_ce": per_mus,
        "load": np.full((2,), d.short),
        "contact": np.full((2,), d.mid),
        "theta": np.array(d.trunk), "dtheta": np.array(d.trunk),
        "phi_h": np.full((2,), d.short),
        "phi_k": np.full((2,), d.mid),
        "d_ank": np.full((2,), d.trunk), "v_ank": np.full((2,), d.trunk),
    }


def delay_steps(body: Body, dt: float) -> np.ndarray:
    """(N_SIG,) int: afferent delay of each packed signal in whole time steps."""
    secs = delays_seconds(body)
    flat = np.concatenate([np.reshape(np.broadcast_to(secs[n], s), (-1,)) for n, s in LAYOUT])
    return _to_steps(flat, dt)


def efferent_steps(body: Body, dt: float) -> np.ndarray:
    """(2*9,) int: efferent (stimulation -> muscle) delay per muscle in whole steps, legs flattened."""
    return _to_steps(np.tile(body.delays.muscle(), 2), dt)


def _to_steps(secs: np.ndarray, dt: float) -> np.ndarray:
    steps = np.rint(secs / dt).astype(np.int32)
    if np.any(np.abs(steps * dt - secs) > 1e-9):
        raise ValueError(f"dt = {dt} s does not divide the neural delays {sorted(set(secs.tolist()))} s; "
                         "choose dt as a divisor of 0.5 ms")
    return steps
