"""Scenario validity, reproducibility and bad input."""

import math

import jax
import numpy as np
import pytest

from lrcam import scenarios
from lrcam.config import RobotProfile, SimConfig, load_profile
from lrcam.scenarios.custom import load_layout

SIM = SimConfig()
D = SIM.danger_radius


def pair_min(xy):
    diff = xy[:, :, None, :] - xy[:, None, :, :]
    dist = np.sqrt((diff**2).sum(-1))
    n = xy.shape[1]
    return np.min(dist + np.eye(n) * 1e9, axis=(1, 2))


@pytest.mark.parametrize("n", [2, 3, 6, 8, 12])
def test_difficult_starts_on_the_circle_goals_antipodal_paths_cross_the_centre(n):
    r = max(1.7, D / math.sin(math.pi / n))
    cfg = scenarios.make_config("difficult", num_agents=n, radius=r)
    spec = scenarios.sample(jax.random.key(1), cfg, SIM, 200)
    start = np.asarray(spec.start)
    goal = np.asarray(spec.goal)
    rho = np.linalg.norm(start[..., :2], axis=-1)
    assert np.all(np.abs(rho - r) <= 0.1 + 1e-5)
    assert np.allclose(goal, -start[..., :2], atol=1e-6)
    # The straight start-goal segment passes through the origin.
    cross = start[..., 0] * goal[..., 1] - start[..., 1] * goal[..., 0]
    assert np.allclose(cross, 0, atol=1e-5)
    # Headings point at the centre within 10 degrees.
    to_centre = np.arctan2(-start[..., 1], -start[..., 0])
    err = np.abs(np.remainder(start[..., 2] - to_centre + np.pi, 2 * np.pi) - np.pi)
    assert np.all(err <= math.radians(10) + 1e-5)
    assert np.all(pair_min(start[..., :2]) >= D)  # nominally 2d apart, perturbed by <= d/2 each
    # Evenly spaced: angular gaps between neighbours close to 2 pi / n.
    ang = np.sort(np.arctan2(start[..., 1], start[..., 0]), axis=1)
    gaps = np.diff(np.concatenate([ang, ang[:, :1] + 2 * np.pi], axis=1), axis=1)
    assert np.all(np.abs(gaps - 2 * np.pi / n) < 2 * math.asin(0.1 / r) + 1e-4)


@pytest.mark.parametrize(("angle", "jitter"), [(90.0, 0.0), (150.0, 0.0), (105.0, 75.0)])
def test_crossing_paths_meet_at_the_angle_near_the_centre(angle, jitter):
    cfg = scenarios.make_config("crossing", angle_deg=angle, angle_jitter_deg=jitter)
    spec = scenarios.sample(jax.random.key(3), cfg, SIM, 400)
    start, goal = np.asarray(spec.start), np.asarray(spec.goal)
    path = goal - start[..., :2]  # [B, 2, 2]
    heading = np.arctan2(path[..., 1], path[..., 0])
    between = np.degrees(np.abs(np.remainder(heading[:, 1] - heading[:, 0] + np.pi, 2 * np.pi)
                                - np.pi))
    assert np.all(between >= angle - jitter - 1e-3) and np.all(between <= angle + jitter + 1e-3)
    if jitter:  # drawn over the whole range, not stuck at its middle
        assert between.min() < angle - 0.8 * jitter and between.max() > angle + 0.8 * jitter
    # Both segments pass through one point (the crossing), within 0.1 m of the origin; each
    # start lies arm +- jitter before it and each goal exactly arm beyond it.
    a, b = start[:, 0, :2], start[:, 1, :2]
    u, v = path[:, 0], path[:, 1]
    cross = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    t = ((b - a)[:, 0] * v[:, 1] - (b - a)[:, 1] * v[:, 0]) / cross
    meet = a + t[:, None] * u
    assert np.all(np.linalg.norm(meet, axis=-1) <= 0.1 + 1e-4)
    to_start = np.linalg.norm(start[..., :2] - meet[:, None], axis=-1)
    to_goal = np.linalg.norm(goal - meet[:, None], axis=-1)
    assert np.all(np.abs(to_start - 1.7) <= 0.15 + 1e-4)
    assert np.allclose(to_goal, 1.7, atol=1e-4)
    assert np.all(pair_min(start[..., :2]) >= 2 * D)
    err = np.abs(np.remainder(start[..., 2] - heading + np.pi, 2 * np.pi) - np.pi)
    assert np.all(err <= math.radians(5) + 1e-5)


