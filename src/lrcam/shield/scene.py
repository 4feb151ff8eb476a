"""The safety layers against the scene's static obstacles (walls, polygon edges, pillars:
:mod:`lrcam.obstacles`): which of a robot's candidate commands keep it clear of them.

A candidate is scored by the obstacle value V_o at the pose where it ends the step: for every
feature, the half-plane game of a Dubins car against the feature's tangent at its nearest
point (:mod:`lrcam.reachability.obstacle`: V_o(s, phi) = the least distance the car keeps when
it turns away at full rate, less the obstacle radius d/2), the least over the features. For a
straight wall it is exact; for a convex feature (a pillar, a polygon's corner) it is a lower
bound of the true value (the feature lies on the far side of its tangent, and as the robot
passes, the bearing to it turns in the robot's favour: docs/hj.md, "Static obstacles"). A
stopped robot (a candidate of zero speed) keeps its distance for ever: its V_o is the distance
less d/2.

The rule (:func:`scene_margins`, then each layer's choice): a command that is not *clear* is
overridden by a clear candidate of the layer's rule (where none is, the least bad).

- A layer that can stop (the shield's ``stop`` rule, LR-CAM's deployed default): a moving
  candidate is clear when its V_o is at least :data:`OBSTACLE_EPS`, a stop when it ends at
  least d/2 from every obstacle. A stop is always clear, so no robot that starts clear ever
  reaches an obstacle, and V_o lets it drive as close as one wall allows.
- A layer that cannot stop (the ``turn`` rule, the HJ baselines): V_o of each feature on its
  own is not enough where two features meet (in a concave corner the turn away from one wall
  is the turn into the other; measured: robots trapped in the doorway's corners). There a
  candidate is clear when one of the two circles the robot drives at a full turn from where it
  ends keeps d/2 from every obstacle (the *circle test*: the clearance of the circle's centre
  is at least rho + d/2, rho = v_max / w_max). That full turn is a candidate of every rule and
  stays on the same circle, so the test holds on every later step: exact, in any room. Against
  one wall it is the V_o test where the robot approaches the wall (both say
  s - d/2 >= rho (1 - |sin phi|)), and stricter where it heads away.

A team of mixed robot models: each robot at its own speeds, turning radius and obstacle radius
(:func:`lrcam.robots.own_obstacle_radius`), on its own model's obstacle table, exactly as a team
of its model alone would be weighed.

Open floor (no features) skips all of it when the program is traced.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import obstacles, robots
from lrcam import reachability as hj
from lrcam.angles import wrap_angle
from lrcam.config import SimConfig
from lrcam.dynamics import unicycle_step
from lrcam.scenarios.base import EpisodeSpec
from lrcam.shield.team import robot_scale

# The margin on V_o [m]: the table's interpolation error (under 1 mm at the shipped grid) and
# float32 rounding of poses metres from the origin, with room to spare.
OBSTACLE_EPS = 0.01
# The circle test's margin [m]: float32 rounding only (a full turn stays on its circle exactly).
CIRCLE_EPS = 1e-3
# Features each robot weighs at once: its nearest (all of them where more are near: see
# scene_margins). A merged map outline puts a few within reach of a robot; 16 leave room.
FEATURE_SLOTS = 16
INF = jnp.float32(jnp.inf)


@functools.lru_cache(maxsize=8)
def _table(v_max: float, w_max: float, radius: float) -> hj.ObstacleTable:
    with jax.ensure_compile_time_eval():  # a constant of the program, not a value of the trace
        return hj.load_or_solve_obstacle((v_max, w_max), radius, progress=False)


def obstacle_table(sim: SimConfig) -> hj.ObstacleTable:
    """The obstacle value table of the simulator's profile and obstacle radius (shipped for
    burger, else solved in seconds and cached); read once per process."""
    p = sim.profile
    return _table(p.v_max, p.w_max, sim.obstacle_radius)


class _Robots(NamedTuple):
    """What the obstacle layer reads of each robot: the floats of a team of one model, or
    columns [1, N, 1] (broadcast against [B, N, K]) of a team of mixed models, whose robot i
    has model ``models[kind[i]]`` and that model's own obstacle radius and obstacle table."""

    scale: Array  # (v_max, w_max): [2], or [N, 1, 2]
    rho: Any  # turning radius v_max / w_max [m]
    radius: Any  # obstacle radius [m]
    kind: Array | None  # model index [1, N, 1] (None: one model)
    tables: tuple[hj.ObstacleTable, ...]


