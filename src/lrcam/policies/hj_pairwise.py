"""``hj-pairwise``: each robot watches min_j V_ij; at or below eps it avoids its most critical
neighbour with the one-step-optimal HJ turn, otherwise it follows its default controller; in
a scene with obstacles no command of it goes into one (:func:`hj_common.clear_of_obstacles`).

This is the "extension of pairwise collision avoidance to multi-vehicle collision avoidance" that
Chen et al. (2016) compare their MIP logic with. It guarantees safety for two robots only: a
robot avoiding one neighbour may turn into another. A team of mixed robot models runs on its
pair tables, each pair kept apart by the robot that can (:mod:`lrcam.shield.team`).
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
from jax import Array

from lrcam.config import SimConfig
from lrcam.env import TRAVELLING
from lrcam.policies import Policy
from lrcam.policies.hj_common import HJParams, avoid_command, clear_of_obstacles, filter_margin
from lrcam.policy_options import HJOptions
from lrcam.protocol import PolicyInput
from lrcam.shield.frame import most_critical, pair_states
from lrcam.shield.team import TeamTables, slot_robot, team_avoid_command


def act(params: HJParams, inp: PolicyInput, memory: Any, key: Array
        ) -> tuple[Array, Array, Any]:
    x, v, nb = pair_states(inp.sim, inp.spec, inp.state, params.table)
    j, v_min, x_j = most_critical(x, v)
    overriding = (v_min <= params.eps) & (inp.state.status == TRAVELLING)
    robot_j = slot_robot(nb.robot, j)
    if isinstance(params.table, TeamTables):  # a team of mixed models: each pair its table
        safe = team_avoid_command(inp.sim, params.table, x_j, robot_j)
    else:
        safe = avoid_command(inp.sim, params.table, x_j)
    command = jnp.where(overriding[..., None], safe, inp.default)
    return (*clear_of_obstacles(inp.sim, inp.spec, inp.state, params.table, x_j, robot_j,
                                command, overriding), memory)


def make(sim: SimConfig, opts: HJOptions) -> Policy:
    """``opts.eps``: default, the table's one-step margin for sim.dt."""
    return Policy("hj-pairwise", act, HJParams(*filter_margin(sim, opts)))
