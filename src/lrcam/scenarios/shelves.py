"""The *shelves* scenario: the warehouse fleet (:mod:`lrcam.scenarios.warehouse`: path
followers on a grid of lanes and cross-aisles) with the shelves in place: a solid square block
in every cell between two lanes and two cross-aisles, ``aisle`` metres narrower than the lane
spacing, so each lane runs down the middle of an aisle of that width; and a wall round the
floor, ``WALL_MARGIN_M`` beyond the lanes' ends. The routes stay on the lanes, so robots that
follow them meet each other at the crossings and head-on in the aisles, never a shelf.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import obstacles
from lrcam.checks import number_in
from lrcam.config import SimConfig
from lrcam.controllers import controller_id
from lrcam.scenarios import warehouse
from lrcam.scenarios.base import EpisodeSpec, finish_spec, random_frozen, redraw_failures
from lrcam.scenarios.indoor import box_walls, place_clearance, rectangle

# The floor's wall stands this far beyond the lanes' ends [m].
WALL_MARGIN_M = 0.6


@dataclass(frozen=True)
class ShelvesConfig(warehouse.WarehouseConfig):
    """Attributes (beside the warehouse's): aisle: the aisles' width between shelves [m]."""

    num_agents: int = 16
    density: float = 0.08
    aisle: float = 1.2

    def features(self) -> tuple[np.ndarray, np.ndarray]:
        side, lanes = self.side_length(), self.lane_count()
        c = side / lanes
        block = c - self.aisle
        centres = np.arange(1, lanes) * c
        shelves = [rectangle(x, y, block, block) for x in centres for y in centres]
        m = WALL_MARGIN_M
        return np.concatenate([box_walls(-m, -m, side + m, side + m), *shelves]), np.zeros((0, 3))


def validate(cfg: ShelvesConfig, sim: SimConfig) -> None:
    warehouse.validate(cfg, sim)
    c = cfg.side_length() / cfg.lane_count()
    number_in(cfg.aisle, "aisle [m]", 2 * place_clearance(sim), c, lo_open=True)


def sample(key: Array, cfg: ShelvesConfig, sim: SimConfig, num_envs: int) -> EpisodeSpec:
    validate(cfg, sim)
    n, side, lanes = cfg.num_agents, cfg.side_length(), cfg.lane_count()
    travel = cfg.min_travel_fraction * side
    k_place, k_frozen = jax.random.split(key)
    seed = int(jax.random.randint(k_frozen, (), 0, 2**31 - 1))
    frozen = jnp.asarray(random_frozen(np.random.default_rng(seed), num_envs, n, cfg.num_frozen))
    start, goal, waypoints = redraw_failures(
        lambda k: warehouse.sample_geometry(k, n, sim.danger_radius, side, lanes, travel, frozen),
        k_place, f"{n} robots on {lanes} lanes of a {side:.1f} m floor",
        "lower the density or add lanes")
    controller = jnp.full((num_envs, n), controller_id("path"), jnp.int32)
    obs = obstacles.stack([cfg.features()] * num_envs)
    return finish_spec(sim, start, goal, controller, frozen, cfg.stop_and_stay,
                       waypoints=waypoints, obstacles=obs)
