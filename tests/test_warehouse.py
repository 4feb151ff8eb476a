"""The warehouse scenario (issue 37's fleet floor): robots on lanes with lane-and-aisle paths,
apart as asked, at fleet size too; its one-line refusals."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

from lrcam import scenarios
from lrcam.cli import main
from lrcam.config import SimConfig
from lrcam.controllers import controller_id

SIM = SimConfig()


@pytest.mark.parametrize("n, density, frozen", [(64, 0.05, 0), (1024, 0.05, 10), (40, 0.2, 3)])
def test_robots_start_and_end_on_lanes_and_drive_lane_aisle_lane(n, density, frozen):
    cfg = scenarios.make_config("warehouse", num_agents=n, density=density, num_frozen=frozen)
    spec = scenarios.sample(jax.random.key(2), cfg, SIM, 2)
    side, lanes = cfg.side_length(), cfg.lane_count()
    assert side == pytest.approx(math.sqrt(n / density)) and lanes == max(2, round(side / 3))
    rows = (np.arange(lanes) + 0.5) * side / lanes
    start, goal = np.asarray(spec.start), np.asarray(spec.goal)
    way = np.asarray(spec.waypoints)
    for pts in (start[..., 1], goal[..., 1]):  # on an east-west lane, inside the floor
        assert np.abs(pts[..., None] - rows).min(-1).max() < 1e-4
    assert (start[..., 0] >= 0).all() and (start[..., 0] <= side).all()
    # lane -> aisle -> the goal's lane -> the goal
    assert np.allclose(way[:, :, 0, 1], start[..., 1]) and np.allclose(way[:, :, 2], goal)
    assert np.allclose(way[:, :, 0, 0], way[:, :, 1, 0]) and np.allclose(way[:, :, 1, 1],
                                                                        goal[..., 1])
    assert np.abs(way[:, :, 0, 0][..., None] - rows).min(-1).max() < 1e-4  # an aisle
    assert (np.asarray(spec.controller) == controller_id("path")).all()
    assert (np.asarray(spec.frozen).sum(-1) == frozen).all()
    for e in range(2):
        for pts in (start[e, :, :2], goal[e]):
            dist = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(n) * 1e9
            assert dist.min() >= 2 * SIM.danger_radius - 1e-5
    travel = np.linalg.norm(goal - start[..., :2], axis=-1)
    assert travel.min() >= cfg.min_travel_fraction * side - 1e-4
    # Facing the first waypoint (or the second where the start is on its aisle already).
    ahead = np.where((np.abs(way[:, :, 0, 0] - start[..., 0]) < 1e-3)[..., None],
                     way[:, :, 1] - start[..., :2], way[:, :, 0] - start[..., :2])
    heading = np.arctan2(ahead[..., 1], ahead[..., 0])
    assert np.allclose(np.cos(heading - start[..., 2]), 1.0, atol=1e-5)


@pytest.mark.parametrize("options, message", [
    ({"num_agents": 500, "density": 2.0}, "500 robots do not fit on"),
    ({"lanes": 1}, "at least 2 lanes"),
    ({"density": 0.0}, "density must be positive"),
    ({"min_travel_fraction": 0.9}, "min_travel_fraction"),
])
def test_bad_warehouse_settings_are_one_line(options, message):
    with pytest.raises(ValueError, match=message):
        scenarios.validate(scenarios.make_config("warehouse", **options), SIM)


def test_the_cli_takes_the_warehouse_and_its_flags(capsys):
    assert main(["simulate", "--scenario", "warehouse", "--agents", "12", "--lanes", "3",
                 "--density", "0.1", "--policy", "none"]) == 0
    assert "success" in capsys.readouterr().out
    assert main(["simulate", "--scenario", "difficult", "--lanes", "3"]) == 2
    assert "--lanes applies to the warehouse and shelves scenarios, not 'difficult'" in \
        capsys.readouterr().err
