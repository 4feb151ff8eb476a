"""The HJ frame of a batch: every robot's relative states x_ij and safety values V_ij, and its
most critical neighbour. Read by the shield and by every HJ baseline. The last axis holds a
robot's neighbour slots (:class:`lrcam.env.Neighbours`): slot j = robot j for teams within the
neighbour capacity, else its nearest; ``Pairs.nb.robot`` names the robot in each slot.

Conventions: V_ij = V(x_ij), x_ij = robot j as robot i sees it (its own true pose, j's noisy
observed pose; see :func:`lrcam.env.observe`). Pairs with robots that are not in the arena
(padding, robots that left after reaching their goal) and the diagonal get V = +inf. Stationary
robots (frozen, collided, arrived) are players of the game here, assumed to move at v_max with
the worst turn: conservative, and the only model the one table offers (the static shield takes
them as obstacles instead, :mod:`lrcam.shield.static`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from lrcam import env
from lrcam import reachability as hj
from lrcam.config import SimConfig
from lrcam.env import EnvState
from lrcam.robots import one_model
from lrcam.scenarios.base import EpisodeSpec
from lrcam.shield.team import TeamTables, load_team_tables, slot_values

INF = jnp.float32(jnp.inf)


def load_hj(sim: SimConfig) -> tuple[hj.ValueTable, float]:
    """The value table of the simulator's profile and danger radius, and the filter margin eps
    for its control period. A team of mixed models is refused (one table is one model's)."""
    one_model(sim, "an HJ safety layer")
    table = hj.load_table(sim.profile, sim.danger_radius)
    return table, hj.filter_eps(table, sim.profile, sim.dt)


def load_tables(sim: SimConfig) -> tuple[hj.ValueTable | TeamTables, float]:
    """What a deployed HJ layer decides on: :func:`load_hj` for a team of one model, the pair
    tables and their largest margin for a team of mixed models
    (:func:`lrcam.shield.team.load_team_tables`)."""
    return load_team_tables(sim) if sim.mixed_models else load_hj(sim)


class Pairs(NamedTuple):
    x: Array  # relative states [B, N, M, 3]
    v: Array  # V [B, N, M], +inf where the slot holds no neighbour
    nb: env.Neighbours  # the slots (which robot each holds: nb.robot)


def pair_states(sim: SimConfig, spec: EpisodeSpec, state: EnvState,
                table: hj.ValueTable | TeamTables) -> Pairs:
    """x and V of every robot's neighbour slots (:func:`lrcam.env.neighbours`), V = +inf where
    a slot holds no neighbour. A team of mixed models (its :class:`TeamTables`): each pair's
    own table, +inf for the pairs that are the other robot's (:mod:`lrcam.shield.team`)."""
    nb = env.neighbours(sim, spec, state)
    return Pairs(nb.x, jnp.where(nb.mask, slot_values(table, nb.x, nb.robot), INF), nb)


def most_critical(x: Array, v: Array) -> tuple[Array, Array, Array]:
    """Per robot: (the slot of the neighbour with the smallest V [B, N], that V [B, N], its
    relative state [B, N, 3])."""
    j = jnp.argmin(v, axis=-1)
    v_min = jnp.take_along_axis(v, j[..., None], axis=-1)[..., 0]
    x_j = jnp.take_along_axis(x, j[..., None, None], axis=-2)[..., 0, :]
    return j, v_min, x_j


def check_threshold(name: str, value: float, eps: float, why: str, zero: str | None = None
                    ) -> float:
    """A threshold on V (a policy's trigger, LR-CAM's gate and horizon) below the filter margin
    ``eps`` (:func:`load_hj`: the most a pair's V can fall in one control step) would let a
    pair reach the tube before the layer acts, or see it only then: refused in one line with
    the range, ``why`` saying what would go wrong. ``zero``: what 0 means, where it is allowed."""
    if value >= eps or (zero is not None and value == 0):
        return value
    allowed = f"0 ({zero}) or at least" if zero else "at least"
    raise ValueError(f"{name} must be {allowed} eps = {eps:g}, the most a pair's safety value "
                     f"can fall in one control step (below it {why}); got {value!r}")
