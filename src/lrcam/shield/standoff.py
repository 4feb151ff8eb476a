"""The standoff tie-break: the one home of who yields when two robots hold each other up.

Two robots that meet symmetrically (a corridor swap, a door, a 90-degree crossing with both
equally far from the crossing point) can each keep the other in its safety layer's hands for
ever: both turn, both stop, both drift side by side. Nothing in a pairwise game breaks the
symmetry, so a rule of priority does, as people do at a door:

- A robot is *stuck* once a moving neighbour has been within its gate (V_ij below it) three
  quarters of the time over the last ``standoff_s`` or so, and its layer has overridden its
  default at least a quarter of that time: leaky averages with time constant
  ``standoff_s / ln 4``, so a neighbour within the gate without a break makes it stuck after
  ``standoff_s`` (a passing encounter takes a few seconds; a standoff goes on, with a network
  that turns and follows by turns).
- Two stuck robots, each the other's only moving neighbour within the gate (a standoff of two,
  not a crowd), both running the layer: the one without priority *yields* (priority: the lower
  robot number, one fixed order, so no cycle of yields). Where the scene has obstacles it
  yields only where the other can pass it on the planner's terms (:func:`room_to_pass`): a
  lane beside it, the static bound b from it and the planner's clearance d from every
  obstacle (b + d = 0.64 m for burger). A robot holding in the middle of a corridor or a door
  would close it (measured: yields anywhere turned two-way corridor traffic into gridlock);
  one holding against a wall leaves the lane on its far side (docs/lrcam.md, "Standoffs").
  Where only the robot with priority leaves such a lane (the other is in a corner, or
  between a wall and a pillar), that one yields instead: two robots in a corner by a wall
  otherwise held each other there for ever.
- A yielding robot *holds*: it stops and stays where it is. Every other robot's shield takes it
  as a stationary obstacle (:mod:`lrcam.shield.static`: no step ends within d + margin of it),
  and it does not open their gates, so the robot with priority follows its default round it,
  where the game against a moving robot would have kept it away.
- It moves again, under the air3d test as before, once V_ij and V_ji exceed eps against every
  moving neighbour (the shield's invariant holds again) and either it has held ``hold_s`` and
  the robot it yielded to is past the gate, or it has held ``standoff_s`` (the other could not
  pass). Held that long with a mover within eps (blocked by it, or waiting at a goal beside
  it), it hands the hold to that mover, and moves off the step after.

The guarantee does not change: a holding robot does not move, the others keep d + margin from
it as from a parked robot, and it rejoins the game only where both values of every pair with a
moving robot are above the one-step margin eps, so the shield's invariant holds from there. The
tie-break needs the shield with stationary robots as obstacles (``static_obstacles``).
Measurements: docs/lrcam.md, "Standoffs".
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from lrcam import env, obstacles
from lrcam.config import SimConfig
from lrcam.dynamics import reversed_relative_state
from lrcam.env import TRAVELLING, EnvState
from lrcam.scenarios.base import EpisodeSpec
from lrcam.shield.frame import INF
from lrcam.shield.static import static_bound
from lrcam.shield.team import Tables, slot_values

DEFAULT_HOLD_S = 1.0  # a yielding robot holds at least this long [s]
CLOSE = 0.75  # stuck: a moving neighbour within the gate this share of the time ...
BUSY = 0.25  # ... and overridden this share


class StandoffParams(NamedTuple):
    """The tie-break's settings as traced values: the control steps of ``standoff_s`` (a very
    large number: off) and of ``hold_s``, and the gate (the values a yield looks at)."""

    leak: Array  # float32: the leaky average's weight of one step, dt / time constant
    stuck_steps: Array  # int32: the steps of standoff_s (the longest hold where V <= gate)
    hold_steps: Array  # int32
    gate: Array  # float32
    eps: Array  # float32: the one-step margin
    bound: float  # the distance the static shield keeps from a holding robot [m]
    clear: float  # the planner's clearance from obstacles, d [m]


def standoff_params(sim: SimConfig, standoff_s: float, hold_s: float, gate: float,
                    eps: float) -> StandoffParams:
    """``standoff_s`` inf: never stuck (the tie-break off)."""
    never = 2**30
    stuck = never if not math.isfinite(standoff_s) else max(1, round(standoff_s / sim.dt))
    leak = 0.0 if not math.isfinite(standoff_s) else min(1.0, sim.dt * math.log(4) / standoff_s)
    return StandoffParams(jnp.float32(leak), jnp.int32(stuck),
                          jnp.int32(max(1, round(hold_s / sim.dt))),
                          jnp.float32(gate), jnp.float32(eps),
                          static_bound(sim), sim.danger_radius)


class StandoffMemory(NamedTuple):
    """Per robot [B, N]: the leaky averages of its overrides and of a moving neighbour within
    its gate, and steps held (0: moving)."""

    busy: Array  # float32 in [0, 1]
    close: Array  # float32 in [0, 1]
    held: Array  # int32
    partner: Array  # int32: the robot a holding robot yielded to (-1: none)


def init_standoff(shape: tuple[int, int]) -> StandoffMemory:
    zero = jnp.zeros(shape, jnp.float32)
    return StandoffMemory(zero, zero, jnp.zeros(shape, jnp.int32),
                          jnp.full(shape, -1, jnp.int32))


def holds(p: StandoffParams, memory: StandoffMemory, spec: EpisodeSpec, state: EnvState,
          table: Tables, v: Array, nb: env.Neighbours, runs: Array
          ) -> tuple[Array, Array]:
    """(holding [B, N], partner [B, N]): the robots that hold this step (module docstring) and
    whom each yielded to, from last step's memory, the values V [B, N, M] (+inf where a slot
    holds no neighbour), the slots and which robots run the layer ``runs`` [B, N]. A robot is
    released where both values of each pair, V_ij and V_ji, clear the bar (the air3d game is
    not symmetric)."""
    travelling = state.status == TRAVELLING
    held = memory.held > 0
    moving = nb.gather(travelling & ~held) & nb.mask  # [B, N, M]: neighbours in the game
    v_move = jnp.where(moving, v, INF)
    # Release: every moving neighbour above eps (the shield's invariant holds again), and held
    # long enough with the robot it yielded to past the gate, or held as long as a standoff
    # takes (it could not pass).
    def both_ways() -> Array:  # min(V_ij, V_ji), every neighbour; only a held robot needs it
        back = slot_values(table, reversed_relative_state(nb.x), nb.robot, reverse=True)
        return jnp.minimum(v, jnp.where(nb.mask, back, INF))

    pair = jax.lax.cond(jnp.any(held), both_ways, lambda: v)
    both = jnp.where(moving, pair, INF)
    safe = jnp.min(both, axis=-1) > p.eps
    past = jnp.min(jnp.where(nb.robot == memory.partner[..., None], both, INF), axis=-1) > p.gate
    release = safe & (((memory.held >= p.hold_steps) & past) | (memory.held >= p.stuck_steps))
    keep = held & ~release & travelling
    # Yield: a standoff of two: both stuck, each the only moving neighbour of the other below
    # the gate, both running the layer; the one without priority yields.
    j = jnp.argmin(v_move, axis=-1)

    def of_j(per_slot: Array) -> Array:  # [B, N, M] -> [B, N]: at each robot's slot j
        return jnp.take_along_axis(per_slot, j[..., None], axis=-1)[..., 0]

    me = jnp.arange(spec.num_agents)[None, :]
    stuck = (memory.close >= CLOSE) & (memory.busy >= BUSY)
    alone = jnp.sum(v_move < p.gate, axis=-1) == 1  # then j is that one neighbour
    pair_up = (stuck & of_j(nb.gather(stuck)) & travelling & runs & of_j(nb.gather(runs))
               & ~held & alone & of_j(nb.gather(alone)))
    first = of_j(nb.robot) < me  # the other has priority
    if spec.obstacles.num_features:  # where the other can pass it (no obstacles: anywhere):
        # the one without priority, or the other where only the other leaves a lane
        def yielders(y: Array) -> Array:
            room = room_to_pass(p, spec.obstacles, state.pose[..., :2])
            return y & room & (first | ~of_j(nb.gather(room)))

        yields = jax.lax.cond(jnp.any(pair_up), yielders, lambda y: y, pair_up)  # no pair
    else:
        yields = pair_up & first
    # A robot held as long as a standoff takes that a mover within eps keeps from moving again
    # (the mover is blocked by it, or waits at a goal beside it) hands the hold over: the
    # mover holds, so the held robot, no longer against a player, moves off next step.
    overdue = nb.gather(held & (memory.held >= p.stuck_steps) & ~safe) & nb.mask
    k = jnp.argmin(jnp.where(overdue, pair, INF), axis=-1)
    takes = (jnp.any(overdue & (pair <= p.eps), axis=-1) & travelling & runs & ~held)
    robot_k = jnp.take_along_axis(nb.robot, k[..., None], axis=-1)[..., 0]
    partner = jnp.where(takes, robot_k, jnp.where(yields, of_j(nb.robot),
                                                 jnp.where(keep, memory.partner, -1)))
    return keep | yields | takes, partner


def room_to_pass(p: StandoffParams, obs: obstacles.Obstacles, xy: Array) -> Array:
    """[B, N]: another robot can pass one holding at ``xy`` [B, N, 2] on the planner's terms:
    it is ``bound + clear`` from every obstacle (room on every side), or the point ``bound``
    beyond it, straight away from its nearest obstacle, keeps the planner's clearance (a lane
    beside a robot that holds against a wall)."""
    gap, q = obstacles.nearest_point(obs, xy)
    away = (xy - q) / jnp.maximum(gap, 1e-6)[..., None]
    beside = obstacles.clearance(obs, xy + p.bound * away)
    return (gap >= p.bound + p.clear) | (beside >= p.clear)


def remember(p: StandoffParams, memory: StandoffMemory, holding: Array, partner: Array,
             overriding: Array, close: Array, travelling: Array) -> StandoffMemory:
    """The memory after a step: a holding robot counts its steps held and starts unstuck; a
    moving one averages its overrides and ``close`` [B, N] (a moving neighbour within its gate,
    :func:`within_gate`)."""
    moving = travelling & ~holding

    def average(mean: Array, x: Array) -> Array:
        return jnp.where(moving, mean + p.leak * (x.astype(jnp.float32) - mean), 0.0)

    return StandoffMemory(average(memory.busy, overriding), average(memory.close, close),
                          jnp.where(holding, memory.held + 1, 0), partner)


def within_gate(p: StandoffParams, v: Array, nb: env.Neighbours, status: Array, holding: Array
                ) -> Array:
    """[B, N]: a moving neighbour (travelling, not holding) has V_ij below the gate."""
    moving = nb.gather((status == TRAVELLING) & ~holding) & nb.mask
    return jnp.any(moving & (v < p.gate), axis=-1)


def hold_commands(command: Array, holding: Array) -> Array:
    """Stopped where ``holding`` [B, N], else ``command`` [B, N, 2]."""
    return jnp.where(holding[..., None], 0.0, command)
