"""Random keys of a batch of episodes: one key for the whole batch, or one per episode.

With one key per episode (a key array of shape [B]) each episode's draws depend on its own key
alone, not on the batch it runs in: what lets a fixed test suite batch many layouts together
and still give each the numbers it gets alone (:mod:`lrcam.suites`).
"""

from __future__ import annotations

from typing import Any

import jax
from jax import Array


def normal(key: Array, shape: tuple[int, ...], dtype: Any) -> Array:
    """Standard normal draws of ``shape`` [B, ...] from one key, or from one key per episode
    [B] (episode b's from key b)."""
    if key.ndim == 0:
        return jax.random.normal(key, shape, dtype)
    return jax.vmap(lambda k: jax.random.normal(k, shape[1:], dtype))(key)


def uniform(key: Array, shape: tuple[int, ...]) -> Array:
    """Uniform [0, 1) draws of ``shape`` [B, ...], as :func:`normal`."""
    if key.ndim == 0:
        return jax.random.uniform(key, shape)
    return jax.vmap(lambda k: jax.random.uniform(k, shape[1:]))(key)


def next_key(key: Array) -> Array:
    """The key for the next step (each key of a batch of keys renewed on its own)."""
    if key.ndim == 0:
        return jax.random.split(key)[0]
    return jax.vmap(lambda k: jax.random.split(k)[0])(key)
