"""The safety layers' guarantee against static obstacles, over many random rooms: whatever the
default controllers ask (here: straight for the goal, through the walls), no robot under a
layer that keeps clear of obstacles (lrcam's stop-rule shield, the HJ baselines' circle test)
ever reaches one."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lrcam import evaluation, obstacles, policies, robots
from lrcam.config import PROFILES, SimConfig
from lrcam.controllers import controller_id
from lrcam.dynamics import unicycle_step
from lrcam.metrics import summarise
from lrcam.scenarios import indoor
from lrcam.scenarios import rooms as rooms_module
from lrcam.scenarios.base import finish_spec
from lrcam.shield import scene

SIM = SimConfig()


def _straight_through(features, num_envs: int, n: int, side: float, seed: int, sim=SIM,
                      height: float | None = None):
    """Rooms of the indoor families' kind (``features(rng)``: one episode's walls), starts and
    goals drawn as theirs are in [-side, side] x [-height / 2, height / 2] (height: side), and
    every robot driving straight at its goal, walls or not (a path robot: nothing is
    planned)."""
    rng = np.random.default_rng(seed)
    obs = obstacles.stack([features(rng) for _ in range(num_envs)])
    h = side if height is None else height
    box = jnp.broadcast_to(jnp.asarray([-side, -h / 2, side, h / 2], jnp.float32),
                           (num_envs, n, 4))
    start, goal, ok = indoor._draw(jax.random.key(seed), obs, box, box, sim.danger_radius,
                                   indoor.place_clearance(sim), 1.5,
                                   jnp.zeros((num_envs, n), bool))
    assert bool(jnp.all(ok))
    path = jnp.full((num_envs, n), controller_id("path"), jnp.int32)
    return finish_spec(sim, start, goal, path, jnp.zeros((num_envs, n), bool), True,
                       time_limit=40.0, obstacles=obs)


def _clutter(rng):
    parts = [indoor.box_walls(-3, -1.5, 3, 1.5)] + [
        indoor.rectangle(*rng.uniform([-2.5, -1.2], [2.5, 1.2]), *rng.uniform(0.3, 0.9, 2),
                         rng.uniform(0, np.pi)) for _ in range(6)]
    return np.concatenate(parts), np.zeros((0, 3))


def _square_clutter(rng):
    """The clutter family's room: a 6 m square with 6 rectangles of 0.3 to 1 m at any angle."""
    parts = [indoor.box_walls(-3, -3, 3, 3)] + [
        indoor.rectangle(*rng.uniform(-3, 3, 2), *rng.uniform(0.3, 1.0, 2),
                         rng.uniform(0, np.pi)) for _ in range(6)]
    return np.concatenate(parts), np.zeros((0, 3))


def _doorway(rng):
    return rooms_module.walls(3.0, 0.0, 0.9), np.zeros((0, 3))


@pytest.fixture(scope="module")
def rooms():
    return [_straight_through(_clutter, 12, 6, 3.0, 1),
            _straight_through(_doorway, 12, 6, 3.0, 2)]


def test_without_a_layer_robots_drive_into_the_walls(rooms):
    for spec in rooms:
        state, _ = evaluation.run_policy(policies.make_policy("none", SIM), SIM, spec,
                                         jax.random.key(0))
        assert summarise(spec, state).obstacle_collision_rate > 0.1


@pytest.mark.parametrize("policy", ["lrcam", "hj-pairwise", "hj-rule"])
def test_no_layer_lets_a_robot_reach_an_obstacle(rooms, policy):
    for spec in rooms:
        state, _ = evaluation.run_policy(policies.make_policy(policy, SIM), SIM, spec,
                                         jax.random.key(0))
        s = summarise(spec, state)
        assert s.obstacle_collision_rate == 0.0
        assert s.min_clearance_m >= SIM.obstacle_radius


MIXED = SimConfig(team=(PROFILES["burger"], PROFILES["waffle_pi"]))


@pytest.mark.parametrize("policy", ["lrcam", "hj-pairwise"])
def test_a_mixed_team_never_reaches_an_obstacle_each_robot_at_its_own_radius(policy):
    """A team of burgers and waffle_pi (obstacle radii 0.15 and 0.265 m) in random cluttered
    rooms (walls with corners, boxes at any angle): each robot on its model's obstacle table
    (lrcam's stop rule) or circle at its own turning radius (hj-pairwise's circle test); none
    reaches an obstacle, as the simulator counts it, robot by robot at its own radius, where
    without a layer many do."""
    spec = _straight_through(_square_clutter, 8, 6, 2.7, 0, sim=MIXED, height=5.4)
    radius = np.asarray(robots.obstacle_radii(MIXED, 6))
    none, _ = evaluation.run_policy(policies.make_policy("none", MIXED), MIXED, spec,
                                    jax.random.key(0))
    assert summarise(spec, none).obstacle_collision_rate > 0.1
    state, traj = evaluation.run_policy(policies.make_policy(policy, MIXED), MIXED, spec,
                                        jax.random.key(0), record=True)
    assert summarise(spec, state).obstacle_collision_rate == 0.0
    pose = jnp.moveaxis(traj.pose, 0, 1)  # [B, T + 1, N, 3]
    b, t, n = pose.shape[:3]
    gap = np.asarray(obstacles.clearance(spec.obstacles, pose[..., :2].reshape(b, t * n, 2)))
    gap = gap.reshape(b, t, n)
    assert (gap >= radius - 1e-4).all(), float((gap - radius).min())


def test_the_circle_test_is_kept_by_the_full_turn():
    """The circle test's invariance: a full turn keeps the robot on the circle it started on,
    so the margin of the end of every later step is at least that circle's margin at the
    start; over random poses in a cluttered room, 60 steps (more than a full circle)."""
    spec = _straight_through(_clutter, 4, 1, 3.0, 3)
    key = jax.random.key(5)
    xy = jax.random.uniform(key, (4, 2048, 2), minval=-3, maxval=3) * jnp.asarray([1.0, 0.5])
    th = jax.random.uniform(jax.random.fold_in(key, 1), (4, 2048), minval=-np.pi,
                            maxval=np.pi)
    p, rho = SIM.profile, SIM.profile.turning_radius_m
    for sign in (1.0, -1.0):
        w = sign * p.w_max
        centre = xy + sign * rho * jnp.stack([-jnp.sin(th), jnp.cos(th)], axis=-1)
        own = obstacles.clearance(spec.obstacles, centre) - rho - SIM.obstacle_radius
        pose = jnp.concatenate([xy, th[..., None]], axis=-1)
        this_way = jnp.broadcast_to(jnp.asarray([[p.v_max, w]], jnp.float32), (4, 2048, 1, 2))
        @jax.jit
        def turn(carry, _, w=w, this_way=this_way):
            pose, least = carry
            m = scene.scene_margins(SIM, spec, pose, this_way, circling=True)[..., 0]
            return (unicycle_step(pose, jnp.float32(p.v_max), jnp.float32(w), SIM.dt),
                    jnp.minimum(least, m)), None

        (_, least), _ = jax.lax.scan(turn, (pose, jnp.full(own.shape, jnp.inf)), None,
                                     length=60)
        assert bool(jnp.all(least >= own - scene.CIRCLE_EPS - 1e-4))
        assert 0.2 < float(jnp.mean(own >= 0)) < 1.0  # the room is a real test