@pytest.mark.parametrize(("options", "match"), [
    ({"num_agents": 3}, "crossing scenario has 2 robots"),
    ({"angle_deg": 0.0}, "crossing angle must be in"),
    ({"angle_deg": 100.0, "angle_jitter_deg": 90.0}, "jitter must keep the angle"),
    ({"angle_deg": 10.0}, "under 2d"),
])
def test_crossing_bad_options_are_named(options, match):
    cfg = scenarios.make_config("crossing", **options)
    with pytest.raises(ValueError, match=match):
        scenarios.sample(jax.random.key(0), cfg, SIM, 2)


def test_moderate_points_in_the_annulus_and_apart():
    cfg = scenarios.make_config("moderate", num_agents=6)
    spec = scenarios.sample(jax.random.key(2), cfg, SIM, 300)
    start, goal = np.asarray(spec.start), np.asarray(spec.goal)
    for xy in (start[..., :2], goal):
        rho = np.linalg.norm(xy, axis=-1)
        assert np.all((rho >= 1.0 - 1e-5) & (rho <= 2.0 + 1e-5))
        assert np.all(pair_min(xy) >= 2 * D - 1e-5)
    assert np.all(np.linalg.norm(goal - start[..., :2], axis=-1) >= 0.5 - 1e-5)
    # Uniform in area: about a third of the points inside rho < sqrt(2) (area 1 of 3 pi).
    inner = np.mean(np.linalg.norm(start[..., :2], axis=-1) < math.sqrt(2))
    assert inner == pytest.approx(1 / 3, abs=0.05)


@pytest.mark.parametrize("name", ["difficult", "moderate"])
def test_same_seed_same_scenario_other_seed_other_scenario(name):
    cfg = scenarios.make_config(name, num_agents=5, num_frozen=2)
    a = scenarios.sample(jax.random.key(7), cfg, SIM, 20)
    b = scenarios.sample(jax.random.key(7), cfg, SIM, 20)
    c = scenarios.sample(jax.random.key(8), cfg, SIM, 20)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        assert np.array_equal(np.asarray(x), np.asarray(y))
    assert not np.allclose(np.asarray(a.start), np.asarray(c.start))
    assert np.all(np.asarray(a.frozen).sum(1) == 2)
    assert not np.array_equal(np.asarray(a.frozen), np.asarray(c.frozen))


def test_stop_and_stay_option_reaches_the_spec():
    cfg = scenarios.make_config("difficult", num_agents=3, stop_and_stay=False)
    spec = scenarios.sample(jax.random.key(0), cfg, SIM, 4)
    assert not np.any(np.asarray(spec.stop_and_stay))


CUSTOM = """
time_limit = 30.0
[[robot]]
start = [-1.5, 0.0, 0.0]
goal = [1.5, 0.0]
[[robot]]
start = [1.5, 0.5, 3.14159]
controller = "path"
waypoints = [[0.0, 0.5], [-1.5, 0.5]]
[[robot]]
start = [0.0, 1.5, -1.5708]
frozen = true
"""


