"""Random keys of a batch of episodes: one key for the whole batch, or one per episode.

With one key per episode (a key array of shape [B]) each episode's draws depend on its own key
alone, not on the batch it runs in: what lets a fixed test suite batch many layouts together
and still give each the numbers it gets alone (:mod:`lrcam.suites`).

Every draw here is the draw of ``jax.random`` of the same shape, bit for bit, made as one flat
vector and reshaped: XLA compiles a multi-dimensional threefry draw 3 to 4 times slower than a
flat one (docs/performance.md, "Random draws"). Scenario samplers and the LR-CAM agent's
sampled latents and actions draw through these too.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
from jax import Array


def flat(draw: Any, key: Array, shape: tuple[int, ...], **options: Any) -> Array:
    """``draw(key, shape, **options)`` (a ``jax.random`` sampler) bit for bit, drawn flat."""
    return draw(key, (math.prod(shape),), **options).reshape(shape)


def normal(key: Array, shape: tuple[int, ...], dtype: Any = jnp.float32) -> Array:
    """Standard normal draws of ``shape`` [B, ...] from one key, or from one key per episode
    [B] (episode b's from key b)."""
    if key.ndim == 0:
        return flat(jax.random.normal, key, shape, dtype=dtype)
    return jax.vmap(lambda k: flat(jax.random.normal, k, shape[1:], dtype=dtype))(key)


def uniform(key: Array, shape: tuple[int, ...], minval: Any = 0.0, maxval: Any = 1.0) -> Array:
    """Uniform draws in [minval, maxval) (scalars) of ``shape`` [B, ...], as :func:`normal`."""
    if key.ndim == 0:
        return flat(jax.random.uniform, key, shape, minval=minval, maxval=maxval)
    return jax.vmap(lambda k: flat(jax.random.uniform, k, shape[1:], minval=minval,
                                   maxval=maxval))(key)


def randint(key: Array, shape: tuple[int, ...], minval: int, maxval: int) -> Array:
    """Integers in [minval, maxval) of ``shape`` from one key (``jax.random.randint``)."""
    return flat(jax.random.randint, key, shape, minval=minval, maxval=maxval)


def categorical(key: Array, logits: Array) -> Array:
    """One draw per row of ``logits`` [..., K] over its last axis, from one key
    (``jax.random.categorical``): the rows drawn as one [R, K] batch."""
    k = logits.shape[-1]
    return jax.random.categorical(key, logits.reshape(-1, k)).reshape(logits.shape[:-1])


def next_key(key: Array) -> Array:
    """The key for the next step (each key of a batch of keys renewed on its own)."""
    if key.ndim == 0:
        return jax.random.split(key)[0]
    return jax.vmap(lambda k: jax.random.split(k)[0])(key)
