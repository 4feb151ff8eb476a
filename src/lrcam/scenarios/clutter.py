"""The *clutter* scenario: robots in a walled square among random rectangles, the obstacles of
GCBF+'s environments (solid rectangles of random size, position and orientation, drawn anew
for every episode). ``rectangles`` of them, sides uniform in [min_size, max_size], centres
uniform in the square, rotations uniform; starts and goals anywhere in the free space
(:mod:`lrcam.scenarios.indoor`). Rectangles may overlap and may cut off a pocket of the
square: a start or goal there has no path, and that episode is drawn again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from jax import Array

from lrcam.checks import int_in, number_in, positive_float
from lrcam.config import SimConfig
from lrcam.scenarios.base import EpisodeSpec
from lrcam.scenarios.indoor import IndoorConfig, box_walls, rectangle, sample_indoor


@dataclass(frozen=True)
class ClutterConfig(IndoorConfig):
    """Attributes: side: the square's side [m]; rectangles: how many; min_size, max_size:
    the range of their sides [m]."""

    num_agents: int = 8
    side: float = 6.0
    rectangles: int = 8
    min_size: float = 0.3
    max_size: float = 1.0
    min_travel: float = 2.0


def validate(cfg: ClutterConfig, sim: SimConfig) -> None:
    cfg.validate_indoor()
    positive_float(cfg.side, "side [m]")
    int_in(cfg.rectangles, "rectangles", 0, 1000)
    positive_float(cfg.min_size, "min_size [m]")
    number_in(cfg.max_size, "max_size [m]", cfg.min_size, cfg.side / 2)


def sample(key: Array, cfg: ClutterConfig, sim: SimConfig, num_envs: int) -> EpisodeSpec:
    validate(cfg, sim)
    s = cfg.side / 2

    def features(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        k = cfg.rectangles
        size = rng.uniform(cfg.min_size, cfg.max_size, (k, 2))
        centre = rng.uniform(-s, s, (k, 2))
        angle = rng.uniform(0, math.pi, k)
        parts = [box_walls(-s, -s, s, s)] + [
            rectangle(centre[i, 0], centre[i, 1], size[i, 0], size[i, 1], angle[i])
            for i in range(k)]
        return np.concatenate(parts), np.zeros((0, 3))

    box = np.tile([-s, -s, s, s], (cfg.num_agents, 1))
    return sample_indoor(key, cfg, sim, num_envs, features, box, box,
                         f"a {cfg.side:g} m square with {cfg.rectangles} rectangles")