def test_custom_scenario_from_toml(tmp_path):
    f = tmp_path / "scene.toml"
    f.write_text(CUSTOM)
    cfg = scenarios.make_config("custom", path=str(f))
    spec = scenarios.sample(jax.random.key(0), cfg, SIM, 2)
    assert spec.start.shape == (2, 3, 3)
    assert np.allclose(np.asarray(spec.goal[0]), [[1.5, 0], [-1.5, 0.5], [0, 1.5]])
    assert np.asarray(spec.frozen[0]).tolist() == [False, False, True]
    assert np.asarray(spec.controller[0]).tolist() == [0, 1, 0]
    assert np.allclose(np.asarray(spec.time_limit), 30.0)
    assert np.allclose(np.asarray(spec.waypoints[0, 1]), [[0, 0.5], [-1.5, 0.5]])


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("[[robot]]\ngoal = [1, 0]\n", "missing field 'start'"),
        ("[[robot]]\nstart = [0, 0, 0]\n", "missing field 'goal'"),
        ("[[robot]]\nstart = [0, 0]\ngoal = [1, 0]\n", "start must be a list of 3"),
        ('[[robot]]\nstart = [0, 0, 0]\ngoal = [1, 0]\ncontroller = "teleport"\n',
         "unknown controller 'teleport'"),
        ("[[robot]]\nstart = [0, 0, 0]\ngoal = [1, 0]\nspeed = 2\n", "unknown keys ['speed']"),
        ("time_limit = 5\n", "no [[robot]] entries"),
        ("[[robot]\n", "not valid TOML"),
        ('[[robot]]\nstart = [0, 0, 0]\ngoal = [1, 0]\n[[robot]]\nstart = [0.1, 0, 0]\n'
         'goal = [2, 0]\n', "closer than d"),
        ("time_limit = -1\n[[robot]]\nstart = [0, 0, 0]\ngoal = [1, 0]\n", "time_limit"),
    ],
)
def test_custom_scenario_bad_files_name_the_problem(tmp_path, body, message):
    f = tmp_path / "bad.toml"
    f.write_text(body)
    with pytest.raises(ValueError, match=None) as err:
        scenarios.validate(scenarios.make_config("custom", path=str(f)), SIM)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_custom_missing_file():
    with pytest.raises(ValueError, match="does not exist"):
        load_layout("/nonexistent/scene.toml")


@pytest.mark.parametrize(
    ("name", "options", "message"),
    [
        ("difficult", {"num_agents": 0},
         "number of agents must be an integer in [1, 1024], got 0"),
        ("difficult", {"num_agents": 1025, "radius": 9.0},
         "number of agents must be an integer in [1, 1024], got 1025"),
        ("difficult", {"num_agents": 6, "radius": -1.0}, "circle radius must be positive"),
        ("difficult", {"num_agents": 12, "radius": 0.5}, "too small to place 12 robots"),
        ("difficult", {"num_agents": 3, "num_frozen": 4}, "frozen robots must be in [0, 3]"),
        ("moderate", {"num_agents": 40}, "too small to place 40 robots"),
        ("moderate", {"num_agents": 3, "outer_radius": 0.5}, "outer radius"),
        ("nowhere", {}, "unknown scenario 'nowhere'"),
    ],
)
def test_bad_scenario_settings(name, options, message):
    with pytest.raises(ValueError) as err:
        cfg = scenarios.make_config(name, **options)
        scenarios.validate(cfg, SIM)
    assert message in str(err.value)


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: SimConfig(dt=0.0), "dt must be a positive"),
        (lambda: SimConfig(danger_radius=-0.3), "danger_radius must be a positive"),
        (lambda: RobotProfile("x", v_max=0.0, w_max=1.0, radius_m=0.1), "v_max must be"),
        (lambda: RobotProfile("x", v_max=0.2, w_max=float("nan"), radius_m=0.1), "w_max must be"),
        (lambda: load_profile("hovercraft"), "unknown robot profile 'hovercraft'"),
        (lambda: load_profile("burger", v_max=-1.0), "v_max must be"),
    ],
)
def test_bad_physical_settings(build, message):
    with pytest.raises(ValueError) as err:
        build()
    assert message in str(err.value)


def test_profile_from_toml_and_flags(tmp_path):
    f = tmp_path / "bot.toml"
    f.write_text('[profile]\nname = "bot"\nv_max = 0.5\nw_max = 1.0\nradius = 0.2\n')
    p = load_profile(str(f))
    assert (p.name, p.v_max, p.w_max, p.radius_m) == ("bot", 0.5, 1.0, 0.2)
    q = load_profile("burger", w_max=2.0)
    assert (q.v_max, q.w_max) == (0.22, 2.0)
    f.write_text('v_max = 0.5\n')
    with pytest.raises(ValueError, match="missing w_max"):
        load_profile(str(f))