def _robots(sim: SimConfig, n: int) -> _Robots:
    """:class:`_Robots` of robot slots 0 .. n-1."""
    if not sim.mixed_models:
        p = sim.profile
        return _Robots(robot_scale(sim, n), p.turning_radius_m, sim.obstacle_radius, None,
                       (obstacle_table(sim),))
    models = tuple(dict.fromkeys(sim.team))
    kind = np.asarray([models.index(p) for p in robots.robots(sim, n)], np.int32)
    lim = robots.limits(sim, n)

    def column(values: np.ndarray) -> Array:
        return jnp.asarray(values, jnp.float32).reshape(1, n, 1)

    tables = tuple(_table(m.v_max, m.w_max, robots.own_obstacle_radius(m)) for m in models)
    return _Robots(robot_scale(sim, n)[:, None, :], column(lim.v_max / lim.w_max),
                   column(lim.obstacle_radius), jnp.asarray(kind).reshape(1, n, 1), tables)


def has_obstacles(spec: EpisodeSpec) -> bool:
    """Whether the batch holds any obstacle feature (a static shape: decided when traced)."""
    return spec.obstacles.num_features > 0


def feature_reach(sim: SimConfig) -> float:
    """How far from a robot a feature can still decide a candidate [m]: a candidate ends
    within v_max dt of it, V_o >= s - d/2 - rho, and the circle test looks 2 rho + d/2 out (a
    team of mixed models: the largest of each)."""
    if sim.mixed_models:  # the largest of the team's models
        team = sim.team
        return (max(robots.own_obstacle_radius(p) for p in team)
                + max(2 * p.turning_radius_m for p in team) + max(p.v_max for p in team) * sim.dt
                + OBSTACLE_EPS + CIRCLE_EPS)
    p = sim.profile
    return (sim.obstacle_radius + 2 * p.turning_radius_m + p.v_max * sim.dt + OBSTACLE_EPS
            + CIRCLE_EPS)


def scene_margins(sim: SimConfig, spec: EpisodeSpec, pose: Array, command: Array,
                  circling: bool = False) -> Array:
    """The margin [..., K] to the obstacles at the end of one period of each command
    ``command`` [B, N, K, 2] (absolute v, w) from the robots' true poses ``pose`` [B, N, 3];
    +inf without obstacles. A clear command has a margin >= 0. ``circling`` (layers that cannot
    stop): the circle margin instead of V_o (module docstring). Each robot weighs its
    :data:`FEATURE_SLOTS` nearest features, all of them where more lie within
    :func:`feature_reach` (the same margins' signs: the others are clear by far)."""
    if not has_obstacles(spec):
        return jnp.full(command.shape[:-1], INF)
    b, n, k = command.shape[:3]
    ends = unicycle_step(jnp.broadcast_to(pose[..., None, :], (b, n, k, 3)), command[..., 0],
                         command[..., 1], sim.dt)
    stopped = command[..., 0] <= 0
    caps = obstacles.capsules(spec.obstacles)
    near, kth = obstacles.nearest_capsules(caps, pose[..., :2], FEATURE_SLOTS)

    def margins(c: Array) -> Array:
        return _margins(sim, c, ends, stopped, circling)

    if caps.shape[1] <= FEATURE_SLOTS:
        return margins(near)
    every = jnp.broadcast_to(caps[:, None], (b, n) + caps.shape[1:])
    return jax.lax.cond(jnp.all(kth > feature_reach(sim)), lambda: margins(near),
                        lambda: margins(every))


