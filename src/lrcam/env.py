"""The batched multi-robot simulator: B episodes x N robots advanced by one jit-compiled step.
The physics only: what a policy sees and returns is :mod:`lrcam.protocol`, running episodes
(one scan, or chunks until every episode has ended) is :mod:`lrcam.episodes`.

Per step and robot the input is a (v, w) command plus a flag saying whether it overrode the
robot's default controller; :func:`commands_from_actions` turns the paper's discrete actions into
such commands. Physics:

- A moving robot drives at v_max (the HJ game assumes constant, equal speeds); direct commands
  (baselines such as ORCA) may ask for less, clipped to [0, v_max]; turn rates are clipped to
  [-w_max, w_max]; every step is an exact arc (:func:`lrcam.dynamics.unicycle_step`).
- Real timing, off by default (:mod:`lrcam.latency`): the layer may see poses ``obs_delay``
  old (:func:`lrcam.prediction.view`, what :func:`lrcam.protocol.observed_input` hands a policy),
  commands may act ``cmd_delay`` after they were sent, and the profile's rate limits may
  smooth each robot's (v, w). ``EnvState.timing`` holds what that takes.
- Collisions are checked at the end of each step on true positions: a travelling robot whose
  centre is closer than d to any other robot in the arena, or closer than d/2 to a static
  obstacle of the scene (:mod:`lrcam.obstacles`), collides, stops and stays there as an
  obstacle. A team of mixed models (``SimConfig.team``): each robot drives, turns, is rate
  limited and hits obstacles at its own model's limits and radius, and each pair collides at
  its own d_ij (:mod:`lrcam.robots`). Within one step a pair moves at most 2 v_max dt =
  0.044 m (burger), so the closest approach between two checks is at most ~1 mm below what
  the check sees.
- A travelling robot within ``goal_tolerance`` of its goal (and not colliding on that step) has
  reached it; it stops and stays as an obstacle (stop-and-stay), or leaves the arena when the
  episode's ``stop_and_stay`` is off. A robot that already finished keeps its outcome if hit.
- A wanderer (controller ``wanderer``) never arrives: it heads for the current waypoint of its
  ring (``spec.waypoints``), takes the next one on coming within ``goal_tolerance`` (the first
  again after the last), and a wanderer still travelling at the time limit has *survived*
  (a success, not a timeout: its episode has no end but the limit).
- Frozen robots never move; they are obstacles and are not counted in rates. Absent slots
  (padding) are parked far away and take no part.
- The others see each robot's pose with white Gaussian noise (``SimConfig.pos_noise`` /
  ``heading_noise``): :func:`observe` draws it from the state's key, which every step renews, so
  each step has one fixed noisy view. It is drawn only by the policies that look (drawing it
  costs as much as the rest of the step). A robot knows its own pose exactly (odometry); the
  true state drives physics and metrics. The noise key is one for the batch, or one per episode
  (:mod:`lrcam.rng`).
- Neighbours (:func:`neighbours`, the collision check): every pair for teams of up to 65 robots;
  beyond, up to ``SimConfig.neighbour_capacity`` robots within :func:`neighbour_reach` for each
  (its nearest where more are), found on a grid (:mod:`lrcam.neighbourhood`), so a step costs
  O(N K), not O(N^2).
"""

from __future__ import annotations

import contextvars
import math
from collections.abc import Iterator
from contextlib import contextmanager
from functools import partial
from typing import Any, NamedTuple, TypeVar

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import controllers, latency, obstacles, rng, robots
from lrcam.angles import wrap_angle
from lrcam.config import SimConfig
from lrcam.dynamics import pairwise_relative_states, relative_state
from lrcam.neighbourhood import Slots, every_pair, slots
from lrcam.scenarios.base import EpisodeSpec, check_spec

ArrayT = TypeVar("ArrayT", Array, np.ndarray)

# Robot status codes. SURVIVED: a wanderer that reached the time limit without colliding.
TRAVELLING, REACHED, COLLIDED, TIMEOUT, FROZEN, ABSENT, SURVIVED = 0, 1, 2, 3, 4, 5, 6
STATUS_NAMES = ("travelling", "reached", "collided", "timeout", "frozen", "absent", "survived")

