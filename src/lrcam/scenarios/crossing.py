"""The *crossing* scenario: two robots whose straight paths cross at ``angle_deg`` (90 by
default), the encounter a user tries first after the head-on swap.

Each robot starts ``arm`` metres before the crossing point (give or take ``arm_jitter``, so the
pair meets there at the same time or up to ``arm_jitter / v_max`` seconds apart) and its goal
lies ``arm`` metres beyond it. The whole layout is rotated at random and moved by up to
``pos_perturbation``; headings point along the path, give or take ``heading_perturbation_deg``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import rng
from lrcam.config import SimConfig
from lrcam.controllers import controller_id
from lrcam.scenarios.base import EpisodeSpec, ScenarioConfig, finish_spec, random_frozen


@dataclass(frozen=True)
class CrossingConfig(ScenarioConfig):
    """Attributes:
    angle_deg: angle between the two paths [deg] (180 is head-on; 0 is not a crossing).
    angle_jitter_deg: per episode the angle is drawn uniformly in angle_deg +- this [deg]
        (0: always angle_deg; training draws a wide range, see ``TrainConfig``).
    arm: distance from each start (and each goal) to the crossing point [m].
    arm_jitter: each start's distance varies by up to this much, uniformly [m].
    pos_perturbation: the layout is moved by up to this much, uniformly in a disc [m].
    heading_perturbation_deg: headings point along the path, give or take up to this [deg].
    """

    num_agents: int = 2
    angle_deg: float = 90.0
    angle_jitter_deg: float = 0.0
    arm: float = 1.7
    arm_jitter: float = 0.15
    pos_perturbation: float = 0.1
    heading_perturbation_deg: float = 5.0


def validate(cfg: CrossingConfig, sim: SimConfig) -> None:
    cfg.validate_common()
    if cfg.num_agents != 2:
        raise ValueError(f"the crossing scenario has 2 robots, got {cfg.num_agents!r}")
    if not (math.isfinite(cfg.angle_deg) and 0 < cfg.angle_deg <= 180):
        raise ValueError(f"crossing angle must be in (0, 180] deg, got {cfg.angle_deg!r}")
    lo, hi = cfg.angle_deg - cfg.angle_jitter_deg, cfg.angle_deg + cfg.angle_jitter_deg
    if not (math.isfinite(cfg.angle_jitter_deg) and cfg.angle_jitter_deg >= 0 and lo > 0
            and hi <= 180):
        raise ValueError(f"crossing angle jitter must keep the angle in (0, 180] deg, got "
                         f"{cfg.angle_deg!r} +- {cfg.angle_jitter_deg!r}")
    if not (math.isfinite(cfg.arm_jitter) and 0 <= cfg.arm_jitter):
        raise ValueError(f"arm jitter must be >= 0 m, got {cfg.arm_jitter!r}")
    if not (math.isfinite(cfg.arm) and cfg.arm - cfg.arm_jitter > 2 * sim.danger_radius):
        raise ValueError(f"crossing arm must exceed the jitter by 2d = {2 * sim.danger_radius:g} "
                         f"m, got arm {cfg.arm!r}")
    # Closest start-to-start gap: law of cosines with both arms at their shortest.
    a = cfg.arm - cfg.arm_jitter
    gap = a * math.sqrt(2 - 2 * math.cos(math.radians(lo)))
    if gap < 2 * sim.danger_radius:
        raise ValueError(f"crossing angle {lo!r} deg with arm {cfg.arm!r} m puts the "
                         f"starts {gap:.2f} m apart, under 2d = {2 * sim.danger_radius:g} m")
    if not 0 <= cfg.pos_perturbation <= 1.0:
        raise ValueError(f"position perturbation must be in [0, 1] m, got {cfg.pos_perturbation!r}")
    if not 0 <= cfg.heading_perturbation_deg <= 90:
        raise ValueError(f"heading perturbation must be in [0, 90] deg, got "
                         f"{cfg.heading_perturbation_deg!r}")


def sample(key: Array, cfg: CrossingConfig, sim: SimConfig, num_envs: int) -> EpisodeSpec:
    validate(cfg, sim)
    k_rot, k_arm, k_off, k_head, k_frozen, k_ang = jax.random.split(key, 6)
    b = num_envs
    rot = rng.uniform(k_rot, (b, 1), minval=0.0, maxval=2 * jnp.pi)
    jit = math.radians(cfg.angle_jitter_deg)
    angle = math.radians(cfg.angle_deg) + rng.uniform(k_ang, (b,), minval=-jit, maxval=jit)
    direction = rot + jnp.stack([jnp.zeros(b), angle], axis=-1)  # [B, 2] path headings
    unit = jnp.stack([jnp.cos(direction), jnp.sin(direction)], axis=-1)  # [B, 2, 2]
    arm = cfg.arm + rng.uniform(k_arm, (b, 2), minval=-cfg.arm_jitter, maxval=cfg.arm_jitter)
    k_r, k_a = jax.random.split(k_off)
    rho = cfg.pos_perturbation * jnp.sqrt(rng.uniform(k_r, (b, 1)))
    ang = rng.uniform(k_a, (b, 1), minval=0.0, maxval=2 * jnp.pi)
    centre = jnp.concatenate([rho * jnp.cos(ang), rho * jnp.sin(ang)], axis=-1)[:, None, :]
    start_xy = centre - arm[..., None] * unit
    goal = centre + cfg.arm * unit
    half = math.radians(cfg.heading_perturbation_deg)
    heading = direction + rng.uniform(k_head, (b, 2), minval=-half, maxval=half)
    start = jnp.concatenate([start_xy, heading[..., None]], axis=-1)
    seed = int(jax.random.randint(k_frozen, (), 0, 2**31 - 1))
    frozen = random_frozen(np.random.default_rng(seed), b, 2, cfg.num_frozen)
    controller = jnp.full((b, 2), controller_id("goal"), jnp.int32)
    return finish_spec(sim, start, goal, controller, jnp.asarray(frozen), cfg.stop_and_stay)
