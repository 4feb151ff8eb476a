"""The paper's reward, written once (table and choices: docs/lrcam.md, "Reward").

Per robot and step, exclusive cases in this order (terminal ones first, so a collision is worth
exactly -300):

- ``-300`` if it collided on this step; else ``+300`` if it reached its goal;
- else ``k * min_j R_ij`` if some ``R_ij <= 0`` *after* the step (inside the tube: a collision
  can no longer be ruled out; taken on the next state so the action that caused it pays);
- else ``-5`` if every ``R_ij >= 1`` when it chose and it did not follow its default controller;
- else 0.

The ``distance`` variant (the paper's ablation) replaces R_ij by L2_ij - d and "R_ij >= 1" by
"L2_ij >= 1 m". :func:`paper_reward` holds the cases on per-robot levels; two entry points
feed it: :func:`lrcam_reward` from the frames the robots observe (training; either kind,
scaled) and :func:`distance_reward` from true poses (the PettingZoo adapter; distance kind).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import jax.numpy as jnp
from jax import Array

from lrcam import env
from lrcam.config import SimConfig
from lrcam.env import FOLLOW, TRAVELLING, EnvState, StepInfo
from lrcam.scenarios.base import EpisodeSpec

COLLISION_REWARD = -300.0
GOAL_REWARD = 300.0
DEVIATION_PENALTY = -5.0  # not following the default controller while nothing is near
DEFAULT_DANGER_GAIN = 10.0  # k
# "Nothing is near": every level at least this (R_ij >= 1, or L2_ij >= 1 m).
SAFE_LEVEL = 1.0
REWARD_KINDS = ("hj", "distance")


@dataclass(frozen=True)
class RewardConfig:
    kind: str = "hj"  # one of REWARD_KINDS
    danger_weight: float = DEFAULT_DANGER_GAIN
    scale: float = 0.01
    # Beyond the paper: added to every step that does not follow the default, whatever is near
    # (0 = the paper's reward). Without it, circling next to a neighbour until the time limit
    # costs nothing (docs/results/lrcam-history.md, "Training behind the shield").
    override_cost: float = 0.0


def paper_reward(
    calm_level: Array, danger_level: Array, deviated: Array, info: StepInfo, k: float | Array
) -> Array:
    """The paper's cases [B, N] from each robot's smallest level over its neighbours when it
    chose (``calm_level``, against SAFE_LEVEL) and after the step (``danger_level``, against 0;
    +inf when it has no neighbour), and whether it did not follow its default (``deviated``)."""
    r = jnp.where((calm_level >= SAFE_LEVEL) & deviated, DEVIATION_PENALTY, 0.0)
    danger = jnp.isfinite(danger_level) & (danger_level <= 0)
    r = jnp.where(danger, k * jnp.where(danger, danger_level, 0.0), r)
    r = jnp.where(info.reached, GOAL_REWARD, r)
    return jnp.where(info.collided, COLLISION_REWARD, r)


class Levels(Protocol):
    """What :func:`lrcam_reward` reads of an observed frame (:class:`lrcam.learned.observation.
    Frame` has it): per robot, the smallest V_ij and centre distance over its neighbours."""

    @property
    def min_value(self) -> Array: ...

    @property
    def min_distance(self) -> Array: ...


def lrcam_reward(
    cfg: RewardConfig, sim: SimConfig, before: Levels, after: Levels, action: Array,
    info: StepInfo
) -> Array:
    """Rewards [B, N] from the frames observed before and after the step, times ``cfg.scale``
    (unmasked: the caller zeroes robots that were not travelling)."""
    if cfg.kind == "hj":
        calm, danger = before.min_value, after.min_value
    else:
        # "every L2_ij >= 1 m" is a distance, not a distance minus d (kept as (L2 - d) + d, the
        # arithmetic training has always used).
        calm = (before.min_distance - sim.danger_radius) + sim.danger_radius
        danger = after.min_distance - sim.danger_radius
    r = paper_reward(calm, danger, action != FOLLOW, info, cfg.danger_weight)
    if cfg.override_cost:
        r = r + jnp.where((action != FOLLOW) & ~info.collided & ~info.reached,
                          cfg.override_cost, 0.0)
    return (r * cfg.scale).astype(jnp.float32)


def distance_reward(
    sim: SimConfig,
    spec: EpisodeSpec,
    prev_state: EnvState,
    state: EnvState,
    action: Array,
    info: StepInfo,
    k: float | Array = DEFAULT_DANGER_GAIN,
) -> Array:
    """The paper's naive distance reward on true poses, unscaled, exactly as the paper writes it.

    The j range over the other robots in the arena (:func:`lrcam.env.neighbours`); with none the
    "every L2_ij >= 1 m" test holds. As the paper writes it, the danger term fires only when
    ``L2_ij <= d``, while the simulator calls ``L2_ij < d`` a collision (then -300 wins): it can
    only fire at exactly ``L2_ij = d``, where it is 0, so in effect this reward is {-5, 0, -300,
    +300} (kept on purpose; the HJ kind's ``R_ij <= 0`` fires before a collision).

    Shapes: action [B, N] int; returns [B, N] float32, 0 for robots that were not travelling.
    """
    calm = env.neighbours(sim, spec, prev_state, observed=False).nearest()
    danger = env.neighbours(sim, spec, state, observed=False).nearest() - sim.danger_radius
    r = paper_reward(calm, danger, action != FOLLOW, info, k)
    return jnp.where(prev_state.status == TRAVELLING, r, 0.0).astype(jnp.float32)
