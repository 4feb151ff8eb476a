"""The *warehouse* scenario: a fleet on the aisles of a warehouse floor, path-following robots
on a grid of lanes (the traffic of a sortation or goods-to-person floor; the open floor: the
``shelves`` scenario puts the shelves between the lanes).

The floor is a square of side L = sqrt(N / density) with ``lanes`` east-west lanes and as many
north-south cross-aisles, evenly spaced and ``L / lanes`` apart. Every robot starts on an
east-west lane, facing its first waypoint, and drives along it to a cross-aisle, along the aisle
to its goal's lane and along that lane to its goal (the ``path`` controller: three waypoints, an
L-and-back route as a warehouse router gives it). Starts and goals are at least 2d apart from
each other's (goals from goals and starts from starts), goals at least ``min_travel_fraction`` L
from their start. Robots meet head-on on the lanes and aisles and cross at the intersections.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam.checks import int_in, non_negative_float, number_in
from lrcam.config import SimConfig
from lrcam.controllers import controller_id
from lrcam.obstacles import Obstacles
from lrcam.scenarios.base import (
    EpisodeSpec,
    ScenarioConfig,
    finish_spec,
    place_apart,
    random_frozen,
    redraw_failures,
)

_CANDIDATES = 64


@dataclass(frozen=True)
class WarehouseConfig(ScenarioConfig):
    """Attributes:
    density: robots per m^2 of the floor (L = sqrt(N / density)).
    lanes: east-west lanes (and north-south aisles), >= 2; 0: one every 3 m of the side.
    min_travel_fraction: each goal at least this fraction of L from its start, in [0, 0.5].
    """

    num_agents: int = 64
    density: float = 0.05
    lanes: int = 0
    min_travel_fraction: float = 0.25

    def side_length(self) -> float:
        return math.sqrt(self.num_agents / self.density)

    def lane_count(self) -> int:
        return self.lanes or max(2, round(self.side_length() / 3.0))


def validate(cfg: WarehouseConfig, sim: SimConfig) -> None:
    cfg.validate_common()
    cfg.validate_team()
    if not non_negative_float(cfg.density, "density [robots/m^2]"):
        raise ValueError("density must be positive, got 0")
    int_in(cfg.lanes, "lanes", 0, 10_000)
    if cfg.lanes == 1:
        raise ValueError("a warehouse needs at least 2 lanes (or 0: one every 3 m), got 1")
    number_in(cfg.min_travel_fraction, "min_travel_fraction", 0.0, 0.5)
    # Starts and goals lie on the lanes, at least 2d apart along them.
    room = cfg.lane_count() * cfg.side_length() / (2 * sim.danger_radius)
    if cfg.num_agents > 0.5 * room:
        raise ValueError(f"{cfg.num_agents} robots do not fit on {cfg.lane_count()} lanes of "
                         f"{cfg.side_length():.1f} m at 2d = {2 * sim.danger_radius:g} m apart "
                         "(half of them at most): lower the density or add lanes")


def _lane_points(key: Array, shape: tuple[int, ...], side: float, lanes: int) -> Array:
    """Random points on the east-west lanes [..., 2]."""
    k_x, k_l = jax.random.split(key)
    x = jax.random.uniform(k_x, shape, minval=0.0, maxval=side)
    lane = jax.random.randint(k_l, shape, 0, lanes)
    return jnp.stack([x, (lane + 0.5) * side / lanes], axis=-1)


def sample_geometry(key: Array, n: int, d: float, side: float, lanes: int, travel: float,
                     frozen: Array) -> tuple[Array, Array, Array, Array]:
    """(start [B, N, 3], goal [B, N, 2], waypoints [B, N, 3, 2], ok [B])."""
    k_s, k_g, k_a = jax.random.split(key, 3)
    num_envs = frozen.shape[0]
    shape = (num_envs, n, _CANDIDATES)
    starts, ok_s = place_apart(_lane_points(k_s, shape, side, lanes), 2 * d)
    goals, ok_g = place_apart(_lane_points(k_g, shape, side, lanes), 2 * d, starts, travel,
                              blocked=frozen)
    aisle = (jax.random.randint(k_a, (num_envs, n), 0, lanes) + 0.5) * side / lanes
    corner_1 = jnp.stack([aisle, starts[..., 1]], axis=-1)
    corner_2 = jnp.stack([aisle, goals[..., 1]], axis=-1)
    waypoints = jnp.stack([corner_1, corner_2, goals], axis=2)
    first = corner_1 - starts
    # A start on its aisle already: head for the second corner (or the goal).
    ahead = jnp.where((jnp.abs(first[..., 0]) < 1e-3)[..., None], corner_2 - starts, first)
    heading = jnp.arctan2(ahead[..., 1], ahead[..., 0])
    start = jnp.concatenate([starts, heading[..., None]], axis=-1)
    return start, goals, waypoints, ok_s & ok_g


def sample(key: Array, cfg: WarehouseConfig, sim: SimConfig, num_envs: int,
           obstacles: Obstacles | None = None) -> EpisodeSpec:
    """The warehouse's episodes; ``obstacles``: what stands on its floor (the ``shelves``
    scenario's shelves and wall), none by default."""
    validate(cfg, sim)
    n, side, lanes = cfg.num_agents, cfg.side_length(), cfg.lane_count()
    travel = cfg.min_travel_fraction * side
    k_place, k_frozen = jax.random.split(key)
    seed = int(jax.random.randint(k_frozen, (), 0, 2**31 - 1))
    frozen = jnp.asarray(random_frozen(np.random.default_rng(seed), num_envs, n, cfg.num_frozen))
    start, goal, waypoints = redraw_failures(
        lambda k: sample_geometry(k, n, sim.danger_radius, side, lanes, travel, frozen),
        k_place, f"{n} robots on {lanes} lanes of a {side:.1f} m floor",
        "lower the density or add lanes")
    controller = jnp.full((num_envs, n), controller_id("path"), jnp.int32)
    return finish_spec(sim, start, goal, controller, frozen, cfg.stop_and_stay,
                       waypoints=waypoints, obstacles=obstacles)
