"""The HJ frame of a team of mixed robot models: one value table per ordered pair of models
(robot i's model, the evader, against robot j's, the pursuer, at their d_ij; the built-in pairs
are shipped, :func:`lrcam.reachability.load_pair_table`), and the rule for a pair that has none.

Responsibility. Where robot j is faster than robot i, the game of i evading j has no finite tube
(:func:`lrcam.reachability.unbounded_reason`): i alone cannot keep the pair apart, whatever it
does. j can: in the game of j evading i, j's optimal turn keeps V_ji above zero against every
motion of the slower i. So such a pair is the faster robot's to keep apart: for the slower
robot it has V_ij = +inf (it never takes over for that pair, and whatever it drives is one of
the motions j's guarantee covers); the faster robot reads V_ji on its own pair table. That
assumes, as the whole layer does, that both robots run it: a faster robot outside the layer is
covered by nobody.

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

    def pairs(self) -> list[tuple[int, int, hj.ValueTable]]:
        """(evader model, pursuer model, table) of every pair that has a table."""
        k = len(self.models)
        return [(a, b, t) for a in range(k) for b in range(k)
                if (t := self.tables[a * k + b]) is not None]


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


def _kinds(tt: TeamTables, robot: Array) -> tuple[Array, Array]:
    """(robot i's model [1, N, 1...], the model of the robot each entry of ``robot`` [B, N, ...]
    names), broadcastable against ``robot``."""
    kind = jnp.asarray(tt.kind_of(robot.shape[1]))
    mine = kind.reshape((1, -1) + (1,) * (robot.ndim - 2))
    return mine, kind[robot]


def team_values(tt: TeamTables, x: Array, robot: Array) -> Array:
    """V_ij [B, N, M] of relative states ``x`` [B, N, M, 3] whose slots hold the robots
    ``robot`` [B, N, M]: each pair's own table, +inf where the pair is the other robot's."""
    mine, theirs = _kinds(tt, robot)
    v = jnp.full(robot.shape, INF)
    for a, b, table in tt.pairs():
        v = jnp.where((mine == a) & (theirs == b), hj.values(table, x), v)
    return v


def team_avoid_command(sim: SimConfig, tt: TeamTables, x_j: Array, robot_j: Array) -> Array:
    """(v_max_i, w) [B, N, 2]: robot i's avoidance turn against the robot ``robot_j`` [B, N] at
    relative state ``x_j`` [B, N, 3], on their pair's table (:func:`lrcam.reachability.
    avoid_turn`); straight at v_max_i where the pair has no table (never asked: its V is
    +inf)."""
    mine, theirs = _kinds(tt, robot_j)
    w = jnp.zeros(robot_j.shape, jnp.float32)
    for a, b, table in tt.pairs():
        turn = hj.avoid_turn(table, x_j, tt.models[a], sim.dt)
        w = jnp.where((mine == a) & (theirs == b), turn, w)
    v = jnp.broadcast_to(jnp.asarray(robots.limits(sim, robot_j.shape[1]).v_max), w.shape)
    return jnp.stack([v, w], axis=-1)
