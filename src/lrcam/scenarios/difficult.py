"""The paper's *difficult* scenario: robots on a circle, goals antipodal, every path crosses the
centre (so, with default controllers only, every robot is in conflict with several others)."""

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
from lrcam.scenarios.base import EpisodeSpec, ScenarioConfig, finish_spec, random_frozen


@dataclass(frozen=True)
class DifficultConfig(ScenarioConfig):
    """Attributes:
    radius: circle radius r [m]; the paper uses 1.5 to 1.7 (and 5.5 for its long-range figure).
    pos_perturbation: each start is moved by up to this much, uniformly in a disc [m].
    heading_perturbation_deg: headings point at the centre, give or take up to this [deg].
    """

    radius: float = 1.7
    pos_perturbation: float = 0.1
    heading_perturbation_deg: float = 10.0


def validate(cfg: DifficultConfig, sim: SimConfig) -> None:
    cfg.validate_common()
    if not (math.isfinite(cfg.radius) and cfg.radius > 0):
        raise ValueError(f"circle radius must be positive, got {cfg.radius!r}")
    d = sim.danger_radius
    if not 0 <= cfg.pos_perturbation <= d / 2:
        # Up to d/2 each, two neighbours placed 2d apart stay at least d apart.
        raise ValueError(
            f"position perturbation must be in [0, {d / 2:g}] m (d/2), got {cfg.pos_perturbation!r}"
        )
    if not 0 <= cfg.heading_perturbation_deg <= 180:
        raise ValueError(
            f"heading perturbation must be in [0, 180] deg, got {cfg.heading_perturbation_deg!r}"
        )
    n = cfg.num_agents
    if n >= 2:
        chord = 2 * cfg.radius * math.sin(math.pi / n)
        if chord < 2 * d - 1e-9:
            need = d / math.sin(math.pi / n)
            raise ValueError(
                f"circle radius {cfg.radius:g} m is too small to place {n} robots 2d = {2 * d:g} m "
                f"apart (needs at least {need:.3f} m)"
            )


def sample(key: Array, cfg: DifficultConfig, sim: SimConfig, num_envs: int) -> EpisodeSpec:
    validate(cfg, sim)
    k_place, k_frozen = jax.random.split(key)
    start, goal = _place(k_place, cfg.num_agents, num_envs, jnp.float32(cfg.radius),
                         cfg.pos_perturbation, cfg.heading_perturbation_deg)
    n = cfg.num_agents
    seed = int(jax.random.randint(k_frozen, (), 0, 2**31 - 1))
    frozen = random_frozen(np.random.default_rng(seed), num_envs, n, cfg.num_frozen)
    if cfg.num_frozen and n % 2 == 0:
        goal = _unblock_goals(start, goal, frozen, sim.danger_radius)
    controller = jnp.full((num_envs, n), controller_id("goal"), jnp.int32)
    return finish_spec(sim, start, goal, controller, jnp.asarray(frozen), cfg.stop_and_stay)


def _unblock_goals(start: Array, goal: Array, frozen: np.ndarray, d: float) -> Array:
    """With an even team, robot i's antipodal goal is robot i + N/2's start: if that robot is
    frozen, the goal can never be reached. Such a goal moves along the circle by half the
    spacing (pi / N), which puts it between two starts, clear of everyone."""
    n = start.shape[1]
    s, g = np.asarray(start), np.asarray(goal)
    gap = np.linalg.norm(g[:, :, None, :] - s[:, None, :, :2], axis=-1)  # [B, goal i, robot j]
    blocked = np.any((gap < 2 * d) & frozen[:, None, :], axis=-1) & ~frozen
    c, sn = np.cos(np.pi / n), np.sin(np.pi / n)
    rotated = np.stack([c * g[..., 0] - sn * g[..., 1], sn * g[..., 0] + c * g[..., 1]], -1)
    return jnp.asarray(np.where(blocked[..., None], rotated, g), jnp.float32)


@partial(jax.jit, static_argnums=(1, 2, 4, 5))
def _place(key: Array, n: int, num_envs: int, radius: Array, pos_perturbation: float,
           heading_perturbation_deg: float) -> tuple[Array, Array]:
    """Starts [B, N, 3] and antipodal goals [B, N, 2]; the radius is traced (no recompiles)."""
    k_rot, k_rad, k_phi, k_head = jax.random.split(key, 4)
    rotation = rng.uniform(k_rot, (num_envs, 1), minval=0.0, maxval=2 * jnp.pi)
    angle = rotation + 2 * jnp.pi * jnp.arange(n) / n
    nominal = radius * jnp.stack([jnp.cos(angle), jnp.sin(angle)], axis=-1)
    # Uniform in a disc: radius ~ sqrt(U).
    rad = pos_perturbation * jnp.sqrt(rng.uniform(k_rad, (num_envs, n)))
    phi = rng.uniform(k_phi, (num_envs, n), minval=0.0, maxval=2 * jnp.pi)
    start_xy = nominal + rad[..., None] * jnp.stack([jnp.cos(phi), jnp.sin(phi)], axis=-1)
    half = math.radians(heading_perturbation_deg)
    heading = jnp.arctan2(-start_xy[..., 1], -start_xy[..., 0]) + rng.uniform(
        k_head, (num_envs, n), minval=-half, maxval=half
    )
    start = jnp.concatenate([start_xy, heading[..., None]], axis=-1)
    return start, -start_xy  # goals antipodal through the centre: paths cross the origin