# Discrete actions (paper): 0 = default controller, 1 = [v_max, +w_max], 2 = [v_max, -w_max].
# Under ROS REP-103 (angles counter-clockwise positive) action 1 turns LEFT and action 2 turns
# RIGHT. The paper calls 1 "turning-right"; its sign convention is not stated, we keep its numbers.
FOLLOW, TURN_LEFT, TURN_RIGHT = 0, 1, 2
NUM_ACTIONS = 3


class EpisodeStats(NamedTuple):
    """Running per-episode tallies for the metrics. travel_steps [B, N]: steps a robot began
    while travelling; override_steps [B, N]: of those, steps on which it did not follow its
    default controller; finish_time [B, N]: time it reached its goal or collided [s] (NaN until
    then); min_separation [B]: closest centre distance of any two robots in the arena so far [m];
    hit_obstacle [B, N]: the robot's collision was with a static obstacle (it counts as a
    collision too); min_clearance [B]: closest approach of a travelling robot's centre to an
    obstacle so far [m] (+inf without obstacles).
    """

    travel_steps: Array
    override_steps: Array
    finish_time: Array
    min_separation: Array
    hit_obstacle: Array
    min_clearance: Array


class EnvState(NamedTuple):
    pose: Array  # true poses [B, N, 3]
    status: Array  # [B, N] int32, one of the status codes above
    waypoint: Array  # current waypoint index of path followers [B, N] int32
    step: Array  # steps taken [B] int32
    key: Array  # PRNG key of this step's observation noise (see observe): one, or one [B]
    stats: EpisodeStats
    timing: latency.Timing | None = None  # delays and rate limits (lrcam.latency); None: ideal


class StepInfo(NamedTuple):
    reached: Array  # robots that reached their goal on this step [B, N]
    collided: Array  # robots that collided on this step [B, N]
    timed_out: Array  # robots that ran out of time on this step [B, N]
    done: Array  # no robot is travelling any more [B]
    survived: Array  # wanderers that reached the time limit on this step [B, N]


def limit_steps(sim: SimConfig, spec: EpisodeSpec) -> Array:
    """Time limit of each episode in steps [B]."""
    return jnp.ceil(spec.time_limit / sim.dt - 1e-4).astype(jnp.int32)


def max_steps(sim: SimConfig, spec: EpisodeSpec) -> int:
    """Steps needed to run every episode of the batch to its limit (a host int). A batch beyond
    the bounds of :mod:`lrcam.limits` (:func:`lrcam.scenarios.base.check_spec`) is a ValueError:
    every run asks this first."""
    check_spec(sim, spec)
    return int(np.max(np.asarray(limit_steps(sim, spec))))


def in_arena(status: ArrayT, spec: EpisodeSpec) -> ArrayT:
    """Robots that are physical obstacles now."""
    return arena_of(status, spec.stop_and_stay[:, None])


def arena_of(status: ArrayT, stop_and_stay: Any) -> ArrayT:
    """:func:`in_arena` for statuses of any shape and ``stop_and_stay`` broadcast against them
    (one episode's recorded statuses [T, N] and its flag, as ``lrcam.failures`` asks): a bool
    array, numpy or JAX, not a Python bool. Plain array arithmetic: numpy in, numpy out."""
    left = (status == REACHED) & ~stop_and_stay
    return (status != ABSENT) & ~left


def parked(status: Array, spec: EpisodeSpec) -> Array:
    """Robots at their goal that stay there (stop-and-stay) [B, N]: in the arena, for good."""
    return (status == REACHED) & spec.stop_and_stay[:, None]


def stationary(status: Array, spec: EpisodeSpec) -> Array:
    """Robots in the arena that will not move again (parked, frozen, wrecks) [B, N]."""
    return in_arena(status, spec) & (status != TRAVELLING)


