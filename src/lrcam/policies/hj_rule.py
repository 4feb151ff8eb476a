"""``hj-rule``: a right-of-way convention on top of the HJ values (not in the paper).

When min_j V_ij <= tau a robot turns clockwise at full rate (action 2, [v_max, -w_max]: to its
right under REP-103, as ships turn to starboard); otherwise it follows its default controller.
In a scene with obstacles no command of it goes into one (:func:`hj_common.clear_of_obstacles`).
Because everyone turns the same way, two robots in conflict rotate around each other instead of
mirroring each other into a deadlock. It is the simple answer a reviewer will ask LR-CAM to beat.

tau trades safety for restrictiveness; the default comes from the sweep reported in
docs/baselines.md (``lrcam evaluate --policy hj-rule --tau ...``;
:class:`lrcam.policy_options.HJRuleOptions`).
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
from jax import Array

from lrcam.config import SimConfig
from lrcam.env import TRAVELLING
from lrcam.policies import Policy
from lrcam.policies.hj_common import HJParams, clear_of_obstacles
from lrcam.policy_options import HJRuleOptions
from lrcam.protocol import PolicyInput
from lrcam.shield.frame import check_threshold, load_tables, most_critical, pair_states
from lrcam.shield.team import robot_scale, slot_robot


def act(params: HJParams, inp: PolicyInput, memory: Any, key: Array
        ) -> tuple[Array, Array, Any]:
    x, v, nb = pair_states(inp.sim, inp.spec, inp.state, params.table)
    j, v_min, x_j = most_critical(x, v)
    overriding = (v_min <= params.eps) & (inp.state.status == TRAVELLING)
    default = inp.default
    # A full right turn at each robot's own limits (a team of mixed models: robot by robot).
    right = robot_scale(inp.sim, default.shape[1]) * jnp.asarray([1.0, -1.0], default.dtype)
    command = jnp.where(overriding[..., None], jnp.broadcast_to(right, default.shape), default)
    return (*clear_of_obstacles(inp.sim, inp.spec, inp.state, params.table, x_j,
                                slot_robot(nb.robot, j), command, overriding), memory)


def make(sim: SimConfig, opts: HJRuleOptions) -> Policy:
    """``opts.tau``: the value at or below which the robot turns (:class:`HJRuleOptions`)."""
    table, eps = load_tables(sim)
    tau = check_threshold("tau", opts.tau, eps, "a pair can enter the tube before the rule "
                          "turns")
    return Policy("hj-rule", act, HJParams(table, tau))
