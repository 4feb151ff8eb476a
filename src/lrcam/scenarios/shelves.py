"""The *shelves* scenario: the warehouse fleet (:mod:`lrcam.scenarios.warehouse`: path
followers on a grid of lanes and cross-aisles) with the shelves in place: a solid square block
in every cell between two lanes and two cross-aisles, ``aisle`` metres narrower than the lane
spacing, so each lane runs down the middle of an aisle of that width; and a wall round the
floor, ``WALL_MARGIN_M`` beyond the lanes' ends. The routes stay on the lanes, so robots that
follow them meet each other at the crossings and head-on in the aisles, never a shelf.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from jax import Array

from lrcam import obstacles
from lrcam.checks import number_in
from lrcam.config import SimConfig
from lrcam.scenarios import warehouse
from lrcam.scenarios.base import EpisodeSpec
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
    return warehouse.sample(key, cfg, sim, num_envs,
                            obstacles.stack([cfg.features()] * num_envs))
