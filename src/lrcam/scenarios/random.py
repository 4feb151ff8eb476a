"""The *random* scenario: N robots with starts and goals drawn uniformly in a square of side L,
no walls, the scene of learned multi-robot safety filters (GCBF+ tests its DubinsCar agents in
one).

- The square: ``side`` L, or L = sqrt(N / density) for a ``density`` in robots per m^2, or the
  density of a ``preset``: ``sparse`` (0.056 robots/m^2, 8 robots in a 12 m square) and
  ``dense`` (0.22 robots/m^2, 32 robots in a 12 m square): GCBF+'s 8 and 32 agents of 0.05 m
  radius in a 4 m square, scaled to our danger radius d = 0.3 m.
- Starts pairwise >= 2d apart, goals pairwise >= 2d apart and >= 2d from every frozen robot (a
  goal on one could never be reached); each goal at least ``min_travel_fraction`` L from its own
  start, so that no robot is done before it meets anyone (L / 4 by default: a uniform pair in a
  square is 0.52 L apart on average, and 17 % of them are closer than L / 4).
- Headings uniform, or (``heading="goal"``) facing the first point of the robot's path.
- Default controllers drawn uniformly per robot and episode from ``controllers``: ``goal``
  (straight for the goal), ``path`` (pure pursuit along ``waypoints`` - 1 random points, then
  the goal) and ``wanderer`` (a ring of ``waypoints`` points, the goal first: a new goal on
  every arrival, until the time limit; lrcam.env). Intermediate and ring points keep 2d from
  every frozen robot and every goal (where arrived robots park).
- Placement is a batched rejection sampler: per robot slot the first of 64 uniform candidates
  that keeps its distances (one ``lax.scan`` over slots), episodes where some slot found none
  drawn again (at most 50 times), and layouts that the square cannot hold are refused up front:
  N discs of radius d may cover at most :data:`~lrcam.scenarios.base.MAX_COVER` of it (a
  density of 1.24 robots/m^2), well below where random placement jams (0.55).

The time limit is the simulator's rule (finish_spec); a wanderer's path counts as its first leg.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import rng
from lrcam.checks import int_in, non_negative_float, number_in
from lrcam.config import SimConfig
from lrcam.controllers import controller_id
from lrcam.scenarios.base import (
    MAX_COVER,
    EpisodeSpec,
    ScenarioConfig,
    finish_spec,
    place_apart,
    random_frozen,
    redraw_failures,
)

PRESETS = {"sparse": 0.056, "dense": 0.22}  # robots per m^2
CONTROLLERS = ("goal", "path", "wanderer")
HEADINGS = ("uniform", "goal")
_CANDIDATES = 64
# Rounds of redrawing an intermediate or ring point that fell near a parking place.
_POINT_ROUNDS = 32


@dataclass(frozen=True)
class RandomConfig(ScenarioConfig):
    """Attributes:
    preset: ``sparse`` or ``dense`` (:data:`PRESETS`), used unless density or side is given.
    density: robots per m^2 (0: the preset's); L = sqrt(N / density).
    side: the square's side L [m] (0: from the density). Not both density and side.
    min_travel_fraction: each goal at least this fraction of L from its start, in [0, 0.5].
    heading: ``uniform`` or ``goal`` (facing the first point of the path).
    controllers: default controllers drawn from, uniformly per robot and episode.
    waypoints: points of a path follower's path (the goal last) and of a wanderer's ring, >= 2.
    """

    num_agents: int = 8
    preset: str = "sparse"
    density: float = 0.0
    side: float = 0.0
    min_travel_fraction: float = 0.25
    heading: str = "uniform"
    controllers: tuple[str, ...] = ("goal",)
    waypoints: int = 3

    def side_length(self) -> float:
        """The square's side L [m]."""
        if self.side:
            return float(self.side)
        density = self.density or PRESETS[self.preset]
        return math.sqrt(self.num_agents / density)


def validate(cfg: RandomConfig, sim: SimConfig) -> None:
    cfg.validate_common()
    if cfg.preset not in PRESETS:
        raise ValueError(f"unknown preset {cfg.preset!r} (known: {', '.join(PRESETS)})")
    density = non_negative_float(cfg.density, "density [robots/m^2]")
    side = non_negative_float(cfg.side, "side [m]")
    if density and side:
        raise ValueError(f"give the density or the side, not both (got density {density:g} "
                         f"robots/m^2 and side {side:g} m)")
    number_in(cfg.min_travel_fraction, "min_travel_fraction", 0.0, 0.5)
    if cfg.heading not in HEADINGS:
        raise ValueError(f"unknown heading {cfg.heading!r} (known: {', '.join(HEADINGS)})")
    if not isinstance(cfg.controllers, tuple) or not cfg.controllers:
        raise ValueError(f"controllers must name at least one of {', '.join(CONTROLLERS)}, "
                         f"got {cfg.controllers!r}")
    for name in cfg.controllers:
        if name not in CONTROLLERS:
            raise ValueError(f"unknown controller {name!r} for the random scenario (known: "
                             f"{', '.join(CONTROLLERS)})")
    int_in(cfg.waypoints, "waypoints", 2, 16)
    n, length, d = cfg.num_agents, cfg.side_length(), sim.danger_radius
    cover = n * math.pi * d * d / (length * length)
    if cover > MAX_COVER:
        top = MAX_COVER / (math.pi * d * d)
        raise ValueError(
            f"{n} robots cannot be placed 2d = {2 * d:g} m apart in a {length:.2f} m square "
            f"({n / length ** 2:.3g} robots/m^2): their discs would cover {cover:.2f} of it, "
            f"more than {MAX_COVER} (at most {top:.2f} robots/m^2)")


def _square(key: Array, shape: tuple[int, ...], side: Array) -> Array:
    """Points uniform in the square [-L/2, L/2]^2, shape + (2,)."""
    return rng.uniform(key, shape + (2,), minval=-side / 2, maxval=side / 2)


def _clear_points(key: Array, shape: tuple[int, ...], side: Array, park: Array,
                  parked: Array, sep: float) -> tuple[Array, Array]:
    """Points uniform in the square [B, N, K, 2], each >= sep from every ``park[b, j]`` with
    ``parked[b, j]``: a point too near is drawn again, all at once, for a bounded number of
    rounds. -> (points, ok [B])."""

    def near(pts: Array) -> Array:
        gap = jnp.linalg.norm(pts[:, :, :, None, :] - park[:, None, None, :, :], axis=-1)
        return jnp.any((gap < sep) & parked[:, None, None, :], axis=-1)

    def body(r: int, pts: Array) -> Array:
        fresh = _square(jax.random.fold_in(key, r), shape, side)
        return jnp.where(near(pts)[..., None], fresh, pts)

    pts = jax.lax.fori_loop(1, _POINT_ROUNDS, body, _square(key, shape, side))
    return pts, ~jnp.any(near(pts), axis=(1, 2))


@partial(jax.jit, static_argnums=(1,))
def _sample_geometry(key: Array, geometry: tuple, side: Array, min_travel: Array,
                     frozen: Array, controller: Array) -> tuple[Array, Array, Array, Array]:
    """(start [B, N, 3], goal [B, N, 2], waypoints [B, N, W, 2], ok [B]) for one draw. The
    side and the least travel are traced: every density of a team size shares one compilation."""
    n, d, w, heading_to_goal, ids = geometry
    b = frozen.shape[0]
    k_s, k_g, k_w, k_h = jax.random.split(key, 4)
    shape = (b, n, _CANDIDATES)
    starts, ok_s = place_apart(_square(k_s, shape, side), 2 * d)
    goals, ok_g = place_apart(_square(k_g, shape, side), 2 * d, starts, min_travel,
                              blocked=frozen)
    ok = ok_s & ok_g
    _, path_id, wanderer_id = ids
    if w == 1:
        waypoints = goals[:, :, None, :]
    else:
        # Where robots stand still: frozen robots, and robots parked at their goals.
        park = jnp.concatenate([starts, goals], axis=1)
        parked = jnp.concatenate([frozen, (controller != wanderer_id) & ~frozen], axis=1)
        extra, ok_w = _clear_points(k_w, (b, n, w - 1), side, park, parked, 2 * d)
        ok &= ok_w
        g = goals[:, :, None, :]
        path = jnp.concatenate([extra, g], axis=2)  # ... then the goal
        ring = jnp.concatenate([g, extra], axis=2)  # the goal first, then round
        still = jnp.broadcast_to(g, (b, n, w, 2))
        kind = controller[..., None, None]
        waypoints = jnp.where(kind == path_id, path, jnp.where(kind == wanderer_id, ring, still))
    first = waypoints[:, :, 0, :]
    if heading_to_goal:
        heading = jnp.arctan2(first[..., 1] - starts[..., 1], first[..., 0] - starts[..., 0])
    else:
        heading = rng.uniform(k_h, (b, n), minval=-jnp.pi, maxval=jnp.pi)
    start = jnp.concatenate([starts, heading[..., None]], axis=-1)
    return start, goals, waypoints, ok


def sample(key: Array, cfg: RandomConfig, sim: SimConfig, num_envs: int) -> EpisodeSpec:
    validate(cfg, sim)
    k_place, k_frozen, k_ctrl = jax.random.split(key, 3)
    n, side = cfg.num_agents, cfg.side_length()
    seed = int(jax.random.randint(k_frozen, (), 0, 2**31 - 1))
    frozen = jnp.asarray(random_frozen(np.random.default_rng(seed), num_envs, n, cfg.num_frozen))
    names = jnp.asarray([controller_id(c) for c in cfg.controllers], jnp.int32)
    controller = names[rng.randint(k_ctrl, (num_envs, n), 0, len(cfg.controllers))]
    moving_kinds = set(cfg.controllers) - {"goal"}
    w = cfg.waypoints if moving_kinds else 1  # goal-reaching only: single-waypoint paths
    ids = tuple(controller_id(c) for c in CONTROLLERS)
    geometry = (n, sim.danger_radius, w, cfg.heading == "goal", ids)
    length, travel = jnp.float32(side), jnp.float32(cfg.min_travel_fraction * side)
    start, goal, waypoints = redraw_failures(
        lambda k: _sample_geometry(k, geometry, length, travel, frozen, controller), k_place,
        f"{n} robots in a {side:.2f} m square", "lower the density")
    return finish_spec(sim, start, goal, controller, frozen, cfg.stop_and_stay,
                       waypoints=waypoints)
