"""The rewards LR-CAM trains on, computed from the frames the robots observe (paper eq.).

Per robot and step, exclusive cases in this order (terminal ones first, so a collision is worth
exactly -300):

- ``-300`` if it collided on this step; else ``+300`` if it reached its goal;
- else ``k * min_j R_ij`` if some ``R_ij <= 0`` *after* the step (inside the tube: a collision
  can no longer be ruled out; taken on the next state so the action that caused it pays);
- else ``-5`` if every ``R_ij >= 1`` when it chose and it did not follow its default controller;
- else 0.

The ``distance`` variant (the paper's ablation) replaces R_ij by L2_ij - d and "R_ij >= 1" by
"L2_ij >= 1 m". Everything is multiplied by ``scale``.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
from jax import Array

from lrcam.config import SimConfig
from lrcam.env import FOLLOW, StepInfo
from lrcam.learned.observation import Frame

COLLISION_REWARD = -300.0
GOAL_REWARD = 300.0
DEVIATION_PENALTY = -5.0
SAFE_LEVEL = 1.0


@dataclass(frozen=True)
class RewardConfig:
    kind: str = "hj"  # "hj" or "distance"
    danger_weight: float = 10.0
    scale: float = 0.01


def lrcam_reward(
    cfg: RewardConfig, sim: SimConfig, before: Frame, after: Frame, action: Array, info: StepInfo
) -> Array:
    """Rewards [B, N] (unmasked: the caller zeroes robots that were not travelling)."""
    if cfg.kind == "hj":
        level_before, level_after = before.min_value, after.min_value
    else:
        level_before = before.min_distance - sim.danger_radius
        level_after = after.min_distance - sim.danger_radius
        # "every L2_ij >= 1 m" is a distance, not a distance minus d:
        level_before = level_before + sim.danger_radius
    safe_now = level_before >= SAFE_LEVEL
    r = jnp.where(safe_now & (action != FOLLOW), DEVIATION_PENALTY, 0.0)
    danger = jnp.isfinite(level_after) & (level_after <= 0)
    r = jnp.where(danger, cfg.danger_weight * level_after, r)
    r = jnp.where(info.reached, GOAL_REWARD, r)
    r = jnp.where(info.collided, COLLISION_REWARD, r)
    return (r * cfg.scale).astype(jnp.float32)