def _margins(sim: SimConfig, caps: Array, ends: Array, stopped: Array, circling: bool) -> Array:
    """:func:`scene_margins` against the capsules ``caps`` [B, N, F, 5] of each robot, for the
    step ends ``ends`` [B, N, K, 3] (``stopped`` [B, N, K]: candidates of zero speed). A team of
    mixed models: each robot at its own turning radius and obstacle radius, on its model's
    obstacle table."""
    r = _robots(sim, ends.shape[1])
    if circling:
        rho = r.rho if r.kind is None else r.rho[..., None]
        side = jnp.stack([-jnp.sin(ends[..., 2]), jnp.cos(ends[..., 2])], axis=-1) * rho
        centres = jnp.stack([ends[..., :2] + side, ends[..., :2] - side], axis=-2)  # [B,N,K,2,2]
        gap, _ = obstacles.capsule_points(caps[:, :, None, None], centres)  # [B, N, K, 2, F]
        free = jnp.max(jnp.min(gap, axis=-1), axis=-1)
        return free - r.rho - r.radius - CIRCLE_EPS
    dist, near = obstacles.capsule_points(caps[:, :, None], ends[..., :2])  # [B, N, K, F]
    to = near - ends[..., None, :2]
    phi = wrap_angle(ends[..., None, 2] - jnp.arctan2(to[..., 1], to[..., 0]))
    value = hj.obstacle_value(r.tables[0], dist, phi)
    radius = r.radius
    if r.kind is not None:  # a team of mixed models: each robot on its model's own table
        for k, table in enumerate(r.tables[1:], start=1):
            value = jnp.where((r.kind == k)[..., None], hj.obstacle_value(table, dist, phi),
                              value)
        radius = r.radius[..., None]
    value = jnp.where(stopped[..., None], dist - radius, value)
    return jnp.min(value, axis=-1) - OBSTACLE_EPS


def nearest_side(spec: EpisodeSpec, pose: Array) -> tuple[Array, Array]:
    """``(dist, left)`` [B, N]: each robot's distance to the nearest obstacle surface and that
    point's lateral coordinate in the robot's frame (> 0: on its left); +inf and 0 on open
    floor."""
    if not has_obstacles(spec):
        return jnp.full(pose.shape[:-1], jnp.inf), jnp.zeros(pose.shape[:-1])
    dist, near = obstacles.nearest_point(spec.obstacles, pose[..., :2])
    p = near - pose[..., :2]
    left = jnp.cos(pose[..., 2]) * p[..., 1] - jnp.sin(pose[..., 2]) * p[..., 0]
    return dist, left


def candidates(sim: SimConfig, commands: tuple[tuple[float, float], ...], command: Array
               ) -> Array:
    """A rule's ``commands`` (fractions of v_max, w_max; each robot's own in a team of mixed
    models) and ``command`` [B, N, 2] as absolute commands [B, N, K + 1, 2], the given command
    last."""
    c = jnp.asarray(commands, jnp.float32) * _robots(sim, command.shape[1]).scale
    rule = jnp.broadcast_to(c, command.shape[:-1] + c.shape[-2:])
    return jnp.concatenate([rule, command[..., None, :]], axis=-2)


def can_stop(commands: tuple[tuple[float, float], ...]) -> bool:
    """Whether a rule's commands hold a stop (the V_o test), else the circle test."""
    return any(speed == 0 for speed, _ in commands)


def clear_of(margin: Array) -> Array:
    """Which candidates [..., K] are clear; where none is, the least bad ones."""
    clear = margin >= 0
    best = margin >= jnp.max(margin, axis=-1, keepdims=True) - 1e-6
    return jnp.where(jnp.any(clear, axis=-1, keepdims=True), clear, best)


def keep_clear(sim: SimConfig, spec: EpisodeSpec, pose: Array, command: Array,
               overriding: Array, active: Array, score: Array,
               commands: tuple[tuple[float, float], ...]) -> tuple[Array, Array]:
    """A layer's last stage against the obstacles (the HJ baselines'): where an ``active``
    robot's ``command`` [B, N, 2] is not clear, the clear candidate of ``commands`` with the
    best ``score`` [B, N, K] (e.g. its one-step worst-case V against the most critical robot);
    ``(command, overriding)`` unchanged elsewhere and on open floor."""
    if not has_obstacles(spec):
        return command, overriding
    cand = candidates(sim, commands, command)
    margin = scene_margins(sim, spec, pose, cand, circling=not can_stop(commands))
    guard = (margin[..., -1] < 0) & active
    clear = clear_of(margin[..., :-1])
    pick = jnp.argmax(jnp.where(clear, score, -INF), axis=-1)
    chosen = jnp.take_along_axis(cand, pick[..., None, None], axis=-2)[..., 0, :]
    return jnp.where(guard[..., None], chosen, command), overriding | guard
