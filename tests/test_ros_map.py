"""Static obstacles for the team nodes: the occupancy grid's outline, the map input, the
obstacle file and the control step that keeps robots off them."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

from lrcam import obstacles
from lrcam.config import SimConfig
from lrcam.control import ControlStep
from lrcam.dynamics import unicycle_step
from lrcam.occupancy import grid_segments, occupancy_segments
from lrcam.ros import settings
from lrcam.ros.mapping import MAP_WAIT_S, MapInput
from lrcam.ros.team import TeamFilter

SIM = SimConfig()


def test_the_outline_of_occupied_cells_is_exact_and_merged():
    occ = np.zeros((6, 7), bool)
    occ[1:3, 2:5] = True  # a 3 x 2 block
    occ[4, 0:7] = True  # a wall across the grid, one cell thick
    seg = grid_segments(occ, 0.5, (1.0, 2.0, 0.0))
    assert len(seg) == 4 + 4  # each a rectangle: four merged sides
    # Distances from random points to the outline equal those to the occupied cells (outside).
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(0, 5, 400), rng.uniform(1, 6, 400)]
    cells = np.argwhere(occ)
    lo = np.c_[cells[:, 1], cells[:, 0]] * 0.5 + [1.0, 2.0]
    gap = np.maximum(np.maximum(lo - pts[:, None], pts[:, None] - (lo + 0.5)), 0)
    d_cells = np.min(np.linalg.norm(gap, axis=-1), axis=1)
    got = np.asarray(obstacles.clearance(obstacles.stack([(seg, np.zeros((0, 3)))]),
                                         jnp.asarray(pts[None])))[0]
    outside = d_cells > 0
    np.testing.assert_allclose(got[outside], d_cells[outside], atol=1e-5)


def test_a_rotated_map_origin_turns_the_outline():
    occ = np.zeros((1, 1), bool)
    occ[0, 0] = True
    seg = grid_segments(occ, 1.0, (2.0, 0.0, math.pi / 2))
    corners = {tuple(np.round(p, 6)) for p in seg.reshape(-1, 2)}
    assert corners == {(2.0, 0.0), (2.0, 1.0), (1.0, 1.0), (1.0, 0.0)}


@pytest.mark.parametrize("data, w, h, message", [
    ([0, 100, 0], 2, 2, "map data holds 3 cells, not width x height = 2 x 2"),
    ([0], -1, 1, "map size must be two non-negative integers"),
])
def test_a_malformed_map_is_one_line(data, w, h, message):
    with pytest.raises(ValueError, match=message):
        occupancy_segments(np.asarray(data), w, h, 0.05, (0.0, 0.0, 0.0))


def test_unknown_and_low_cells_are_not_obstacles():
    seg = occupancy_segments(np.asarray([-1, 64, 65, 0]), 4, 1, 1.0, (0.0, 0.0, 0.0))
    assert {tuple(s) for s in seg} >= {(2.0, 0.0, 3.0, 0.0)} and len(seg) == 4


def _map_message(width, height, occupied, resolution=0.05, origin=(0.0, 0.0)):
    OccupancyGrid = pytest.importorskip("nav_msgs.msg").OccupancyGrid  # Debian's ROS 1
    msg = OccupancyGrid()
    msg.info.width, msg.info.height, msg.info.resolution = width, height, resolution
    msg.info.origin.position.x, msg.info.origin.position.y = origin
    msg.info.origin.orientation.w = 1.0
    data = np.zeros(width * height, np.int8)
    data[occupied] = 100
    msg.data = data.tolist()
    return msg


def _drive(team: TeamFilter, pose, steps: int) -> float:
    """Drive robot 0 straight along +x under the team's layer; its largest x."""
    poses = np.array([pose, [-20.0, 20.0, 0.0]], float)
    most = pose[0]
    for _ in range(steps):
        cmd, _, _ = team.control(poses, np.array([[SIM.profile.v_max, 0.0], [0.0, 0.0]]))
        poses = np.asarray(unicycle_step(jnp.asarray(poses), jnp.asarray(cmd[:, 0]),
                                         jnp.asarray(cmd[:, 1]), SIM.dt), float)
        most = max(most, poses[0, 0])
    return most


