"""The shield against neighbours taken as air3d players: wherever min_j V_ij <= eps it drives
the candidate command with the best one-step worst-case V against the most critical neighbour."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from lrcam.config import SimConfig
from lrcam.env import EnvState
from lrcam.scenarios.base import EpisodeSpec
from lrcam.shield.frame import most_critical, pair_states
from lrcam.shield.scene import keep_clear
from lrcam.shield.team import Tables, critical_kinds, robot_scale, worst_values
from lrcam.shield.unseen import critical_margin, lowered

# A rule's commands, as fractions (of v_max, of w_max), in tie-break order.
Commands = tuple[tuple[float, float], ...]


def shield_air3d(sim: SimConfig, spec: EpisodeSpec, state: EnvState, table: Tables,
                 eps: Array | float, command: Array, active: Array, commands: Commands,
                 unseen: Array | None = None) -> tuple[Array, Array]:
    """``(command [B, N, 2], guard [B, N])``: wherever ``active`` and min_j V_ij <= eps, the
    candidate of ``commands`` with the best one-step worst-case V against the most critical
    neighbour (:func:`lrcam.reachability.command_worst_values`; ties: the earlier), else
    ``command`` unchanged; then, in a scene with obstacles, kept clear of them
    (:func:`lrcam.shield.scene.keep_clear`). A team of mixed models: each pair on its table,
    each robot at its own limits (:mod:`lrcam.shield.team`). ``unseen`` [B, N]: each robot's
    pairs taken that much lower (:mod:`lrcam.shield.unseen`)."""
    x, v, nb = pair_states(sim, spec, state, table)
    v, lower = lowered(v, nb, unseen)
    j, v_min, x_j = most_critical(x, v)
    guard = (v_min <= eps) & active
    kind_i, kind_j = critical_kinds(table, nb.robot, j)
    worst = worst_values(sim, table, x_j, kind_i, kind_j, commands)  # [B, N, K]
    worst = worst - critical_margin(lower, j)
    c = jnp.asarray(commands, jnp.float32)[jnp.argmax(worst, axis=-1)]
    safe = c * robot_scale(sim, v.shape[1])
    command = jnp.where(guard[..., None], safe, command)
    # The scene's obstacles: a choice that is not clear of them is replaced by the clear
    # candidate with the best worst case against the robot (lrcam.shield.scene).
    return keep_clear(sim, spec, state.pose, command, guard, active, worst, commands)
