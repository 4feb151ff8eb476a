"""Static obstacles in scenes: the loader, the geometry and the simulator's collisions."""

from __future__ import annotations

import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lrcam import env, evaluation, obstacles, policies
from lrcam.cli import main
from lrcam.config import SimConfig
from lrcam.controllers import controller_id
from lrcam.metrics import summarise
from lrcam.scenarios import custom

SIM = SimConfig()

ROBOT = """
[[robot]]
start = [-1.5, 0.0, 0.0]
goal = [1.5, 0.0]
"""
# The same robot told to drive straight through (a path robot: no planned way round).
STRAIGHT = """
[[robot]]
start = [-1.5, 0.0, 0.0]
controller = "path"
waypoints = [[1.5, 0.0]]
"""


def _scene(tmp_path, body: str, robots: str = ROBOT) -> str:
    p = tmp_path / "scene.toml"
    p.write_text(robots + textwrap.dedent(body))
    return str(p)


def _run(spec, steps: int):
    """The final state after ``steps`` steps (or the episode's end) under the default
    controllers (one compiled scan)."""
    spec = spec._replace(time_limit=jnp.minimum(spec.time_limit, steps * SIM.dt))
    state, _ = evaluation.run_policy(policies.make_policy("none", SIM), SIM, spec,
                                     jax.random.key(0))
    return state


def test_a_scene_file_holds_circles_polygons_and_walls(tmp_path):
    path = _scene(tmp_path, """
        [[obstacle]]
        circle = [0.0, 2.0, 0.3]
        [[obstacle]]
        polygon = [[2, 2], [3, 2], [3, 3], [2, 3]]
        [[obstacle]]
        wall = [[-3, -2], [0, -2], [0, -3]]
        """)
    lay = custom.load_layout(path)
    assert [o.kind for o in lay.obstacles] == ["circle", "polygon", "wall"]
    seg, circ = lay.features()
    assert seg.shape == (4 + 2, 4) and circ.shape == (1, 3)
    spec = custom.sample(jax.random.key(0), custom.CustomConfig(path=path), SIM, 3)
    assert spec.obstacles.num_features == 7
    got_seg, got_circ = obstacles.real(spec.obstacles, 2)
    np.testing.assert_allclose(got_seg, seg, atol=1e-6)
    np.testing.assert_allclose(got_circ, circ, atol=1e-6)


@pytest.mark.parametrize("body, message", [
    ("[[obstacle]]\ncircle = [0, 2, 0.3]\nwall = [[0, 0], [1, 0]]",
     "obstacle 0 must hold exactly one of circle, polygon or wall, got keys ['circle', 'wall']"),
    ("[[obstacle]]\nbox = [0, 2, 0.3]", "obstacle 0 must hold exactly one of"),
    ("[[obstacle]]\ncircle = [0, 2, 0]", "obstacle 0: circle radius must be positive, got 0"),
    ("[[obstacle]]\ncircle = [0, 2]", "obstacle 0: circle must be a list of 3 finite numbers"),
    ("[[obstacle]]\npolygon = [[0, 2], [1, 2]]",
     "obstacle 0: polygon must be a list of at least 3 [x, y] points"),
    ("[[obstacle]]\npolygon = [[0, 2], [1, 2], [2, 2]]",
     "obstacle 0: polygon has no area (its points lie on a line)"),
    ("[[obstacle]]\nwall = [[0, 2], [0, 2]]", "obstacle 0: wall has no length"),
    ("[[obstacle]]\nwall = [[0, 2], [0, true]]", "obstacle 0: wall point must be a list of 2"),
    ("[[obstacle]]\nwall = [[0, 2], [0, nan]]", "obstacle 0: wall point must be a list of 2"),
    ("[[obstacle]]\ncircle = [0, 3, 1]\n[[obstacle]]\nwall = [[-1.6, -1], [-1.6, 1]]",
     "robot 0's start is 0.100 m from obstacle 1 (wall)"),
    ("[[obstacle]]\nwall = [[1.4, -1], [1.4, 1]]",
     "robot 0's goal is 0.100 m from obstacle 0 (wall), closer than d/2 = 0.15 m"),
    ("[[obstacle]]\npolygon = [[1, -1], [2, -1], [2, 1], [1, 1]]",
     "robot 0's goal is inside obstacle 0 (polygon)"),
    ("[[obstacle]]\ncircle = [-1.5, 0.2, 0.1]", "robot 0's start is 0.100 m from obstacle 0"),
])
def test_a_bad_obstacle_is_one_line_naming_it(tmp_path, body, message):
    path = _scene(tmp_path, body)
    with pytest.raises(ValueError) as err:
        custom.validate(custom.CustomConfig(path=path), SIM)
    assert message in str(err.value) and "\n" not in str(err.value)
    assert main(["simulate", "--scenario", "custom", "--scenario-file", path]) == 2