def neighbour_mask(arena: ArrayT) -> ArrayT:
    """Whom each robot counts as a neighbour [..., N, N] from ``arena`` [..., N]: row i, column j
    is True when robot j is in the arena and is not i. Plain array arithmetic, so it serves
    numpy arrays as well (the host policy ORCA)."""
    n = arena.shape[-1]
    return arena[..., None, :] & ~np.eye(n, dtype=bool)


def _squared_distances(pos: Array, seen: Array | None = None) -> Array:
    """|seen_j - pos_i|^2 [..., N, N] (row i, column j); ``seen`` defaults to ``pos``."""
    seen = pos if seen is None else seen
    diff = pos[..., :, None, :] - seen[..., None, :, :]
    return jnp.sum(diff * diff, axis=-1)


# The largest safety value any consumer of a fleet's neighbours tells apart from "far" [m of
# value]: the shipped LR-CAM's horizon (it observes no neighbour whose V is above), above every
# threshold of the policies (LR-CAM's gate 0.3, the filters' eps, hj-rule's tau). A checkpoint
# with a larger horizon sees, in a fleet, only the neighbours within this value's reach.
REACH_VALUE = 1.0
# Noise standard deviations a robot's observed pose may be off by, as far as the reach goes.
REACH_NOISE_SIGMAS = 6.0
# Robots per grid cell before a step falls back to every pair (lrcam.neighbourhood); cost only.
# A cell of the reach's side (1.85 m for burger) holds 0.75 robots on average at the dense random
# preset's 0.22 robots/m^2: with uniform placement about one step in 7000 of a 1024-robot fleet
# finds a cell with more than 8 (and costs one all-pairs search).
CELL_CAPACITY = 8


def neighbour_reach(sim: SimConfig) -> float:
    """How far a neighbour can be and still matter [m]: V_ij <= REACH_VALUE needs a centre
    distance of at most REACH_VALUE + d + 2 pi v_max / w_max, plus the observation noise. V is
    never below l(x) = r - d by more than the distance the pair can close while the evader turns
    to flee (at most pi / w_max seconds at 2 v_max; fleeing at equal speed, no further loss);
    docs/performance.md, "Neighbours by space". A team of mixed models: its largest d and
    turning radius."""
    turn = max(2 * math.pi * p.v_max / p.w_max for p in (sim.team or (sim.profile,)))
    return REACH_VALUE + sim.danger_radius + turn + REACH_NOISE_SIGMAS * sim.pos_noise


def visible(sim: SimConfig, num_agents: int) -> int:
    """How many robots of a team of ``num_agents`` a robot can weigh at once, itself included:
    all of them with every pair, else the capacity + 1."""
    return num_agents if every_pair(num_agents, sim.neighbour_capacity) else \
        sim.neighbour_capacity + 1


def observe(sim: SimConfig, state: EnvState) -> Array:
    """The poses [B, N, 3] as the other robots see them now (true pose + white noise)."""
    pose = state.pose
    noise = rng.normal(state.key, pose.shape, pose.dtype)
    scale = jnp.array([sim.pos_noise, sim.pos_noise, sim.heading_noise], pose.dtype)
    noisy = pose + noise * scale
    return noisy.at[..., 2].set(wrap_angle(noisy[..., 2]))


class Neighbours(NamedTuple):
    """Every robot's view of the others, row i = the observer, slot m = a robot it sees: slot j
    = robot j for teams that keep every pair (up to 65 robots: M = N), else the robots within
    the reach (M = capacity; ``robot`` names the robot in each slot)."""

    x: Array  # relative states x_ij [B, N, M, 3]: j in i's body frame (pairwise_relative_states)
    dist: Array  # centre distances L2_ij [B, N, M] [m]
    mask: Array  # [B, N, M] bool: j is a neighbour of i (in the arena, not i itself)
    robot: Array  # [B, N, M] int32: the robot j in each slot

    def nearest(self) -> Array:
        """min_j L2_ij over each robot's neighbours [B, N]; +inf when it has none."""
        return jnp.min(jnp.where(self.mask, self.dist, jnp.inf), axis=-1)

    def gather(self, per_robot: Array) -> Array:
        """A per-robot array [B, N, ...] as each slot sees it: [B, N, M, ...]."""
        return Slots(self.robot, self.mask).gather(per_robot)


