"""The HJ frame of a team of mixed robot models: one value table per ordered pair of models
(robot i's model, the evader, against robot j's, the pursuer, at their d_ij; the built-in pairs
are shipped, :func:`lrcam.reachability.load_pair_table`), and the rule for a pair that has none.

Responsibility. Where robot j is faster than robot i, the game of i evading j has no finite tube
(:func:`lrcam.reachability.unbounded_reason`): i alone cannot keep the pair apart, whatever it
does. j can: in the game of j evading i, j's optimal turn keeps V_ji above zero against every
motion of the slower i. So such a pair is the faster robot's to keep apart, and both robots
read the pair on the faster one's table: j as the evader, as usual; i as that game's pursuer,
V = V_ji at the reversed state, and where it takes over it drives the command that keeps V_ji
highest one step ahead whatever j does (:func:`lrcam.reachability.
pursuer_command_worst_values`), helping j instead of adding to its burden in a crowd. The
guarantee is j's and holds whatever i drives; it assumes, as the whole layer does, that both
robots run the layer (a faster robot outside it is covered by nobody).

Each robot's model index is static (``SimConfig.team``: robot i is ``team[i % len(team)]``); a
neighbour slot's is gathered by the robot it holds. Every lookup runs on each of the k^2
tables and is selected per pair (k = 2 for a burger and waffle_pi team: three tables, one
``None``), so nothing branches in the traced program.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import reachability as hj
from lrcam import robots
from lrcam.config import RobotProfile, SimConfig
from lrcam.dynamics import reversed_relative_state

INF = jnp.float32(jnp.inf)


@jax.tree_util.register_pytree_node_class
@dataclass(frozen=True)
class TeamTables:
    """The value tables of a team's ordered model pairs: ``tables[a * k + b]`` is model a's
    (the evader's) against model b, None where b is faster (the pair is b's to keep apart).
    ``kinds[i % len(kinds)]`` is robot i's model index into ``models``. A pytree whose leaves
    are the tables' values (the models and kinds are static)."""

    tables: tuple[hj.ValueTable | None, ...]
    models: tuple[RobotProfile, ...]
    kinds: tuple[int, ...]

    def tree_flatten(self) -> tuple[tuple[tuple[hj.ValueTable | None, ...]], tuple]:
        return (self.tables,), (self.models, self.kinds)

    @classmethod
    def tree_unflatten(cls, aux: tuple, children: tuple) -> TeamTables:
        return cls(tuple(children[0]), *aux)

    def kind_of(self, n: int) -> np.ndarray:
        """The model index of robot slots 0 .. n-1, int32 [n]."""
        return np.asarray([self.kinds[i % len(self.kinds)] for i in range(n)], np.int32)



def load_team_tables(sim: SimConfig) -> tuple[TeamTables, float]:
    """The tables of ``sim.team``'s model pairs (loaded, or solved and cached: minutes for a pair
    that is not shipped) and the filter margin: the largest of their one-step margins eps for
    the control period, so that one threshold holds for every pair."""
    models = tuple(dict.fromkeys(sim.team))
    kinds = tuple(models.index(p) for p in sim.team)
    tables: list[hj.ValueTable | None] = []
    margins = []
    for evader in models:
        for pursuer in models:
            if hj.unbounded_reason(hj.Pair(evader, pursuer)) is not None:
                tables.append(None)
                continue
            table = hj.load_table(evader, None, pursuer=pursuer)
            tables.append(table)
            margins.append(hj.filter_eps(table, evader, sim.dt))
    return TeamTables(tuple(tables), models, kinds), max(margins)


Tables = hj.ValueTable | TeamTables


def _kinds(tt: TeamTables, robot: Array) -> tuple[Array, Array]:
    """(robot i's model [1, N, 1...], the model of the robot each entry of ``robot`` [B, N, ...]
    names), broadcastable against ``robot``."""
    kind = jnp.asarray(tt.kind_of(robot.shape[1]))
    mine = kind.reshape((1, -1) + (1,) * (robot.ndim - 2))
    return mine, kind[robot]


def team_values(tt: TeamTables, x: Array, robot: Array, reverse: bool = False) -> Array:
    """V_ij [B, N, M] of relative states ``x`` [B, N, M, 3] whose slots hold the robots
    ``robot`` [B, N, M], each pair on its own table, a pair whose other robot is faster on that
    robot's (at the reversed state, module docstring). ``reverse``: x is robot i as each slot's
    robot j sees it, V_ji."""
    mine, theirs = _kinds(tt, robot)
    if reverse:
        mine, theirs = theirs, mine
    k = len(tt.models)
    v = jnp.full(robot.shape, INF)
    for a in range(k):
        for b in range(k):
            table = tt.tables[a * k + b]
            here = (mine == a) & (theirs == b)
            if table is not None:
                v = jnp.where(here, hj.values(table, x), v)
            else:  # b is faster: the pair on b's table, b the evader
                v = jnp.where(here, hj.values(tt.tables[b * k + a], reversed_relative_state(x)),
                              v)
    return v


