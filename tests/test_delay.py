"""The delay buffer returns every signal exactly its delay late, across the wrap-around."""
import jax
import jax.numpy as jnp
import numpy as np

from neuromech import delay, sensors
from neuromech.body import DEFAULT


def test_every_delay_is_exact_across_wraparound():
    delays = np.array([0, 1, 5, 10, 20, 35], np.int32)
    L = delay.length_for(delays)
    n_sig = delays.size
    x0 = jnp.full((n_sig,), -1.0)
    ring = delay.init(x0, L)
    got = []
    for t in range(4 * L + 3):  # several wrap-arounds
        x = jnp.full((n_sig,), float(t))
        ring = delay.write(ring, jnp.int32(t), x)
        got.append(np.asarray(delay.read(ring, jnp.int32(t), jnp.asarray(delays))))
    got = np.array(got)
    for i, d in enumerate(delays):
        t = np.arange(got.shape[0])
        want = np.where(t - d >= 0, t - d, -1.0)  # before any write at t - d: the initial fill
        np.testing.assert_array_equal(got[:, i], want, err_msg=f"delay {d}")


def test_delay_buffer_jits_and_scans_like_the_python_loop():
    delays = jnp.asarray([3, 7], jnp.int32)
    ring0 = delay.init(jnp.zeros(2), 8)

    def body(ring, t):
        ring = delay.write(ring, t, jnp.stack([t, 2 * t]).astype(jnp.float32))
        return ring, delay.read(ring, t, delays)

    _, out = jax.jit(lambda r: jax.lax.scan(body, r, jnp.arange(30)))(ring0)
    t = np.arange(30)
    np.testing.assert_array_equal(np.asarray(out)[:, 0], np.maximum(t - 3, 0) * (t >= 3))
    np.testing.assert_array_equal(np.asarray(out)[:, 1], 2 * np.maximum(t - 7, 0) * (t >= 7))


def test_neural_delays_in_steps_match_the_facts_sheet():
    d = sensors.delay_steps(DEFAULT, 5e-4)
    s = sensors.unpack(jnp.asarray(d))
    np.testing.assert_array_equal(np.asarray(s.f[0]), [5, 5, 5, 5, 10, 10, 20, 20, 20])  # 2.5/5/10 ms
    assert int(s.theta) == 35 and int(s.d_ank[0]) == 35  # 17.5 ms
    assert int(s.contact[0]) == 10 and int(s.load[1]) == 5
    np.testing.assert_array_equal(sensors.efferent_steps(DEFAULT, 5e-4)[:9], [5, 5, 5, 5, 10, 10, 20, 20, 20])


def test_a_step_that_does_not_divide_the_delays_is_refused():
    import pytest
    with pytest.raises(ValueError, match="does not divide"):
        sensors.delay_steps(DEFAULT, 3e-4)


def test_pack_unpack_round_trip():
    v = jnp.arange(sensors.N_SIG, dtype=jnp.float32)
    np.testing.assert_array_equal(np.asarray(sensors.pack(sensors.unpack(v))), np.asarray(v))