# Inside sharing_neighbours(): (id(state), observed, sim, id(spec)) -> (state, spec, its
# Neighbours), so that one decision's callers (a policy, its shield, the control step's safety
# values) build one grid; XLA does not merge two (each holds a conditional of its own).
_SHARED: contextvars.ContextVar[dict[tuple[Any, ...], tuple[Any, ...]] | None] = \
    contextvars.ContextVar("lrcam_shared_neighbours", default=None)


@contextmanager
def sharing_neighbours() -> Iterator[None]:
    """Within this block :func:`neighbours` computes each (state, observed) once: one
    decision's callers passed the same EnvState share the result (also while tracing: one
    computation in the program). The memo ends with the block."""
    token = _SHARED.set({})
    try:
        yield
    finally:
        _SHARED.reset(token)


def neighbours(sim: SimConfig, spec: EpisodeSpec, state: EnvState, observed: bool = True
               ) -> Neighbours:
    """Whom each robot sees and where: its own true pose against the others' poses as it
    observes them (:func:`observe`, this step's noise) or, with ``observed=False``, as they are
    (rewards and metrics on true poses). Shared within :func:`sharing_neighbours`."""
    memo = _SHARED.get()
    key = (id(state), observed, sim, id(spec))
    if memo is not None and key in memo:
        return memo[key][2]
    nb = _neighbours(sim, spec, state, observed)
    if memo is not None:
        memo[key] = (state, spec, nb)  # holding them keeps their ids unique while shared
    return nb


def _neighbours(sim: SimConfig, spec: EpisodeSpec, state: EnvState, observed: bool
                ) -> Neighbours:
    seen = observe(sim, state) if observed else state.pose
    arena = in_arena(state.status, spec)
    sl = slots(state.pose[..., :2], seen[..., :2], arena, neighbour_reach(sim),
               sim.neighbour_capacity, CELL_CAPACITY)
    if sl.robot.shape[-1] == arena.shape[-1]:  # every pair, as it always was
        x = pairwise_relative_states(state.pose, seen)
        dist = jnp.sqrt(_squared_distances(state.pose[..., :2], seen[..., :2]))
        return Neighbours(x=x, dist=dist, mask=neighbour_mask(arena), robot=sl.robot)
    seen_j = sl.gather(seen)
    x = relative_state(state.pose[..., :, None, :], seen_j)
    diff = seen_j[..., :2] - state.pose[..., :, None, :2]
    dist = jnp.sqrt(jnp.sum(diff * diff, axis=-1))
    return Neighbours(x=x, dist=dist, mask=sl.valid, robot=sl.robot)


def _contacts(sim: SimConfig, pose: Array, arena: Array) -> tuple[Array, Array]:
    """(squared distance of each robot's nearest neighbour in the arena [B, N] (+inf: none
    within the reach), whether any is closer than its pair's d_ij [B, N]), on true poses."""
    n = arena.shape[-1]
    sl = slots(pose[..., :2], pose[..., :2], arena, neighbour_reach(sim),
               sim.neighbour_capacity, CELL_CAPACITY)
    if sl.robot.shape[-1] == n:
        dist2 = jnp.where(neighbour_mask(arena), _squared_distances(pose[..., :2]), jnp.inf)
        d = robots.danger_matrix(sim, n)  # d [N, N]; one model: the float d
    else:
        diff = sl.gather(pose[..., :2]) - pose[..., :, None, :2]
        dist2 = jnp.where(sl.valid, jnp.sum(diff * diff, axis=-1), jnp.inf)
        d = _slot_danger(sim, sl)
    return jnp.min(dist2, axis=-1), jnp.any(dist2 < d**2, axis=-1)


def _slot_danger(sim: SimConfig, sl: Slots) -> Any:
    """d_ij of each neighbour slot [B, N, M] (o_i + o_j, :mod:`lrcam.robots`); one model: the
    float d."""
    if not sim.mixed_models:
        return sim.danger_radius
    own = jnp.asarray(robots.obstacle_radii(sim, sl.robot.shape[1]))
    return own[:, None] + own[sl.robot]