def test_a_frozen_robot_may_stand_by_a_wall(tmp_path):
    robots = ROBOT + "[[robot]]\nstart = [0.0, 1.05, 0.0]\nfrozen = true\n"
    path = _scene(tmp_path, "[[obstacle]]\nwall = [[-1, 1.1], [1, 1.1]]", robots)
    custom.validate(custom.CustomConfig(path=path), SIM)


def test_clearance_matches_dense_sampling_of_the_features():
    rng = np.random.default_rng(0)
    seg = rng.uniform(-2, 2, (5, 4))
    circ = np.c_[rng.uniform(-2, 2, (3, 2)), rng.uniform(0.1, 0.5, 3)]
    obs = obstacles.stack([(seg, circ)])
    xy = rng.uniform(-3, 3, (1, 200, 2))
    got = np.asarray(obstacles.clearance(obs, jnp.asarray(xy)))[0]
    t = np.linspace(0, 1, 20001)
    a, b = seg[:, None, :2], seg[:, None, 2:]
    pts = (a + t[None, :, None] * (b - a)).reshape(-1, 2)
    d_seg = np.min(np.linalg.norm(xy[0, :, None] - pts[None], axis=-1), axis=1)
    d_circ = np.min(np.linalg.norm(xy[0, :, None] - circ[None, :, :2], axis=-1) - circ[:, 2],
                    axis=1)
    np.testing.assert_allclose(got, np.minimum(d_seg, d_circ), atol=2e-4)


def test_inside_polygon_of_a_non_convex_u():
    u = np.array([[0, 0], [3, 0], [3, 3], [2, 3], [2, 1], [1, 1], [1, 3], [0, 3]], float)
    pts = np.array([[0.5, 2.0], [1.5, 2.0], [2.5, 2.0], [1.5, 0.5], [-1, 1], [4, 1]])
    np.testing.assert_array_equal(obstacles.inside_polygon(pts, u),
                                  [True, False, True, True, False, False])


def test_a_robot_driving_into_a_wall_stops_at_it_and_counts_as_an_obstacle_collision(tmp_path):
    robots = STRAIGHT + """
[[robot]]
start = [-1.5, 3.0, 0.0]
goal = [1.5, 3.0]
[[robot]]
start = [1.5, 3.0, 3.14159]
goal = [-1.5, 3.0]
"""
    path = _scene(tmp_path, "[[obstacle]]\nwall = [[0, -1], [0, 1]]", robots)
    spec = custom.sample(jax.random.key(0), custom.CustomConfig(path=path), SIM, 2)
    state = _run(spec, 120)
    status = np.asarray(state.status)
    assert (status == env.COLLIDED).all()  # the wall, and the head-on pair
    np.testing.assert_array_equal(np.asarray(state.stats.hit_obstacle),
                                  [[True, False, False]] * 2)
    x = float(state.pose[0, 0, 0])  # stopped where it first came within d/2
    step = SIM.profile.v_max * SIM.dt
    assert -SIM.obstacle_radius <= x < -SIM.obstacle_radius + step
    s = summarise(spec, state)
    assert s.collision_rate == 1.0 and s.obstacle_collision_rate == pytest.approx(1 / 3)
    assert s.min_clearance_m == pytest.approx(-x, abs=1e-5)


