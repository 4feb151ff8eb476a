"""The safety layers' guarantee against static obstacles, over many random rooms: whatever the
default controllers ask (here: straight for the goal, through the walls), no robot under a
layer that keeps clear of obstacles (lrcam's stop-rule shield, the HJ baselines' circle test)
ever reaches one."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lrcam import evaluation, obstacles, policies, scenarios
from lrcam.config import SimConfig
from lrcam.controllers import controller_id
from lrcam.dynamics import unicycle_step
from lrcam.metrics import summarise
from lrcam.shield import scene

SIM = SimConfig()


def _straight_through(name: str, num_envs: int, seed: int, **options):
    """A family's rooms with every robot driving straight at its goal, walls or not."""
    cfg = scenarios.make_config(name, **options)
    spec = scenarios.sample(jax.random.key(seed), cfg, SIM, num_envs)
    straight = jnp.full(spec.controller.shape, controller_id("path"), jnp.int32)
    return spec._replace(controller=straight, waypoints=spec.goal[:, :, None, :],
                         time_limit=jnp.minimum(spec.time_limit, 40.0))


@pytest.fixture(scope="module")
def rooms():
    return [_straight_through("clutter", 12, 1, num_agents=6, rectangles=10),
            _straight_through("doorway", 12, 2, num_agents=6)]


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


def test_the_circle_test_is_kept_by_the_full_turn():
    """The circle test's invariance: a full turn keeps the robot on the circle it started on,
    so the margin of the end of every later step is at least that circle's margin at the
    start; over random poses in a cluttered room, 60 steps (more than a full circle)."""
    spec = _straight_through("clutter", 4, 3, num_agents=1, rectangles=12)
    key = jax.random.key(5)
    xy = jax.random.uniform(key, (4, 2048, 2), minval=-3, maxval=3)
    th = jax.random.uniform(jax.random.fold_in(key, 1), (4, 2048), minval=-np.pi,
                            maxval=np.pi)
    p, rho = SIM.profile, SIM.profile.turning_radius_m
    for sign in (1.0, -1.0):
        w = sign * p.w_max
        centre = xy + sign * rho * jnp.stack([-jnp.sin(th), jnp.cos(th)], axis=-1)
        own = obstacles.clearance(spec.obstacles, centre) - rho - SIM.obstacle_radius
        pose = jnp.concatenate([xy, th[..., None]], axis=-1)
        this_way = jnp.broadcast_to(jnp.asarray([[p.v_max, w]], jnp.float32), (4, 2048, 1, 2))
        least = jnp.full(own.shape, jnp.inf)
        for _ in range(60):
            least = jnp.minimum(least, scene.scene_margins(SIM, spec, pose, this_way,
                                                           circling=True)[..., 0])
            pose = unicycle_step(pose, jnp.float32(p.v_max), jnp.float32(w), SIM.dt)
        assert bool(jnp.all(least >= own - scene.CIRCLE_EPS - 1e-4))
        assert 0.2 < float(jnp.mean(own >= 0)) < 1.0  # the room is a real test