@partial(jax.jit, static_argnums=0)
def reset(sim: SimConfig, spec: EpisodeSpec, key: Array) -> EnvState:
    """Fresh episodes; ``key``: the noise key of the batch, or one per episode [B]."""
    b, n = spec.start.shape[:2]
    status = jnp.where(spec.frozen, FROZEN, TRAVELLING)
    status = jnp.where(spec.present, status, ABSENT).astype(jnp.int32)
    pose = spec.start
    arena = in_arena(status, spec)
    stats = EpisodeStats(
        travel_steps=jnp.zeros((b, n), jnp.int32),
        override_steps=jnp.zeros((b, n), jnp.int32),
        finish_time=jnp.full((b, n), jnp.nan, jnp.float32),
        min_separation=jnp.sqrt(jnp.min(jnp.where(arena, _contacts(sim, pose, arena)[0],
                                                  jnp.inf), axis=-1)),
        hit_obstacle=jnp.zeros((b, n), bool),
        min_clearance=_min_clearance(spec, pose, status == TRAVELLING),
    )
    return EnvState(
        pose=pose,
        status=status,
        waypoint=jnp.zeros((b, n), jnp.int32),
        step=jnp.zeros((b,), jnp.int32),
        key=key,
        stats=stats,
        timing=latency.init(sim, pose),
    )


def _min_clearance(spec: EpisodeSpec, pose: Array, travelling: Array) -> Array:
    """Closest approach [B] of a travelling robot to an obstacle (+inf: none)."""
    gap = obstacles.clearance(spec.obstacles, pose[..., :2])
    return jnp.min(jnp.where(travelling, gap, jnp.inf), axis=-1)


def wandering(spec: EpisodeSpec) -> Array:
    """Robots whose controller is the wanderer [B, N]."""
    return spec.controller == controllers.WANDERER


def controller_input(
    sim: SimConfig, spec: EpisodeSpec, state: EnvState
) -> controllers.ControllerInput:
    goal = target = spec.goal  # single-waypoint paths: head straight for it, no geometry to do
    if spec.waypoints.shape[2] > 1:  # a wanderer's goal is the current point of its ring
        ring_point = controllers.current_waypoint(spec.waypoints, state.waypoint)
        goal = jnp.where(wandering(spec)[..., None], ring_point, goal)
        ahead = controllers.lookahead_point(state.pose, spec.start, spec.waypoints,
                                            state.waypoint, sim.lookahead)
        # A single waypoint padded into a longer batch: as above.
        target = jnp.where((controllers.last_waypoint(spec.waypoints) == 0)[..., None],
                           spec.goal, ahead)
        if spec.obstacles.num_features:  # planned paths: the farthest waypoint in sight
            target = jnp.where((spec.controller == controllers.PLANNED)[..., None],
                               _waypoint_in_sight(sim, spec, state.pose, target), target)
    return controllers.ControllerInput(
        pose=state.pose,
        goal=goal,
        target=target,
        t=state.step.astype(jnp.float32) * sim.dt,
        sim=sim,
    )


# A waypoint is in sight when the straight segment to it keeps this share of the way from d/2
# to d (the planner's clearance) from every obstacle: 0.225 m for burger.
SIGHT_SHARE = 0.5


def _waypoint_in_sight(sim: SimConfig, spec: EpisodeSpec, pose: Array, fallback: Array
                       ) -> Array:
    """The farthest waypoint of each path that the robot reaches in a straight line keeping
    clear of the obstacles (:func:`lrcam.controllers.visible_waypoint`)."""
    wp = spec.waypoints
    gap = obstacles.segment_clearance(
        spec.obstacles, jnp.broadcast_to(pose[..., None, :2], wp.shape), wp)
    if not sim.mixed_models:
        r = sim.obstacle_radius
        return controllers.visible_waypoint(wp, gap >= r + SIGHT_SHARE * (sim.danger_radius - r),
                                            fallback)
    own = robots.obstacle_radii(sim, wp.shape[1])  # each robot's, and its own pair's d = 2 o
    return controllers.visible_waypoint(wp, gap >= (own + SIGHT_SHARE * own)[:, None], fallback)