def slot_values(table: Tables, x: Array, robot: Array, reverse: bool = False) -> Array:
    """V of each neighbour slot: the one table's (a team of one model), or each pair's
    (:func:`team_values`)."""
    if isinstance(table, TeamTables):
        return team_values(table, x, robot, reverse)
    return hj.values(table, x)


def slot_robot(robot: Array, j: Array) -> Array:
    """The robot [B, N] that each robot's slot ``j`` [B, N] holds, of the slots ``robot``
    [B, N, M] (:attr:`lrcam.env.Neighbours.robot`)."""
    return jnp.take_along_axis(robot, j[..., None], axis=-1)[..., 0]


def critical_kinds(table: Tables, robot: Array, j: Array) -> tuple[Array, Array]:
    """(robot i's model, its slot ``j``'s robot's model), int32 [B, N] each, of the slots
    ``robot`` [B, N, M]; zeros for a team of one model."""
    return pair_kinds(table, slot_robot(robot, j))


def pair_kinds(table: Tables, robot_j: Array) -> tuple[Array, Array]:
    """(robot i's model, robot ``robot_j[b, i]``'s model), int32 [B, N] each; zeros for a
    team of one model."""
    if not isinstance(table, TeamTables):
        zero = jnp.zeros(robot_j.shape, jnp.int32)
        return zero, zero
    kind = jnp.asarray(table.kind_of(robot_j.shape[1]))
    return jnp.broadcast_to(kind[None, :], robot_j.shape), kind[robot_j]


def worst_values(sim: SimConfig, table: Tables, x_j: Array, kind_i: Array, kind_j: Array,
                 commands: tuple[tuple[float, float], ...]) -> Array:
    """[..., K]: each candidate's one-step worst-case V against the robot at ``x_j`` [..., 3]
    (:func:`lrcam.reachability.command_worst_values`), on the pair's table (models ``kind_i``,
    ``kind_j`` [...]); where the other robot is faster, on its table from the pursuer's side
    (:func:`lrcam.reachability.pursuer_command_worst_values`)."""
    if not isinstance(table, TeamTables):
        return hj.command_worst_values(table, x_j, sim.profile, sim.dt, commands)
    k = len(table.models)
    worst = jnp.full(x_j.shape[:-1] + (len(commands),), INF)
    for a in range(k):
        for b in range(k):
            here = ((kind_i == a) & (kind_j == b))[..., None]
            own = table.tables[a * k + b]
            if own is not None:
                w = hj.command_worst_values(own, x_j, table.models[a], sim.dt, commands)
            else:
                w = hj.pursuer_command_worst_values(table.tables[b * k + a],
                                                    reversed_relative_state(x_j),
                                                    table.models[a], sim.dt, commands)
            worst = jnp.where(here, w, worst)
    return worst


def robot_scale(sim: SimConfig, n: int) -> Array:
    """(v_max, w_max) of each of ``n`` robots, float32 [N, 2]; one model: its [2]."""
    lim = robots.limits(sim, n)
    if not sim.mixed_models:
        return jnp.asarray([lim.v_max, lim.w_max], jnp.float32)
    return jnp.stack([jnp.asarray(lim.v_max), jnp.asarray(lim.w_max)], axis=-1)


def team_avoid_command(sim: SimConfig, tt: TeamTables, x_j: Array, robot_j: Array) -> Array:
    """(v_max_i, w) [B, N, 2]: robot i's avoidance turn against the robot ``robot_j`` [B, N] at
    relative state ``x_j`` [B, N, 3]: the turn level with the best one-step worst case on their
    pair's table (:func:`worst_values`; ties: the earlier level, as
    :func:`lrcam.reachability.avoid_turn`), at robot i's own v_max and w_max."""
    n = robot_j.shape[1]
    kind = jnp.asarray(tt.kind_of(n))
    commands = tuple((1.0, w) for w in hj.TURN_LEVELS)
    worst = worst_values(sim, tt, x_j, jnp.broadcast_to(kind[None, :], robot_j.shape),
                         kind[robot_j], commands)
    level = jnp.asarray(hj.TURN_LEVELS, jnp.float32)[jnp.argmax(worst, axis=-1)]
    scale = robot_scale(sim, n)
    return jnp.stack([jnp.broadcast_to(scale[:, 0], level.shape), level * scale[:, 1]], axis=-1)
