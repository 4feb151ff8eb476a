"""The paper's *moderate* scenario: starts and goals drawn uniformly in an annulus, so a robot is
usually in conflict with at most two others."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import rng
from lrcam.config import SimConfig
from lrcam.controllers import controller_id
from lrcam.scenarios.base import (
    MAX_COVER,
    EpisodeSpec,
    ScenarioConfig,
    finish_spec,
    place_apart,
    random_frozen,
    redraw_failures,
)

# Candidates drawn per robot slot; the first one that keeps its distances is taken.
_CANDIDATES = 64


@dataclass(frozen=True)
class ModerateConfig(ScenarioConfig):
    """Attributes:
    inner_radius, outer_radius: the annulus r1 <= rho <= r2 [m] for starts and goals.
    min_travel: a goal at least this far from its own start, so no episode is trivial [m].
    heading_perturbation_deg: starts face their goal, give or take up to this (the paper's
        "random perturbation" of the initial state) [deg].
    Starts are at least 2d apart from each other, goals likewise.
    """

    inner_radius: float = 1.0
    outer_radius: float = 2.0
    min_travel: float = 0.5
    heading_perturbation_deg: float = 10.0


def validate(cfg: ModerateConfig, sim: SimConfig) -> None:
    cfg.validate_common()
    r1, r2 = cfg.inner_radius, cfg.outer_radius
    if not (math.isfinite(r1) and r1 >= 0):
        raise ValueError(f"inner radius must be >= 0, got {r1!r}")
    if not (math.isfinite(r2) and r2 > r1):
        raise ValueError(f"outer radius must be larger than the inner radius {r1:g}, got {r2!r}")
    if not (math.isfinite(cfg.min_travel) and 0 <= cfg.min_travel < 2 * r2):
        raise ValueError(f"min_travel must be in [0, {2 * r2:g}) m, got {cfg.min_travel!r}")
    if not 0 <= cfg.heading_perturbation_deg <= 180:
        raise ValueError(
            f"heading perturbation must be in [0, 180] deg, got {cfg.heading_perturbation_deg!r}"
        )
    d = sim.danger_radius
    area = math.pi * (r2 * r2 - r1 * r1)
    cover = cfg.num_agents * math.pi * d * d / area
    if cover > MAX_COVER:
        raise ValueError(
            f"annulus {r1:g}..{r2:g} m is too small to place {cfg.num_agents} robots 2d = "
            f"{2 * d:g} m apart (cover {cover:.2f} > {MAX_COVER}); enlarge the outer radius"
        )


def _annulus_points(key: Array, shape: tuple[int, ...], r1: float, r2: float) -> Array:
    k_r, k_a = jax.random.split(key)
    rho = jnp.sqrt(rng.uniform(k_r, shape, minval=r1 * r1, maxval=r2 * r2))
    ang = rng.uniform(k_a, shape, minval=0.0, maxval=2 * jnp.pi)
    return rho[..., None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], axis=-1)


def _sample_once(
    key: Array, cfg: ModerateConfig, sim: SimConfig, frozen: Array
) -> tuple[Array, Array, Array]:
    # Only the geometry is static: configs that differ in frozen robots or stop-and-stay share
    # one compiled sampler.
    geometry = (cfg.num_agents, cfg.inner_radius, cfg.outer_radius, cfg.min_travel,
                cfg.heading_perturbation_deg, sim.danger_radius)
    return _sample_geometry(key, geometry, frozen)


@partial(jax.jit, static_argnums=(1,))
def _sample_geometry(
    key: Array, geometry: tuple, frozen: Array
) -> tuple[Array, Array, Array]:
    n, r1, r2, min_travel, heading_deg, d = geometry
    num_envs = frozen.shape[0]
    k_s, k_g, k_h = jax.random.split(key, 3)
    shape = (num_envs, n, _CANDIDATES)
    starts, ok_s = place_apart(_annulus_points(k_s, shape, r1, r2), 2 * d)
    # Goals keep 2d from each other and from every frozen robot (a goal on one is unreachable).
    goals, ok_g = place_apart(_annulus_points(k_g, shape, r1, r2), 2 * d, starts, min_travel,
                              blocked=frozen)
    half = math.radians(heading_deg)
    bearing = jnp.arctan2(goals[..., 1] - starts[..., 1], goals[..., 0] - starts[..., 0])
    heading = bearing + rng.uniform(k_h, (num_envs, n), minval=-half, maxval=half)
    return jnp.concatenate([starts, heading[..., None]], axis=-1), goals, ok_s & ok_g


def sample(key: Array, cfg: ModerateConfig, sim: SimConfig, num_envs: int) -> EpisodeSpec:
    validate(cfg, sim)
    k_place, k_frozen = jax.random.split(key)
    n = cfg.num_agents
    seed = int(jax.random.randint(k_frozen, (), 0, 2**31 - 1))
    frozen = jnp.asarray(random_frozen(np.random.default_rng(seed), num_envs, n, cfg.num_frozen))
    start, goal = redraw_failures(lambda k: _sample_once(k, cfg, sim, frozen), k_place,
                                  f"{n} robots in the annulus", "enlarge it")
    controller = jnp.full((num_envs, n), controller_id("goal"), jnp.int32)
    return finish_spec(sim, start, goal, controller, frozen, cfg.stop_and_stay)
