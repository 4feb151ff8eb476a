"""What the indoor scene families share (``corridor``, ``doorway``, ``pillars``, ``clutter``,
``shelves``): the pieces walls are made of, and starts and goals drawn in the free space.

- Starts and goals keep :func:`place_clearance` from every obstacle (d, where a robot's centre
  may come within d/2: the global planner's clearance, so every start and goal lies in the space
  it plans in; and room to circle at a full turn), 2d from each other's (starts from starts,
  goals from goals and from frozen robots), and each goal at least ``min_travel`` from its
  start. The batched rejection sampler of the open-floor scenes
  (:func:`lrcam.scenarios.base.place_apart`) with the candidates near an obstacle ruled out;
  an episode in which a robot has no path to its goal is drawn again.
- Every robot is a ``goal`` robot: in a scene with obstacles it follows the shortest path that
  keeps the clearance, planned once per episode (:func:`lrcam.scenarios.base.finish_spec`).
- Each robot starts facing the first point of its path (:func:`face_the_path`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import obstacles, robots
from lrcam.checks import non_negative_float
from lrcam.config import SimConfig
from lrcam.controllers import controller_id
from lrcam.obstacles import Obstacles
from lrcam.scenarios.base import (
    REDRAW_ATTEMPTS,
    EpisodeSpec,
    ScenarioConfig,
    finish_spec,
    place_apart,
    random_frozen,
    redraw_failures,
)

_CANDIDATES = 64


def place_clearance(sim: SimConfig) -> float:
    """How far starts and goals keep from obstacles [m]: d (the planner's clearance), and at
    least d/2 + 2 rho, so that a robot can circle at a full turn wherever it starts, whatever
    its heading (0.305 m for burger; a team of mixed models: its largest robot's d/2 and
    turning radius)."""
    return max(sim.danger_radius, sim.obstacle_radius + 2 * robots.largest(sim)[1])


@dataclass(frozen=True)
class IndoorConfig(ScenarioConfig):
    """Attributes: min_travel: each goal at least this far from its start [m]."""

    min_travel: float = 1.0

    def validate_indoor(self) -> None:
        self.validate_common()
        self.validate_team()
        non_negative_float(self.min_travel, "min_travel [m]")


def box_walls(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """The four walls [4, 4] of the rectangle [x0, x1] x [y0, y1]."""
    return obstacles.polygon_segments(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]))


def rectangle(cx: float, cy: float, w: float, h: float, angle: float = 0.0) -> np.ndarray:
    """A solid rectangle's edges [4, 4]: centre, width, height [m], rotation [rad]."""
    corners = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2
    c, s = math.cos(angle), math.sin(angle)
    return obstacles.polygon_segments(corners @ np.array([[c, s], [-s, c]]) + [cx, cy])


Boxes = np.ndarray  # [N, 4] or [B, N, 4]: per robot the box (x0, y0, x1, y1) it is drawn in


def _uniform(key: Array, box: Array, m: int) -> Array:
    """m points per robot [B, N, M, 2], uniform in its box [B, N, 4]."""
    u = jax.random.uniform(key, box.shape[:2] + (m, 2))
    lo, hi = box[..., None, :2], box[..., None, 2:]
    return lo + u * (hi - lo)


def _draw(key: Array, obs: Obstacles, start_box: Array, goal_box: Array, d: float,
          clear: float, travel: float, frozen: Array) -> tuple[Array, Array, Array]:
    """(start [B, N, 3], goal [B, N, 2], ok [B])."""
    k_s, k_g, k_h = jax.random.split(key, 3)
    cand_s = _uniform(k_s, start_box, _CANDIDATES)
    cand_g = _uniform(k_g, goal_box, _CANDIDATES)
    b, n = start_box.shape[:2]

    def free(c: Array) -> Array:
        return obstacles.clearance(obs, c.reshape(b, n * _CANDIDATES, 2)).reshape(
            b, n, _CANDIDATES) >= clear

    starts, ok_s = place_apart(cand_s, 2 * d, allowed=free(cand_s))
    goals, ok_g = place_apart(cand_g, 2 * d, starts, travel, blocked=frozen,
                              allowed=free(cand_g))
    heading = jax.random.uniform(k_h, (b, n), minval=-math.pi, maxval=math.pi)
    return jnp.concatenate([starts, heading[..., None]], axis=-1), goals, ok_s & ok_g


def sample_indoor(key: Array, cfg: IndoorConfig, sim: SimConfig, num_envs: int,
                  features: Callable[[np.random.Generator], tuple[np.ndarray, np.ndarray]],
                  start_box: Boxes, goal_box: Boxes, what: str) -> EpisodeSpec:
    """Episodes of an indoor family: ``features(rng)`` gives one episode's obstacles
    (segments [S, 4], circles [C, 3]; drawn per episode from ``rng``, or fixed), the boxes
    where each robot's start and goal are drawn ([N, 4], or [B, N, 4] per episode). An
    episode in which a robot has no path to its goal is drawn again (:func:`sample_connected`)."""
    n = cfg.num_agents
    sb = jnp.broadcast_to(jnp.asarray(start_box, jnp.float32), (num_envs, n, 4))
    gb = jnp.broadcast_to(jnp.asarray(goal_box, jnp.float32), (num_envs, n, 4))

    def draw(key: Array) -> EpisodeSpec:
        k_place, k_frozen, k_obs = jax.random.split(key, 3)
        seed = int(jax.random.randint(k_frozen, (), 0, 2**31 - 1))
        frozen = jnp.asarray(random_frozen(np.random.default_rng(seed), num_envs, n,
                                           cfg.num_frozen))
        gen = np.random.default_rng(int(jax.random.randint(k_obs, (), 0, 2**31 - 1)))
        obs = obstacles.stack([features(gen) for _ in range(num_envs)])
        start, goal = redraw_failures(
            lambda k: _draw(k, obs, sb, gb, sim.danger_radius, place_clearance(sim),
                            cfg.min_travel, frozen),
            k_place, f"{n} robots in {what}", "take fewer robots or a larger scene")
        controller = jnp.full((num_envs, n), controller_id("goal"), jnp.int32)
        return face_the_path(finish_spec(sim, start, goal, controller, frozen,
                                         cfg.stop_and_stay, obstacles=obs))

    return sample_connected(sim, draw, key, what)


def face_the_path(spec: EpisodeSpec) -> EpisodeSpec:
    """Every robot facing the first point of its path (its goal, or the first waypoint the
    planner gave it), as a robot handed a plan turns on the spot before it sets off."""
    ahead = spec.waypoints[:, :, 0, :] - spec.start[..., :2]
    heading = jnp.arctan2(ahead[..., 1], ahead[..., 0])
    return spec._replace(start=spec.start.at[..., 2].set(heading))


def sample_connected(sim: SimConfig, draw: Callable[[Array], EpisodeSpec], key: Array,
                     what: str) -> EpisodeSpec:
    """``draw(key)`` with every episode in which some robot's goal has no path that keeps the
    clearance (the planner found none, so it heads straight for its goal through an obstacle)
    drawn again under ``fold_in(key, attempt)``, at most REDRAW_ATTEMPTS draws."""
    spec = draw(key)
    for attempt in range(1, REDRAW_ATTEMPTS):
        bad = np.flatnonzero(~np.asarray(_connected(sim, spec)))
        if bad.size == 0:
            return spec
        again = draw(jax.random.fold_in(key, attempt))
        spec = jax.tree_util.tree_map(lambda a, b, bad=bad: a.at[bad].set(b[bad]), spec, again)
    if not bool(np.all(np.asarray(_connected(sim, spec)))):
        raise ValueError(f"could not draw {what} with a path for every robot in "
                         f"{REDRAW_ATTEMPTS} draws; take fewer obstacles")
    return spec


def _connected(sim: SimConfig, spec: EpisodeSpec) -> Array:
    """[B]: every moving robot heading straight for its goal has a clear straight line."""
    straight = (spec.controller == controller_id("goal")) & spec.present & ~spec.frozen
    obs = spec.obstacles
    gap = obstacles.segment_clearance(obs, spec.start[..., :2], spec.goal)
    return ~jnp.any(straight & (gap < sim.danger_radius * (1 - 1e-3)), axis=-1)
