"""lrcam.planner: shortest paths that keep a clearance from static obstacles.

Every path is checked independently of the planner: its segments are sampled every 2 mm and the
samples' clearance taken from lrcam.obstacles.clearance; lengths are compared with the analytic
shortest path (straight tangents and arcs round discs of radius clearance about the corners
that the path wraps).
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from lrcam import obstacles
from lrcam.planner import PlannerSettings, plan_paths

CLEARANCE = 0.3
# Every scene here has this many features (padding added) and two pillars of radius 0 far off
# that frame it: so every test's lattice box and windows, hence compiled programs, are the same.
SEGMENTS, CIRCLES = 8, 4
FRAME = np.array([[-3.5, -5.0, 0.0], [4.5, 5.0, 0.0]])

WALL = np.array([[0.0, -3.0, 0.0, 1.0]])
PILLAR = np.array([[0.0, 0.0, 0.5]])
# A U open to the left (-x): walls 0.4 thick round a cavity x in [-1, 0.6], |y| < 0.6.
U_SHAPE = obstacles.polygon_segments(np.array(
    [(1, -1), (1, 1), (-1, 1), (-1, 0.6), (0.6, 0.6), (0.6, -0.6), (-1, -0.6), (-1, -1)], float))
NONE = np.zeros((0, 4))
NO_CIRCLES = np.zeros((0, 3))


def scene(*episodes: tuple[np.ndarray, np.ndarray]) -> obstacles.Obstacles:
    framed = [(seg, np.concatenate([circ, FRAME])) for seg, circ in episodes]
    return obstacles.pad(obstacles.stack(framed), SEGMENTS, CIRCLES)


def plan_one(features, start, goal, clearance=CLEARANCE, **settings):
    """One robot in one episode: (waypoints [W, 2], length, found)."""
    obs = scene(features)
    p = plan_paths(obs, jnp.asarray([[start]], jnp.float32), jnp.asarray([[goal]], jnp.float32),
                   clearance, PlannerSettings(**settings))
    return np.asarray(p.waypoints[0, 0]), float(p.length[0, 0]), bool(p.found[0, 0])


def path_points(start, waypoints, step=0.002):
    """Points every ``step`` [m] along start -> waypoints [P, 2]."""
    pts = np.concatenate([np.asarray(start, np.float64)[None], np.asarray(waypoints, np.float64)])
    out = []
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        n = max(2, int(np.linalg.norm(b - a) / step) + 2)
        out.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
    return np.concatenate(out)


def min_clearance(features, start, waypoints):
    obs = obstacles.stack([features])
    pts = jnp.asarray(path_points(start, waypoints)[None], jnp.float32)
    return float(jnp.min(obstacles.clearance(obs, pts)))


def polyline_length(start, waypoints):
    pts = np.concatenate([np.asarray(start, np.float64)[None], np.asarray(waypoints, np.float64)])
    return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))


def wrapped_length(start, goal, centres, radius, left):
    """The shortest path from start to goal wrapped round a convex chain of discs of one radius
    (centres in order), turning left (counter-clockwise) round every one or right: straight
    tangents plus radius x the total turn."""
    sign = 1.0 if left else -1.0
    pts = [np.asarray(p, np.float64) for p in (start, *centres, goal)]
    heading, total = [], 0.0
    for i, (a, b) in enumerate(zip(pts[:-1], pts[1:], strict=True)):
        d = b - a
        dist = float(np.linalg.norm(d))
        angle = math.atan2(d[1], d[0])
        if i == 0 or i == len(pts) - 2:  # a tangent from a point: the disc on the turning side
            off = math.asin(radius / dist)
            angle += -sign * off if i == 0 else sign * off
            dist = math.sqrt(dist * dist - radius * radius)
        heading.append(angle)
        total += dist
    turn = sum((sign * (b - a)) % (2 * math.pi) for a, b in zip(heading[:-1], heading[1:],
                                                                strict=True))
    return total + radius * turn


def real_waypoints(wp):
    """The waypoints before the padding (repeats of the last one)."""
    keep = np.concatenate([[True], np.any(wp[1:] != wp[:-1], axis=1)])
    return wp[keep]


def test_a_clear_line_is_the_goal_itself():
    # A wall well away from the line, and a batch without obstacles at all.
    wp, length, found = plan_one((np.array([[0.0, 2.0, 3.0, 2.0]]), NO_CIRCLES), [0.0, 0.0],
                                 [3.0, 0.5])
    assert found
    np.testing.assert_array_equal(wp, np.tile(np.float32([3.0, 0.5]), (16, 1)))
    assert length == pytest.approx(math.hypot(3.0, 0.5), rel=1e-6)
    start = jnp.asarray([[[0.0, 0.0], [1.0, 1.0]]])
    goal = jnp.asarray([[[2.0, 1.0], [1.0, 1.0]]])
    p = plan_paths(obstacles.empty(1), start, goal, CLEARANCE)
    np.testing.assert_array_equal(np.asarray(p.waypoints[0, :, 0]), np.asarray(goal[0]))
    np.testing.assert_allclose(np.asarray(p.length[0]), [math.sqrt(5.0), 0.0], rtol=1e-6)
    assert bool(np.all(np.asarray(p.found)))


@pytest.mark.parametrize("connectivity", [16, 8])
def test_round_the_end_of_a_wall(connectivity):
    start, goal = [-1.0, 0.0], [1.0, 0.0]
    wp, length, found = plan_one((WALL, NO_CIRCLES), start, goal, connectivity=connectivity)
    assert found
    assert min_clearance((WALL, NO_CIRCLES), start, wp) >= CLEARANCE
    assert np.max(wp[:, 1]) > 1.0 + CLEARANCE * 0.9  # over the top end, not through
    best = wrapped_length(start, goal, [[0.0, 1.0]], CLEARANCE, left=False)
    # The corners circumscribe the arc: the fewer there are, the longer (8 connections: fewer).
    assert best <= length <= (1.02 if connectivity == 16 else 1.03) * best
    assert length == pytest.approx(polyline_length(start, wp), rel=1e-5)


def test_round_a_pillar():
    start, goal = [-1.5, 0.1], [1.5, 0.1]
    wp, length, found = plan_one((NONE, PILLAR), start, goal)
    assert found
    assert min_clearance((NONE, PILLAR), start, wp) >= CLEARANCE
    best = wrapped_length(start, goal, [[0.0, 0.0]], 0.5 + CLEARANCE, left=False)
    assert best <= length <= 1.02 * best


def test_out_of_a_u_and_round_it():
    # From inside the U's cavity to behind its closed side: the straight line (and a robot
    # that heads for the goal) runs into the bottom of the U; the path leaves by the mouth.
    start, goal = [-0.2, 0.0], [2.0, 0.0]
    features = (U_SHAPE, NO_CIRCLES)
    assert min_clearance(features, start, [goal]) < CLEARANCE
    wp, length, found = plan_one(features, start, goal, clearance=0.2)
    assert found
    assert min_clearance(features, start, wp) >= 0.2
    assert wp[0, 0] < -1.0  # first out of the mouth, away from the goal
    # By symmetry over the top or under the bottom: the same length.
    best = wrapped_length(start, goal, [[-1, 0.6], [-1, 1], [1, 1]], 0.2, left=False)
    assert best <= length <= 1.03 * best


def test_no_path_to_an_enclosed_goal():
    box = obstacles.polygon_segments(np.array([(2, -1), (4, -1), (4, 1), (2, 1)], float))
    start, goal = [0.0, 0.0], [3.0, 0.0]
    wp, length, found = plan_one((box, NO_CIRCLES), start, goal)
    assert not found
    np.testing.assert_array_equal(wp, np.tile(np.float32(goal), (16, 1)))
    assert length == pytest.approx(3.0)


def test_an_end_inside_the_clearance_leaves_it_first():
    # The start is 0.1 m from the wall (outside it, inside the clearance): the first leg may
    # come closer than the clearance, every later one keeps it.
    start, goal = [-0.1, 0.0], [1.0, 0.0]
    wp, length, found = plan_one((WALL, NO_CIRCLES), start, goal)
    assert found
    wp = real_waypoints(wp)
    assert min_clearance((WALL, NO_CIRCLES), wp[0], wp[1:]) >= CLEARANCE
    assert length == pytest.approx(polyline_length(start, wp), rel=1e-5)


def test_a_path_needing_more_waypoints_than_allowed_is_not_found():
    wp, _, found = plan_one((U_SHAPE, NO_CIRCLES), [-0.2, 0.0], [2.0, 0.0], clearance=0.2,
                            max_waypoints=2, window=math.inf)
    assert not found
    np.testing.assert_array_equal(wp, np.tile(np.float32([2.0, 0.0]), (2, 1)))


def test_a_detour_beyond_the_first_window_is_planned_on_the_whole_scene():
    # A long wall: the way round its end lies far outside the window round start and goal.
    wall = np.array([[0.0, -4.0, 0.0, 3.0]])
    start, goal = [-0.5, 0.0], [0.5, 0.0]
    wp, length, found = plan_one((wall, NO_CIRCLES), start, goal)
    assert found
    assert min_clearance((wall, NO_CIRCLES), start, wp) >= CLEARANCE
    best = wrapped_length(start, goal, [[0.0, 3.0]], CLEARANCE, left=False)
    assert best <= length <= 1.02 * best
    wp_all, length_all, _ = plan_one((wall, NO_CIRCLES), start, goal, window=math.inf)
    np.testing.assert_allclose(wp, wp_all, atol=1e-5)


def test_a_batch_plans_each_episode_as_alone():
    # Three episodes with different obstacles (and so different padding), one robot in each
    # that must go round them and one with a clear line.
    episodes = [(WALL, NO_CIRCLES), (NONE, PILLAR), (U_SHAPE, np.array([[2.5, 2.0, 0.3]]))]
    start = np.float32([[[-1, 0], [-1, 3]], [[-1.5, 0.1], [-2, 2]], [[-0.2, 0], [2.5, -2]]])
    goal = np.float32([[[1, 0], [1, 3]], [[1.5, 0.1], [-2, -1]], [[2, 0], [2.5, 1]]])
    batch = plan_paths(scene(*episodes), jnp.asarray(start), jnp.asarray(goal), 0.2)
    assert bool(np.all(np.asarray(batch.found)))
    for b, features in enumerate(episodes):
        alone = plan_paths(scene(features), jnp.asarray(start[b:b + 1]),
                           jnp.asarray(goal[b:b + 1]), 0.2)
        np.testing.assert_allclose(np.asarray(batch.waypoints[b]), np.asarray(alone.waypoints[0]),
                                   atol=1e-5)
        np.testing.assert_allclose(np.asarray(batch.length[b]), np.asarray(alone.length[0]),
                                   rtol=1e-6)
        assert np.any(np.asarray(batch.waypoints[b, 0, 0]) != goal[b, 0])  # planned round
        np.testing.assert_array_equal(np.asarray(batch.waypoints[b, 1]),
                                      np.tile(goal[b, 1], (16, 1)))  # straight
        assert min_clearance(features, start[b, 0], np.asarray(batch.waypoints[b, 0])) >= 0.2


@pytest.mark.parametrize(("field", "value", "message"), [
    ("cell_size", 0.0, "cell_size must be a positive number, got 0.0"),
    ("cell_size", math.nan, "cell_size must be a positive number"),
    ("max_waypoints", 0, "max_waypoints must be >= 1, got 0"),
    ("max_waypoints", 2.5, "max_waypoints must be an integer >= 1, got 2.5"),
    ("margin", -0.1, "margin must be >= 0, got -0.1"),
    ("window", 0.0, "window must be a positive number or inf, got 0.0"),
    ("window", True, "window must be a positive number or inf, got True"),
    ("connectivity", 4, "connectivity must be 8 or 16, got 4"),
    ("memory_cells", 0, r"memory_cells must be an integer >= 1, got 0"),
])
def test_settings_errors_name_the_bad_value(field, value, message):
    with pytest.raises(ValueError, match=message) as err:
        PlannerSettings(**{field: value})
    assert "\n" not in str(err.value)


def test_input_errors_name_the_bad_value():
    obs = scene((WALL, NO_CIRCLES))
    ok = jnp.zeros((1, 2, 2))
    with pytest.raises(ValueError, match=r"starts must be \[B, N, 2\] with B = 1 episodes"):
        plan_paths(obs, jnp.zeros((2, 2, 2)), jnp.zeros((2, 2, 2)), CLEARANCE)
    with pytest.raises(ValueError, match=r"goals must have the starts' shape \(1, 2, 2\)"):
        plan_paths(obs, ok, jnp.zeros((1, 3, 2)), CLEARANCE)
    with pytest.raises(ValueError, match="clearance must be a positive number, got 0.0"):
        plan_paths(obs, ok, ok, 0.0)
    with pytest.raises(ValueError, match="starts and goals must be finite"):
        plan_paths(obs, ok.at[0, 0, 0].set(jnp.nan), ok, CLEARANCE)
