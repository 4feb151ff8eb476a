"""What the HJ baselines share beyond the HJ frame (:mod:`lrcam.shield.frame`): their run-time
parameters, the one-step avoidance command against the most critical neighbour, and their last
stage against the scene's obstacles."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from lrcam import reachability as hj
from lrcam.config import SimConfig
from lrcam.env import TRAVELLING, EnvState
from lrcam.policy_options import HJOptions
from lrcam.scenarios.base import EpisodeSpec
from lrcam.shield.frame import check_threshold, load_tables
from lrcam.shield.scene import has_obstacles, keep_clear
from lrcam.shield.team import TeamTables, pair_kinds, worst_values

# What an HJ baseline may drive to keep clear of the scene's obstacles: its avoidance turns.
AVOID_COMMANDS = tuple((1.0, w) for w in hj.TURN_LEVELS)


def filter_margin(sim: SimConfig, opts: HJOptions) -> tuple[hj.ValueTable | TeamTables, float]:
    """(table, eps) of hj-pairwise and hj-mip: ``opts.eps``, default the table's one-step
    margin for the control period, and never below it. A team of mixed models: its pair
    tables and their largest margin (:func:`lrcam.shield.frame.load_tables`)."""
    table, eps0 = load_tables(sim)
    if opts.eps is None:
        return table, eps0
    return table, check_threshold("eps", opts.eps, eps0, "a pair can enter the tube before "
                                  "the filter acts")


class HJParams(NamedTuple):
    """What an HJ baseline needs at run time, as a pytree (the threshold is traced too, so a
    sweep over it compiles once)."""

    table: hj.ValueTable | TeamTables
    eps: float


def avoid_command(sim: SimConfig, table: hj.ValueTable, x_j: Array) -> Array:
    """(v_max, w) [..., 2] that avoids the robot at relative state x_j: the turn whose one-step
    worst-case V is largest (:func:`lrcam.reachability.avoid_turn`)."""
    p = sim.profile
    w = hj.avoid_turn(table, x_j, p, sim.dt)
    return jnp.stack([jnp.full_like(w, p.v_max), w], axis=-1)


def clear_of_obstacles(sim: SimConfig, spec: EpisodeSpec, state: EnvState,
                       table: hj.ValueTable | TeamTables, x_j: Array, robot_j: Array,
                       command: Array, overriding: Array) -> tuple[Array, Array]:
    """``(command, overriding)`` kept clear of the scene's obstacles: where a travelling
    robot's command is not, the clear avoidance turn with the best one-step worst case against
    the robot ``robot_j`` [B, N] at x_j [B, N, 3] (on their pair's table in a team of mixed
    models; :func:`lrcam.shield.scene.keep_clear`); open floor: as given."""
    if not has_obstacles(spec):
        return command, overriding
    kind_i, kind_j = pair_kinds(table, robot_j)
    score = worst_values(sim, table, x_j, kind_i, kind_j, AVOID_COMMANDS)
    return keep_clear(sim, spec, state.pose, command, overriding,
                      state.status == TRAVELLING, score, AVOID_COMMANDS)
