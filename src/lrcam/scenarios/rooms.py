"""Two rooms and the way between them: the *corridor* scenario (two square rooms joined by a
corridor) and the *doorway* scenario (two rooms sharing a wall with a door in it). Two groups
swap rooms: the even-numbered robots start in the west room and have their goals in the east
one, the odd-numbered the other way round, so the groups meet head-on in the corridor or the
door (the symmetric meetings walls make common). Starts and goals are drawn in the free space
of their rooms (:mod:`lrcam.scenarios.indoor`), at least ``mouth`` from the wall the passage
opens in: a robot parked in the mouth of the corridor or the door would close it to the other
group for ever (it stays on its goal), a layout no layer can solve and no one would set up.

The west room spans x in [-l/2 - s, -l/2], y in [-s/2, s/2] (s the room's side, l the
corridor's length; the doorway's l is 0), the east room mirrors it, and the corridor (width w)
or door (width w) is centred on y = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from jax import Array

from lrcam import obstacles
from lrcam.checks import number_in, positive_float
from lrcam.config import SimConfig
from lrcam.scenarios.base import EpisodeSpec
from lrcam.scenarios.indoor import IndoorConfig, place_clearance, sample_indoor


@dataclass(frozen=True)
class CorridorConfig(IndoorConfig):
    """Attributes: room: the rooms' side [m]; length, width: the corridor's [m]; mouth: starts
    and goals keep this far from the wall the passage opens in [m] (2d: room to pass a robot
    parked there)."""

    num_agents: int = 8
    room: float = 3.0
    length: float = 3.0
    width: float = 1.2
    min_travel: float = 2.0
    mouth: float = 0.6

    def passage(self) -> tuple[float, float]:
        return self.length, self.width


@dataclass(frozen=True)
class DoorwayConfig(IndoorConfig):
    """Attributes: room: the rooms' side [m]; door: the door's width [m]; mouth: starts and
    goals keep this far from the wall with the door [m] (2d: room to pass a robot parked
    there)."""

    num_agents: int = 8
    room: float = 3.0
    door: float = 0.9
    min_travel: float = 1.5
    mouth: float = 0.6

    def passage(self) -> tuple[float, float]:
        return 0.0, self.door


def walls(room: float, length: float, width: float) -> np.ndarray:
    """The walls [S, 4] of the two rooms and the passage between them."""
    h, a, s = width / 2, length / 2, room / 2
    west = np.array([[-a, h], [-a, s], [-a - room, s], [-a - room, -s], [-a, -s], [-a, -h]])
    parts = [obstacles.polyline_segments(west), obstacles.polyline_segments(west * [-1, 1])]
    if length > 0:
        parts.append(np.array([[-a, h, a, h], [-a, -h, a, -h]]))
    return np.concatenate(parts)


def validate(cfg: CorridorConfig | DoorwayConfig, sim: SimConfig) -> None:
    cfg.validate_indoor()
    positive_float(cfg.room, "room [m]")
    number_in(cfg.mouth, "mouth [m]", 0.0, cfg.room / 2)
    length, width = cfg.passage()
    if isinstance(cfg, CorridorConfig):
        positive_float(length, "length [m]")
    # The planner needs a free band for robot centres: the passage's width less its clearance
    # on both sides.
    number_in(width, "width of the passage [m]", 2 * place_clearance(sim), cfg.room,
              lo_open=True)


def sample(key: Array, cfg: CorridorConfig | DoorwayConfig, sim: SimConfig,
           num_envs: int) -> EpisodeSpec:
    validate(cfg, sim)
    length, width = cfg.passage()
    n, a, s = cfg.num_agents, length / 2, cfg.room / 2
    west = np.array([-a - cfg.room, -s, -a - cfg.mouth, s])
    east = np.array([a + cfg.mouth, -s, a + cfg.room, s])
    even = (np.arange(n) % 2 == 0)[:, None]
    seg = walls(cfg.room, length, width)
    what = f"two {cfg.room:g} m rooms"
    return sample_indoor(key, cfg, sim, num_envs, lambda _: (seg, np.zeros((0, 3))),
                         np.where(even, west, east), np.where(even, east, west), what)
