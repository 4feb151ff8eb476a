"""Which point of its path a ``planned`` robot heads for (:func:`lrcam.controllers.planned`):
the farthest waypoint it sees, else the way back to its path. Pure, batched JAX; the simulator
(:func:`lrcam.env.controller_input`) calls it only in scenes with obstacles."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from lrcam import controllers, obstacles, robots
from lrcam.config import SimConfig
from lrcam.scenarios.base import EpisodeSpec

# A waypoint is in sight when the straight segment to it keeps this share of the way from d/2
# to d (the planner's clearance) from every obstacle: 0.225 m for burger.
SIGHT_SHARE = 0.5
# Points along each leg of a path where a robot that sees none of its waypoints looks for the
# way back to it (:func:`_back_to_the_path`), and how much closer than it already is to an
# obstacle the straight line to one may come [m].
_LEG_SHARES = (0.25, 0.5, 0.75)
_BACK_SLACK = 1e-3


def waypoint_in_sight(sim: SimConfig, spec: EpisodeSpec, pose: Array, fallback: Array
                       ) -> Array:
    """The farthest waypoint of each path that the robot reaches in a straight line keeping
    clear of the obstacles (:func:`lrcam.controllers.visible_waypoint`); for a robot that sees
    none of them (a safety layer pushed it off its path, towards a wall), the way back to its
    path (:func:`_back_to_the_path`), else ``fallback``."""
    wp = spec.waypoints
    if sim.mixed_models:  # each robot's own d/2, and its own pair's d = 2 (d/2)
        r = robots.obstacle_radii(sim, wp.shape[1])
        need = jnp.broadcast_to(r + SIGHT_SHARE * r, pose.shape[:2])
    else:
        r = sim.obstacle_radius
        need = jnp.full(pose.shape[:2], r + SIGHT_SHARE * (sim.danger_radius - r))
    gap = obstacles.segment_clearance(
        spec.obstacles, jnp.broadcast_to(pose[..., None, :2], wp.shape), wp)
    seen = gap >= need[..., None]
    blind = ~jnp.any(seen, axis=-1) & (spec.controller == controllers.PLANNED)
    fallback = jax.lax.cond(jnp.any(blind),
                            lambda: _back_to_the_path(spec, pose, need, fallback),
                            lambda: fallback)
    return controllers.visible_waypoint(wp, seen, fallback)


def _back_to_the_path(spec: EpisodeSpec, pose: Array, need: Array, fallback: Array) -> Array:
    """[B, N, 2]: of the points at :data:`_LEG_SHARES` of each leg of its path (from its start
    through its waypoints) that the robot reaches in a straight line coming no closer to an
    obstacle than ``need`` [B, N] or than it already is (less :data:`_BACK_SLACK`): the first
    of those ahead of the robot's foot on its path, else the last of those behind it; else
    ``fallback``. No closer than it already is: a robot pressed within ``need`` of a wall can
    leave it, where heading for the lookahead point through the wall it would face the wall for
    ever, the shield stopping every step into it; the first, not the farthest: it gets back to
    its path before it follows it on, rather than drive along the wall into the traffic; ahead
    of its foot where it can, rather than the nearest. Measured: docs/results/back-to-the-path.md.
    """
    ends = jnp.concatenate([spec.start[..., None, :2], spec.waypoints], axis=-2)
    a, b = ends[..., :-1, :], ends[..., 1:, :]  # [B, N, W, 2]
    p = pose[..., None, :2]
    ab = b - a
    t = jnp.clip(jnp.sum((p - a) * ab, -1) / jnp.maximum(jnp.sum(ab * ab, -1), 1e-9), 0.0, 1.0)
    far = jnp.sum(jnp.square(a + t[..., None] * ab - p), axis=-1)
    leg = jnp.argmin(far, axis=-1)  # the robot's foot: leg + t along the path
    foot = leg + jnp.take_along_axis(t, leg[..., None], axis=-1)[..., 0]
    share = jnp.asarray(_LEG_SHARES, jnp.float32)
    pts = (a[..., None, :] + share[:, None] * ab[..., None, :]).reshape(pose.shape[:2] + (-1, 2))
    at = (jnp.arange(ab.shape[-2])[:, None] + share).reshape(-1)  # [K] each point's place
    own = obstacles.clearance(spec.obstacles, pose[..., :2]) - _BACK_SLACK
    gap = obstacles.segment_clearance(
        spec.obstacles, jnp.broadcast_to(p, pts.shape), pts)
    k = pts.shape[-2]
    seen = gap >= jnp.minimum(need, own)[..., None]
    ahead = at > foot[..., None]
    first = jnp.min(jnp.where(seen & ahead, jnp.arange(k), k), axis=-1)
    behind = jnp.max(jnp.where(seen & ~ahead, jnp.arange(k), -1), axis=-1)
    pick = jnp.where(first < k, first, behind)
    point = controllers.current_waypoint(pts, jnp.maximum(pick, 0))
    return jnp.where((pick >= 0)[..., None], point, fallback)