def test_a_map_message_keeps_a_robot_off_its_wall():
    team = TeamFilter(SIM, ["a", "b"], "lrcam")
    assert _drive(team, (0.0, 0.5, 0.0), 50) > 1.0  # no map: it drives on
    cells = [r * 40 + c for r in range(20) for c in (20, 21)]  # a wall at x = 1 m
    mapper = MapInput(team, "/map", settings.map_threshold(65), start=0.0)
    assert mapper.missing(MAP_WAIT_S / 2) is None
    ok, text = mapper.take(_map_message(40, 20, cells))
    assert ok and text == "map on /map: 40 x 20 cells of 0.05 m, 4 wall segments"
    mapper.join(60)
    assert mapper.missing(100.0) is None  # it came
    assert _drive(team, (0.0, 0.5, 0.0), 50) <= 1.0 - SIM.obstacle_radius + 1e-3
    bad, text = mapper.take(_bad_map())
    assert not bad and "map on /map ignored: map data holds" in text


def _bad_map():
    msg = _map_message(4, 4, [])
    msg.data = [0, 0, 0]
    return msg


def test_a_missing_map_is_said_once():
    mapper = MapInput(TeamFilter(SIM, ["a"], "none"), "/map", 65, start=10.0)
    assert mapper.missing(10.0 + MAP_WAIT_S - 0.1) is None
    text = mapper.missing(10.0 + MAP_WAIT_S + 0.1)
    assert text is not None and text.startswith("no map on /map after 5 s")
    assert mapper.missing(100.0) is None


def test_the_obstacle_file_and_its_errors(tmp_path):
    from lrcam.ros.team import build_team

    f = tmp_path / "room.toml"
    f.write_text("[[obstacle]]\nwall = [[1.0, -1.0], [1.0, 1.0]]\n")
    cfg = settings.finish_team(settings.resolve(settings.TEAM, {
        "robots": "a,b", "obstacles": str(f), "map_topic": "none"}))
    assert cfg["map_topic"] == ""
    team = build_team(cfg)
    assert _drive(team, (0.0, 0.0, 0.0), 50) <= 1.0 - SIM.obstacle_radius + 1e-3
    empty = tmp_path / "empty.toml"
    empty.write_text("time_limit = 3.0\n")
    with pytest.raises(ValueError, match="has no \\[\\[obstacle\\]\\] entries"):
        build_team(dict(cfg, obstacles=str(empty)))
    with pytest.raises(ValueError, match="nowhere.toml. does not exist"):
        build_team(dict(cfg, obstacles=str(tmp_path / "nowhere.toml")))
    for name, value, message in (("map_topic", "/bad topic", "not a legal ROS topic name"),
                                 ("map_threshold", "0", "map_threshold")):
        with pytest.raises(ValueError, match=message):
            settings.resolve(settings.TEAM, {"robots": "a", name: value})


def test_control_step_obstacles_compile_once_per_capacity():
    step = ControlStep(SIM, policy="hj-pairwise", num_robots=2)
    step.set_obstacles([[1.0, -1.0, 1.0, 1.0]])
    assert step.spec.obstacles.segments.shape == (1, 16, 4)
    step.set_obstacles(np.tile([[1.0, -1.0, 1.0, 1.0]], (17, 1)))
    assert step.spec.obstacles.segments.shape == (1, 32, 4)
    with pytest.raises(ValueError, match="obstacle segments must be finite"):
        step.set_obstacles([[0.0, 0.0, math.nan, 1.0]])
    step.set_obstacles()
    assert step.spec.obstacles.num_features == 0
