"""The shield's stationary neighbours (``static_obstacles``): robots that will not move again
are obstacles, not air3d players. It acts only when a command would touch one, it never lets a
robot touch one, and it gets robots round them where the air3d model jams."""

import jax
import numpy as np
import pytest

from helpers import make_spec
from lrcam import env, obstacles, scenarios
from lrcam.config import SimConfig
from lrcam.dynamics import unicycle_step
from lrcam.evaluation import run_policy
from lrcam.policies import make_policy
from lrcam.shield import guard
from lrcam.shield.config import ShieldConfig
from lrcam.shield.static import static_bound

SIM = SimConfig()
QUIET = SimConfig(pos_noise=0.0, heading_noise=0.0)


# Compiled once per configuration, as the rollout runs it (op by op it takes several times longer).
_SHIELD = jax.jit(guard.apply, static_argnums=(0, 1))


def _shield_one(sim, starts, command, static):
    """The shield's (command, guard) for robot 0 of a pair whose robot 1 is frozen."""
    spec = make_spec(sim, starts, [[3, 0], [0, 0]], frozen=[False, True])
    state = env.reset(sim, spec, jax.random.key(0))
    policy = make_policy("lrcam-shield", sim)
    cmd = np.broadcast_to(np.asarray(command, np.float32), (1, 2, 2))
    out, guarded = _SHIELD(ShieldConfig("stop", static), sim, spec, state, policy.params.table,
                           policy.params.eps, cmd, state.status == env.TRAVELLING)
    return np.asarray(out)[0, 0], bool(np.asarray(guarded)[0, 0])


def test_the_shield_acts_only_when_the_command_would_touch_a_stationary_robot():
    v = QUIET.profile.v_max
    d = QUIET.danger_radius
    bound = static_bound(QUIET)  # noise-free: d and one step's travel (0.022 m)
    assert bound == pytest.approx(d + v * QUIET.dt)
    ahead = [[0, 0, 0], [d + 0.01, 0, 0]]  # one step at v_max would end 0.012 m inside d
    out, guard = _shield_one(QUIET, ahead, [v, 0.0], static=True)
    assert guard
    step = unicycle_step(np.zeros(3, np.float32), out[0], out[1], QUIET.dt)
    assert np.hypot(d + 0.01 - step[0], step[1]) >= d + 0.01  # it does not come closer
    # Moving away from it, or past it at 0.5 m, is left alone; the air3d model, which lets
    # the frozen robot chase at v_max, steps in at 0.5 m head on.
    assert not _shield_one(QUIET, [[0, 0, 0], [-(d + 0.01), 0, 0]], [v, 0.0], static=True)[1]
    head_on = [[0, 0, 0], [0.5, 0, np.pi]]
    assert not _shield_one(QUIET, head_on, [v, 0.0], static=True)[1]
    assert _shield_one(QUIET, head_on, [v, 0.0], static=False)[1]


def test_a_robot_inside_the_bound_of_a_stationary_one_may_leave_but_not_come_closer():
    """0.32 m from a frozen robot (inside the bound, outside d: a neighbour that stopped beside
    it): driving away is left alone; driving at it, it does not end the step any closer."""
    v, inside = QUIET.profile.v_max, 0.32
    assert QUIET.danger_radius < inside < static_bound(QUIET)
    out, _ = _shield_one(QUIET, [[0, 0, np.pi], [inside, 0, 0]], [v, 0.0], static=True)
    assert out[0] == pytest.approx(v)  # it drives off
    out, guard = _shield_one(QUIET, [[0, 0, 0], [inside, 0, 0]], [v, 0.0], static=True)
    step = unicycle_step(np.zeros(3, np.float32), out[0], out[1], QUIET.dt)
    assert guard and np.hypot(inside - step[0], step[1]) >= inside