def test_a_robot_cannot_enter_a_polygon(tmp_path):
    path = _scene(tmp_path, "[[obstacle]]\npolygon = [[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], "
                            "[-0.5, 0.5]]", STRAIGHT)
    spec = custom.sample(jax.random.key(0), custom.CustomConfig(path=path), SIM, 1)
    state = _run(spec, 100)
    assert int(state.status[0, 0]) == env.COLLIDED and bool(state.stats.hit_obstacle[0, 0])
    assert float(state.pose[0, 0, 0]) < -0.5


def test_open_floor_has_no_obstacle_features():
    from lrcam import scenarios
    spec = scenarios.sample(jax.random.key(0), scenarios.make_config("difficult", num_agents=4),
                            SIM, 2)
    assert spec.obstacles.num_features == 0
    state = _run(spec, 5)
    assert np.isinf(np.asarray(state.stats.min_clearance)).all()


def test_a_step_longer_than_the_obstacle_radius_is_refused(tmp_path):
    path = _scene(tmp_path, "[[obstacle]]\ncircle = [0, 2, 0.3]")
    with pytest.raises(ValueError, match="a robot moves 0.176 m per control period, not less "
                                         "than the obstacle radius 0.15 m"):
        custom.sample(jax.random.key(0), custom.CustomConfig(path=path), SimConfig(dt=0.8), 1)


def test_a_goal_robot_goes_round_the_wall_on_its_planned_path(tmp_path):
    """A goal robot in a scene with obstacles follows the planned path: round the wall's end,
    never within d/2 of it, and reaches its goal (no safety layer)."""
    path = _scene(tmp_path, "[[obstacle]]\nwall = [[0, -1], [0, 1]]")
    spec = custom.sample(jax.random.key(0), custom.CustomConfig(path=path), SIM, 1)
    assert int(spec.controller[0, 0]) == controller_id("planned")
    state = _run(spec, 400)
    assert int(state.status[0, 0]) == env.REACHED
    assert float(state.stats.min_clearance[0]) >= SIM.obstacle_radius


@pytest.mark.parametrize("name", ["corridor", "doorway"])
def test_the_two_rooms_swap_groups_and_nobody_starts_or_parks_in_the_passage(name):
    """Even robots start in the west room and park in the east one, odd ones the other way;
    every start and goal keeps the planner's clearance from the walls and ``mouth`` from the
    wall the passage opens in (a robot parked in its mouth would close it for good)."""
    from lrcam import scenarios
    from lrcam.scenarios.indoor import place_clearance

    cfg = scenarios.make_config(name)
    spec = scenarios.sample(jax.random.key(3), cfg, SIM, 16)
    length = cfg.length if name == "corridor" else 0.0
    start, goal = np.asarray(spec.start[..., :2]), np.asarray(spec.goal)
    west = np.arange(cfg.num_agents) % 2 == 0
    for xy, side in ((start, np.where(west, -1, 1)), (goal, np.where(west, 1, -1))):
        assert np.all(np.sign(xy[..., 0]) == side)
        assert np.abs(xy[..., 0]).min() >= length / 2 + cfg.mouth - 1e-6
        assert np.asarray(obstacles.clearance(spec.obstacles, jnp.asarray(xy))).min() >= (
            place_clearance(SIM) - 1e-5)
    with pytest.raises(ValueError, match=r"mouth \[m\] must be a number in \[0, 1.5\], got 2"):
        scenarios.sample(jax.random.key(3), scenarios.make_config(name, mouth=2), SIM, 1)
