"""The *pillars* scenario: robots crossing a room with a field of pillars, after the TurtleBot3
Gazebo world (turtlebot3_world: 9 pillars of radius 0.15 m on a 3 x 3 grid 1.1 m apart, inside
a wall). Here the wall is a square room of side ``room``, the grid ``rows`` x ``rows`` pillars
``spacing`` apart, centred; starts and goals anywhere in the room's free space
(:mod:`lrcam.scenarios.indoor`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from jax import Array

from lrcam.checks import int_in, positive_float
from lrcam.config import SimConfig
from lrcam.scenarios.base import EpisodeSpec
from lrcam.scenarios.indoor import IndoorConfig, box_walls, place_clearance, sample_indoor


@dataclass(frozen=True)
class PillarsConfig(IndoorConfig):
    """Attributes: room: the room's side [m]; rows: pillars per row and column; spacing:
    between pillar centres [m]; pillar: the pillars' radius [m]."""

    num_agents: int = 6
    room: float = 4.4
    rows: int = 3
    spacing: float = 1.1
    pillar: float = 0.15
    min_travel: float = 1.5

    def features(self) -> tuple[np.ndarray, np.ndarray]:
        s = self.room / 2
        c = (np.arange(self.rows) - (self.rows - 1) / 2) * self.spacing
        x, y = np.meshgrid(c, c)
        circles = np.stack([x.ravel(), y.ravel(), np.full(x.size, self.pillar)], axis=1)
        return box_walls(-s, -s, s, s), circles


def validate(cfg: PillarsConfig, sim: SimConfig) -> None:
    cfg.validate_indoor()
    for name in ("room", "spacing", "pillar"):
        positive_float(getattr(cfg, name), f"{name} [m]")
    int_in(cfg.rows, "rows", 1, 100)
    extent = (cfg.rows - 1) * cfg.spacing / 2 + cfg.pillar + 2 * place_clearance(sim)
    if extent > cfg.room / 2:
        raise ValueError(f"{cfg.rows} x {cfg.rows} pillars {cfg.spacing:g} m apart leave no way "
                         f"round them in a {cfg.room:g} m room: enlarge room")


def sample(key: Array, cfg: PillarsConfig, sim: SimConfig, num_envs: int) -> EpisodeSpec:
    validate(cfg, sim)
    s = cfg.room / 2
    box = np.tile([-s, -s, s, s], (cfg.num_agents, 1))
    feats = cfg.features()
    return sample_indoor(key, cfg, sim, num_envs, lambda _: feats, box, box,
                         f"a {cfg.room:g} m room with {cfg.rows ** 2} pillars")