def test_difficult_goals_never_sit_on_a_frozen_robot():
    # Even teams: an antipodal goal is another robot's start; if that robot is frozen the goal
    # moves along the circle instead of being unreachable.
    cfg = scenarios.make_config("difficult", num_agents=6, num_frozen=2)
    spec = scenarios.sample(jax.random.key(4), cfg, SIM, 200)
    start, goal = np.asarray(spec.start), np.asarray(spec.goal)
    frozen = np.asarray(spec.frozen)
    gap = np.linalg.norm(goal[:, :, None, :] - start[:, None, :, :2], axis=-1)
    moving_goal_near_frozen = (gap < 2 * D) & frozen[:, None, :] & ~frozen[:, :, None]
    assert not moving_goal_near_frozen.any()
    moved = ~np.isclose(goal, -start[..., :2], atol=1e-5).all(-1)
    opposite_frozen = np.roll(frozen, -3, axis=1) & ~frozen  # robot k + N/2 is frozen
    assert np.array_equal(moved, opposite_frozen)  # exactly those goals moved
    assert opposite_frozen.sum() > 200
    assert np.allclose(np.linalg.norm(goal, axis=-1), np.linalg.norm(start[..., :2], axis=-1),
                       atol=1e-5)  # still on the circle


_PAIR = ("[[robot]]\nstart = [-1.5, 0, 0]\ngoal = [{gx}, {gy}]\n"
         "[[robot]]\nstart = [1.5, 0.5, 3.14]\n")


@pytest.mark.parametrize(("body", "message"), [
    # Starts closer than d: a collision at t = 0.
    (_PAIR.format(gx=1, gy=0) + "goal = [-1, 0]\n[[robot]]\nstart = [1.6, 0.6, 0]\ngoal = [0, 2]\n",
     "robots 1 and 2 start 0.141 m apart, closer than d = 0.3 m (a collision at t = 0)"),
    # A goal inside a frozen robot can be reached only by colliding with it.
    (_PAIR.format(gx=1.4, gy=0.4) + "frozen = true\n",
     "robot 0's goal is 0.141 m from frozen robot 1, closer than d = 0.3 m (reaching it is a "
     "collision)"),
    # Two goals closer than d: with stop-and-stay both robots cannot stay on them.
    (_PAIR.format(gx=0, gy=0) + "goal = [0.2, 0]\n",
     "robots 0 and 1 have goals 0.200 m apart, closer than d = 0.3 m: with stop-and-stay"),
])
def test_a_layout_that_must_collide_is_refused_naming_robots_and_distance(tmp_path, body,
                                                                          message):
    f = tmp_path / "scene.toml"
    f.write_text(body)
    with pytest.raises(ValueError) as err:
        scenarios.validate(scenarios.make_config("custom", path=str(f)), SIM)
    assert message in str(err.value) and str(f) in str(err.value)
    assert "\n" not in str(err.value)


def test_unusual_but_possible_layouts_are_accepted(tmp_path):
    f = tmp_path / "scene.toml"
    # Close goals, when finished robots leave the arena (in the file or by the caller's choice).
    f.write_text(_PAIR.format(gx=0, gy=0) + "goal = [0.2, 0]\n")
    scenarios.validate(scenarios.make_config("custom", path=str(f), stop_and_stay=False), SIM)
    f.write_text("stop_and_stay = false\n" + _PAIR.format(gx=0, gy=0) + "goal = [0.2, 0]\n")
    scenarios.validate(scenarios.make_config("custom", path=str(f)), SIM)
    # A goal on another moving robot's start (that robot leaves it: a swap of places), and a
    # frozen robot's own goal given beside another robot's (a frozen robot never goes there).
    f.write_text(_PAIR.format(gx=1.5, gy=0.5) + "goal = [-1.5, 0]\n[[robot]]\n"
                 "start = [0, 2, 0]\ngoal = [1.5, 0.5]\nfrozen = true\n")
    scenarios.validate(scenarios.make_config("custom", path=str(f)), SIM)