LAYOUTS = {  # robot 0 drives to its goal past frozen robots 1.. (starts, goal of robot 0)
    "one ahead": ([[0, 0, 0], [1.5, 0, 0]], [3, 0]),
    "a slanted gap": ([[0, 0, 0], [1.5, 0.37, 0], [1.5, -0.37, 0]], [2.5, 0.5]),
    "a wall of two": ([[0, 0, 0], [1.5, 0.3, 0], [1.5, -0.3, 0]], [3, 0]),
}


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_a_robot_gets_round_frozen_robots_in_its_way(layout):
    starts, goal = LAYOUTS[layout]
    n = len(starts)
    spec = make_spec(SIM, starts, [goal] + [[0, 0]] * (n - 1), frozen=[False] + [True] * (n - 1))
    state, traj = run_policy(make_policy("lrcam", SIM, static_obstacles=True), SIM, spec,
                             jax.random.key(0), record=True)
    assert int(state.status[0, 0]) == env.REACHED
    pose = np.asarray(traj.pose)[:, 0]
    assert np.linalg.norm(pose[:, 1:, :2] - pose[:, :1, :2], axis=-1).min() >= SIM.danger_radius
    if layout == "a wall of two":  # against two players it waits in front of the wall
        state, _ = run_policy(make_policy("lrcam", SIM, static_obstacles=False), SIM, spec,
                              jax.random.key(0))
        assert int(state.status[0, 0]) == env.TIMEOUT


def test_a_gap_too_narrow_to_pass_is_a_wall_not_a_pocket():
    """Two frozen robots 0.66 m apart: a gap the robot could squeeze through (more than 2 d)
    but the shield never lets it (less than twice its bound). The robot goes round them, on
    every noise draw, and never into the gap, where the goal's pull held it against both discs
    until it timed out (docs/results/lrcam-history.md, "Stationary neighbours")."""
    half = 0.33
    assert SIM.danger_radius < half < static_bound(SIM)
    starts = [[0, 0, 0], [1.5, half, 0], [1.5, -half, 0]]
    spec = make_spec(SIM, starts, [[3, 0.6], [0, 0], [0, 0]], frozen=[False, True, True])
    policy = make_policy("lrcam", SIM)
    for seed in range(6):
        state, traj = run_policy(policy, SIM, spec, jax.random.key(seed), record=True)
        assert int(state.status[0, 0]) == env.REACHED, seed
        xy = np.asarray(traj.pose)[:, 0, 0, :2]
        # Between the two: the disc test alone led it to the gap's middle (0.00 to 0.04 m
        # from the line through both, timing out on 3 of these 6 draws); the wall keeps it
        # near its bound (0.31 to 0.33 m, the position noise on top).
        between = (np.abs(xy[:, 0] - 1.5) < 0.2) & (np.abs(xy[:, 1]) < half)
        assert not between.any(), seed


def test_no_robot_ever_touches_a_stationary_one():
    """Every step of 32 noisy episodes of a dense square with 4 frozen robots (and the parked
    ones): a robot that travelled on the step ends it at least d from every robot that stood
    (frozen, parked, or a wreck). The shield keeps 4 sigma of the noise on top
    (:func:`lrcam.shield.static.static_bound`)."""
    assert static_bound(SIM) == pytest.approx(SIM.danger_radius + 4 * SIM.pos_noise)
    cfg = scenarios.make_config("random", num_agents=12, preset="dense", num_frozen=4)
    spec = scenarios.sample(jax.random.key(11), cfg, SIM, 32)
    policy = make_policy("lrcam", SIM, static_obstacles=True)
    _, traj = run_policy(policy, SIM, spec, jax.random.key(12), record=True)
    status = np.asarray(traj.status)  # [T + 1, B, N]
    pose = np.asarray(traj.pose)[..., :2]
    arena = np.asarray(env.in_arena(traj.status, spec))
    moved = status[:-1] == env.TRAVELLING
    stood = arena[:-1] & ~moved
    assert (stood & (status[:-1] == env.REACHED)).any()  # parked robots were passed too
    gap = np.linalg.norm(pose[1:, :, :, None] - pose[1:, :, None, :], axis=-1)
    pairs = moved[..., :, None] & stood[..., None, :]
    assert pairs.sum() > 10_000  # robots did pass stationary ones
    assert gap[pairs].min() >= SIM.danger_radius


