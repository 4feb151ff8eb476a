"""lrcam.rng draws what jax.random draws, bit for bit (it only draws flat and reshapes, which
XLA compiles faster), from one key or from one key per episode."""

import jax
import jax.numpy as jnp
import numpy as np

from lrcam import rng


def test_draws_equal_jax_random_bit_for_bit():
    shape = (6, 4, 2)
    key = jax.random.key(11)
    lo, hi = jnp.float32(-1.25), jnp.float32(3.5)  # traced bounds, as the samplers pass them
    got = jax.jit(lambda k, a, b: rng.uniform(k, shape, a, b))(key, lo, hi)
    want = jax.random.uniform(key, shape, minval=lo, maxval=hi)
    assert got.shape == shape and np.array_equal(np.asarray(got), np.asarray(want))
    assert np.array_equal(np.asarray(rng.uniform(key, shape)),
                          np.asarray(jax.random.uniform(key, shape)))
    assert np.array_equal(np.asarray(rng.normal(key, shape)),
                          np.asarray(jax.random.normal(key, shape)))
    # One key per episode: episode b's draws are those of key b alone.
    keys = jax.random.split(key, shape[0])
    per = np.asarray(rng.normal(keys, shape, jnp.float32))
    assert np.array_equal(per[-1], np.asarray(jax.random.normal(keys[-1], shape[1:])))
    per = np.asarray(rng.uniform(keys, shape, -2.0, 2.0))
    assert np.array_equal(per[-1], np.asarray(jax.random.uniform(keys[-1], shape[1:],
                                                                 minval=-2.0, maxval=2.0)))


def test_integer_and_categorical_draws_equal_jax_random_bit_for_bit():
    key = jax.random.key(5)
    got = rng.randint(key, (6, 4), 0, 3)
    assert np.array_equal(np.asarray(got), np.asarray(jax.random.randint(key, (6, 4), 0, 3)))
    # Logits [B, N, K] as the LR-CAM agent samples them, spread so that every action is drawn.
    logits = jax.random.normal(jax.random.key(6), (6, 4, 3)) * 2.0
    got = np.asarray(jax.jit(rng.categorical)(key, logits))
    want = np.asarray(jax.random.categorical(key, logits))
    assert got.shape == (6, 4) and np.array_equal(got, want)
    assert set(got.ravel().tolist()) == {0, 1, 2}