def default_commands(sim: SimConfig, spec: EpisodeSpec, state: EnvState) -> Array:
    """(v, w) [B, N, 2] that each robot's own controller wants now."""
    return controllers.default_command(controller_input(sim, spec, state), spec.controller)


def commands_from_actions(sim: SimConfig, default: Array, action: Array) -> tuple[Array, Array]:
    """Paper actions [B, N] -> (command [B, N, 2], overriding [B, N]): each robot's own
    [v_max, +-w_max] (:func:`lrcam.robots.limits`)."""
    p = robots.limits(sim, action.shape[-1])
    turn = jnp.where(action == TURN_LEFT, p.w_max, -p.w_max)
    speed = jnp.full_like(turn, p.v_max) if not sim.mixed_models else \
        jnp.broadcast_to(jnp.asarray(p.v_max, turn.dtype), turn.shape)
    avoid = jnp.stack([speed, turn], axis=-1)
    overriding = action != FOLLOW
    return jnp.where(overriding[..., None], avoid, default), overriding


def step(
    sim: SimConfig, spec: EpisodeSpec, state: EnvState, command: Array, overriding: Array
) -> tuple[EnvState, StepInfo]:
    """Advance every episode by one control period. Pure; jit it with ``sim`` static."""
    travelling = state.status == TRAVELLING
    timing = latency.init(sim, state.pose) if state.timing is None else state.timing
    pose, timing = latency.advance(sim, timing, state.pose, command, travelling)

    # Collisions: a travelling robot closer than d to anything else in the arena.
    arena = in_arena(state.status, spec)
    nearest2, close = _contacts(sim, pose, arena)
    gap = obstacles.clearance(spec.obstacles, pose[..., :2])
    hit = travelling & (gap < robots.obstacle_radii(sim, pose.shape[-2]))
    collided = travelling & close | hit

    to_goal = pose[..., :2] - spec.goal
    near_goal = jnp.sum(to_goal * to_goal, axis=-1) <= sim.goal_tolerance**2
    wander = wandering(spec)
    reached = travelling & ~collided & near_goal & ~wander

    t_next = state.step + 1
    out_of_time = (t_next >= limit_steps(sim, spec))[:, None]
    timed_out = travelling & ~collided & ~reached & out_of_time & ~wander
    survived = travelling & ~collided & out_of_time & wander

    status = jnp.where(collided, COLLIDED, state.status)
    status = jnp.where(reached, REACHED, status)
    status = jnp.where(survived, SURVIVED, status)
    status = jnp.where(timed_out, TIMEOUT, status).astype(jnp.int32)

    now = t_next.astype(jnp.float32)[:, None] * sim.dt
    stats = state.stats
    stats = EpisodeStats(
        travel_steps=stats.travel_steps + travelling,
        override_steps=stats.override_steps + (travelling & overriding),
        finish_time=jnp.where(collided | reached, now, stats.finish_time),
        min_separation=jnp.minimum(stats.min_separation, jnp.sqrt(jnp.min(
            jnp.where(arena, nearest2, jnp.inf), axis=-1))),
        hit_obstacle=stats.hit_obstacle | hit,
        min_clearance=jnp.minimum(stats.min_clearance,
                                  jnp.min(jnp.where(travelling, gap, jnp.inf), axis=-1)),
    )
    waypoint = controllers.advance_waypoints(pose, spec.waypoints, state.waypoint, sim.lookahead,
                                             ring=wander, arrival=sim.goal_tolerance)
    new_state = EnvState(pose=pose, status=status, waypoint=waypoint, step=t_next,
                         key=rng.next_key(state.key), stats=stats, timing=timing)
    done = ~jnp.any(status == TRAVELLING, axis=1)
    return new_state, StepInfo(reached=reached, collided=collided, timed_out=timed_out, done=done,
                               survived=survived)


step_jit = jax.jit(step, static_argnums=0)
default_commands_jit = jax.jit(default_commands, static_argnums=0)
