"""Per-step rewards for learning an avoidance policy, as small pure batched functions.

Each reward takes the state before and after one :func:`lrcam.env.step`, the discrete actions
taken [B, N] and the step's :class:`~lrcam.env.StepInfo`, and returns rewards [B, N] (float32).
Only robots that were travelling when the step began (the ones that acted) get a reward; every
other slot (finished, frozen, absent) gets 0. All distances are on true poses, not the noisy ones
the robots observe.

``distance_reward`` is the paper's naive distance-based reward of its reward-design ablation
(the HJ-based reward, with the safety value R_ij in place of the distance, sits beside it later).
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from lrcam.config import SimConfig
from lrcam.env import TRAVELLING, EnvState, StepInfo, neighbours
from lrcam.scenarios.base import EpisodeSpec

# Reward terms of the paper's reward (its eq. for the HJ-based reward and the ablation's).
DEVIATION_PENALTY = -5.0  # not following the default controller while nothing is near
COLLISION_REWARD = -300.0
GOAL_REWARD = 300.0
DEFAULT_DANGER_GAIN = 10.0  # k
# "Nothing is near": every other robot at least this far away [m] (the paper's L2_ij >= 1).
SAFE_DISTANCE_M = 1.0


def min_distance_to_others(sim: SimConfig, spec: EpisodeSpec, state: EnvState) -> Array:
    """min_j L2_ij over the other robots in the arena [B, N]; +inf when there is none."""
    return neighbours(sim, spec, state, observed=False).nearest()


def distance_reward(
    sim: SimConfig,
    spec: EpisodeSpec,
    prev_state: EnvState,
    state: EnvState,
    action: Array,
    info: StepInfo,
    k: float | Array = DEFAULT_DANGER_GAIN,
) -> Array:
    """The paper's naive distance reward (its ablation eq.), exactly as the paper writes it.

    For robot i, with L2_ij its centre distance to robot j and d the danger radius:

    - ``-300`` if it collided on this step;
    - else ``+300`` if it reached its goal on this step (so without a collision);
    - else ``k * min_j (L2_ij - d)`` if some ``L2_ij <= d`` after the step;
    - else ``-5`` if every ``L2_ij >= 1 m`` when it chose its action and ``action != 0``;
    - else 0.

    The cases are exclusive, in this order (the paper lists them as cases without saying which
    wins; the terminal ones come first so that a collision is worth exactly -300). The j range
    over the other robots in the arena (travelling, frozen, finished ones that stay); with none
    the "every L2_ij >= 1 m" test holds.

    Note, kept on purpose: as the paper writes it, the danger term fires only when
    ``L2_ij <= d``. The simulator calls ``L2_ij < d`` a collision (then -300 wins), so the term
    can only fire at exactly ``L2_ij = d``, where it is ``k * 0 = 0``: in effect this reward is
    {-5, 0, -300, +300}. The HJ-based reward's version of the term (``k * min_j R_ij`` when some
    ``R_ij <= 0``) fires before a collision, since ``R_ij <= 0`` means a collision can no longer
    be avoided; that is the intent the paper states, and the HJ reward carries it.

    Shapes: action [B, N] int; returns [B, N] float32, 0 for robots that were not travelling.
    """
    acted = prev_state.status == TRAVELLING
    calm = min_distance_to_others(sim, spec, prev_state) >= SAFE_DISTANCE_M
    gap = min_distance_to_others(sim, spec, state) - sim.danger_radius
    reward = jnp.where(calm & (action != 0), DEVIATION_PENALTY, 0.0)
    danger = gap <= 0.0
    reward = jnp.where(danger, k * jnp.where(danger, gap, 0.0), reward)
    reward = jnp.where(info.reached, GOAL_REWARD, reward)
    reward = jnp.where(info.collided, COLLISION_REWARD, reward)
    return jnp.where(acted, reward, 0.0).astype(jnp.float32)
