"""The ``orca`` baseline, with the real pyrvo (no mocks): it avoids where ``none`` collides, its
commands respect the profile, and it leaves a robot with nobody near to its default controller."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import make_spec
from lrcam import env, protocol, scenarios
from lrcam.config import PROFILES, SimConfig
from lrcam.env import COLLIDED, FROZEN, REACHED, TIMEOUT, TRAVELLING
from lrcam.evaluation import run_policy
from lrcam.metrics import summarise
from lrcam.policies import make_policy, register_policy
from lrcam.policies.orca import make_orca, make_orca_full_speed
from lrcam.policy_options import OrcaConfig, OrcaFullSpeedConfig

SIM = SimConfig()
KEY = jax.random.key(0)
B_RANDOM, N_RANDOM = 64, 6

register_policy("orca", make_orca, OrcaConfig, mixed_models=True)
register_policy("orca-full-speed", make_orca_full_speed, OrcaFullSpeedConfig,
                mixed_models=True)


def run(name, spec, sim=SIM, record=False, **options):
    return run_policy(make_policy(name, sim, **options), sim, spec, KEY, record=record)


def test_head_on_pair_collides_without_orca_and_passes_with_it():
    spec = make_spec(SIM, [[0, 0, 0], [2, 0, math.pi]], [[2, 0], [0, 0]])
    none, _ = run("none", spec)
    assert np.asarray(none.status[0]).tolist() == [COLLIDED, COLLIDED]
    orca, traj = run("orca", spec, record=True)
    assert np.asarray(orca.status[0]).tolist() == [REACHED, REACHED]
    assert float(orca.stats.min_separation[0]) >= SIM.danger_radius
    assert np.asarray(traj.overriding).any()


def test_full_speed_variant_steers_at_v_max_only():
    spec = make_spec(SIM, [[0, 0, 0], [2, 0.05, math.pi]], [[2, 0], [0, 0]])
    state, traj = run("orca-full-speed", spec, record=True)
    assert np.asarray(state.status[0]).tolist() == [REACHED, REACHED]
    pose = np.asarray(traj.pose[:, 0])
    moving = np.asarray(traj.status[:-1, 0]) == TRAVELLING
    step_len = np.linalg.norm(np.diff(pose[..., :2], axis=0), axis=-1)
    # Every step of a travelling robot is an arc of length v_max dt (its chord is a bit less).
    assert np.all(step_len[moving] > 0.99 * SIM.profile.v_max * SIM.dt)
    assert np.asarray(traj.overriding).any()


def test_commands_respect_the_profile_over_many_random_states():
    for profile in PROFILES.values():
        sim = SimConfig(profile=profile)
        p = profile
        policy = make_policy("orca", sim)
        rng = np.random.default_rng(1)
        spec = make_spec(sim, np.zeros((N_RANDOM, 3)), np.ones((N_RANDOM, 2)))
        spec = jax.tree.map(lambda a: jnp.repeat(a, B_RANDOM, axis=0), spec)
        b, n = B_RANDOM, N_RANDOM
        assert policy.reset is not None
        policy.reset(sim, spec)
        state = env.reset(sim, spec, KEY)
        for t in range(30):
            # Crowded random poses (ORCA has work to do), random statuses, and default commands
            # anywhere in (and some beyond) the limits.
            pose = np.concatenate([rng.uniform(-0.6, 0.6, (b, n, 2)),
                                   rng.uniform(-np.pi, np.pi, (b, n, 1))], axis=-1)
            status = np.where(rng.random((b, n)) < 0.8, TRAVELLING,
                              rng.choice([REACHED, COLLIDED, FROZEN], (b, n)))
            default = np.stack([rng.uniform(-0.1, 1.2 * p.v_max, (b, n)),
                                rng.uniform(-1.5 * p.w_max, 1.5 * p.w_max, (b, n))], axis=-1)
            state = state._replace(pose=jnp.asarray(pose, jnp.float32),
                                   status=jnp.asarray(status, jnp.int32),
                                   key=jax.random.fold_in(KEY, t))
            inp = protocol.PolicyInput(sim, spec, state, jnp.asarray(default, jnp.float32))
            command, overriding, _ = policy.act(None, inp, (), KEY)
            command, overriding = np.asarray(command), np.asarray(overriding)
            assert command.shape == (b, n, 2) and overriding.shape == (b, n)
            assert np.all(np.isfinite(command))
            ov = command[overriding]
            assert np.all((ov[:, 0] >= 0) & (ov[:, 0] <= p.v_max + 1e-6))
            assert np.all(np.abs(ov[:, 1]) <= p.w_max + 1e-6)
            # Not overriding: exactly the default command; overriding only while travelling.
            assert np.array_equal(command[~overriding], default.astype(np.float32)[~overriding])
            assert not np.any(overriding & (status != TRAVELLING))
            if t == 0:
                assert overriding.any()


def test_a_robot_with_nobody_near_follows_its_default_exactly():
    # A lone robot, and two robots 8 m apart, turning towards goals behind them.
    for starts, goals in (
        ([[0, 0, 0]], [[-1.5, 1.0]]),
        ([[0, 0, 0.5], [8, 0, 2.0]], [[-1.5, 1.0], [9.5, -1.0]]),
    ):
        spec = make_spec(SIM, starts, goals)
        ref, ref_traj = run("none", spec, record=True)
        orca, traj = run("orca", spec, record=True)
        assert not np.asarray(traj.overriding).any()
        assert np.array_equal(np.asarray(traj.pose), np.asarray(ref_traj.pose))
        assert np.all(np.asarray(orca.status) == REACHED)
        assert summarise(spec, orca).restrictiveness == 0.0


def test_a_frozen_robot_in_the_way_is_avoided_as_an_obstacle():
    spec = make_spec(SIM, [[0, 0, 0], [1.2, 0.02, 0]], [[2.5, 0], [1.2, 0.02]],
                     frozen=[False, True])
    none, _ = run("none", spec)
    assert int(none.status[0, 0]) == COLLIDED
    for static_as in ("obstacle", "agent"):
        orca, _ = run("orca", spec, static_as=static_as)
        assert int(orca.status[0, 0]) == REACHED, static_as


def test_four_robots_crossing_a_circle_collide_less_than_without_orca():
    cfg = scenarios.make_config("difficult", num_agents=4)
    spec = scenarios.sample(jax.random.key(3), cfg, SIM, 20)
    none = summarise(spec, run("none", spec)[0])
    orca = summarise(spec, run("orca", spec)[0])
    assert none.collision_rate > 0.3
    assert orca.collision_rate < none.collision_rate
    assert orca.success_rate > none.success_rate


def test_bad_options_are_one_line_value_errors():
    with pytest.raises(ValueError, match="unknown option"):
        make_policy("orca", SIM, horizon=2.0)
    with pytest.raises(ValueError, match="time_horizon"):
        OrcaConfig(time_horizon=0.0)
    with pytest.raises(ValueError, match="static_as"):
        OrcaConfig(static_as="ghost")


def test_a_perfectly_symmetric_circle_swap_deadlocks_and_noise_breaks_it():
    # The documented caveat of reciprocal avoidance: with no noise and exact symmetry, four
    # robots stop at the centre until the time limit; the default observation noise unlocks them.
    a = 2 * np.pi * np.arange(4) / 4
    starts = np.stack([1.7 * np.cos(a), 1.7 * np.sin(a), a + np.pi], axis=-1)
    for noise, outcome in ((0.0, TIMEOUT), (SIM.pos_noise, REACHED)):
        sim = SimConfig(pos_noise=noise, heading_noise=noise)
        spec = make_spec(sim, starts, -starts[:, :2], time_limit=30.0)
        state, _ = run("orca", spec, sim=sim)
        assert np.all(np.asarray(state.status) == outcome), noise