def test_static_obstacles_are_checked():
    with pytest.raises(ValueError, match="static_obstacles must be true or false, got 1"):
        make_policy("lrcam", SIM, static_obstacles=1)
    with pytest.raises(ValueError, match="static_obstacles needs the shield rule stop"):
        make_policy("lrcam", SIM, static_obstacles=True, shield_rule="turn")


def test_a_robot_stopped_by_a_wall_turns_away_from_the_wall_not_from_a_parked_robot():
    """Facing a wall 0.17 m off (every move ends too close to it), a robot parked a metre off on
    its other side: the shield stops it and turns it in place away from the wall. Turning away
    from the parked robot instead would face it to the wall, its default would turn it back,
    and it would stay there for ever (measured in the doorway)."""
    heading = np.pi / 2 - 0.3  # north, a little east: the wall's nearest point on its left
    spec = make_spec(QUIET, [[0, 0.33, heading], [1.0, -0.2, 0]], [[0, -1], [0, 0]],
                     frozen=[False, True])
    spec = spec._replace(obstacles=obstacles.stack([(np.array([[-3, 0.5, 3, 0.5]]),
                                                     np.zeros((0, 3)))]))
    state = env.reset(QUIET, spec, jax.random.key(0))
    policy = make_policy("lrcam-shield", QUIET)
    v = QUIET.profile.v_max
    cmd = np.broadcast_to(np.asarray([v, 0.0], np.float32), (1, 2, 2))
    out, guarded = _SHIELD(ShieldConfig("stop", True), QUIET, spec, state, policy.params.table,
                           policy.params.eps, cmd, state.status == env.TRAVELLING)
    out = np.asarray(out)[0, 0]
    assert bool(np.asarray(guarded)[0, 0])
    assert out[0] == 0 and out[1] < 0  # stopped, turning right: away from the wall on its left
    # Mirrored (the wall's point on its right, the parked robot on its left): it turns left.
    spec = spec._replace(start=spec.start * np.array([-1, 1, -1]) + np.array([0, 0, np.pi]))
    state = env.reset(QUIET, spec, jax.random.key(0))
    out, _ = _SHIELD(ShieldConfig("stop", True), QUIET, spec, state, policy.params.table,
                     policy.params.eps, cmd, state.status == env.TRAVELLING)
    assert np.asarray(out)[0, 0, 0] == 0 and np.asarray(out)[0, 0, 1] > 0


def test_a_robot_pinned_between_a_wall_and_a_stationary_robot_turns_to_the_gap_and_leaves():
    """A robot 0.16 m from a wall on its east (within a step of d/2) and a frozen robot 0.336 m
    off to its south-west (inside the bound), facing away from the frozen robot, so into the
    wall; its goal 2 m north. Every move ends too close to one or the other, so the shield
    stops it; turning away from the frozen robot alone held it facing the wall while its
    default turned it back, for ever (measured in the doorway: two robots in a corner, taking
    turns to yield). Turning away from both, it faces the gap between them and drives out: in
    64 random such corners every robot reaches its goal, and none touches anything."""
    rng = np.random.default_rng(7)
    specs = []
    for bearing, dh, dist in zip(rng.uniform(np.radians(195), np.radians(255), 64),
                                 rng.uniform(-0.3, 0.3, 64), rng.uniform(0.325, 0.339, 64),
                                 strict=True):
        me = np.array([-0.16, 0.0])
        parked = me + dist * np.array([np.cos(bearing), np.sin(bearing)])
        specs.append(make_spec(QUIET, [[*me, bearing - np.pi + dh], [*parked, 0.0]],
                               [[-0.3, 2.0], parked], frozen=[False, True], time_limit=25.0))
    spec = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *specs)
    wall = (np.array([[0.0, -3.0, 0.0, 3.0]]), np.zeros((0, 3)))  # x = 0
    spec = spec._replace(obstacles=obstacles.stack([wall] * len(specs)))
    state, _ = run_policy(make_policy("lrcam", QUIET), QUIET, spec, jax.random.key(1))
    status = np.asarray(state.status)[:, 0]
    assert np.all(status == env.REACHED), np.bincount(status)
