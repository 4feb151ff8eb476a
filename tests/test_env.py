"""The simulator: collisions, goals, stop-and-stay, frozen robots, time limits, actions, noise,
padding and batching, against hand computation."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import make_spec
from lrcam import env, episodes, protocol, scenarios
from lrcam.config import PROFILES, SimConfig
from lrcam.env import ABSENT, COLLIDED, FROZEN, REACHED, SURVIVED, TIMEOUT, TRAVELLING
from lrcam.metrics import summarise
from lrcam.scenarios.base import pad_spec

SIM = SimConfig()
KEY = jax.random.key(0)
step = jax.jit(env.step, static_argnums=0)


def run(spec, sim=SIM, record=True, policy=protocol.follow_default):
    return episodes.run_episodes(sim, spec, KEY, policy=policy, record=record)


def test_head_on_collision_happens_on_the_step_the_gap_drops_below_d():
    # 1 m apart, closing at 2 * 0.22 m/s: gap after k steps is 1 - 0.044 k, below 0.3 at k = 16.
    spec = make_spec(SIM, [[0, 0, 0], [1, 0, math.pi]], [[3, 0], [-2, 0]])
    state, traj = run(spec)
    assert np.all(np.asarray(state.status[0]) == COLLIDED)
    status = np.asarray(traj.status[:, 0])
    first = int(np.argmax(status[:, 0] == COLLIDED))
    assert first == 16
    assert np.asarray(state.stats.finish_time[0]) == pytest.approx([1.6, 1.6], abs=1e-5)
    # Collided robots stop where they are.
    pose = np.asarray(traj.pose[:, 0])
    assert np.allclose(pose[first:], pose[first], atol=1e-7)
    assert float(state.stats.min_separation[0]) == pytest.approx(1 - 16 * 0.044, abs=1e-4)


def test_goal_detection_and_time_to_goal():
    # Straight at 0.22 m/s: within 0.1 m of a goal 1 m away after ceil(0.9 / 0.022) = 41 steps.
    spec = make_spec(SIM, [[0, 0, 0]], [[1, 0]])
    state, _ = run(spec)
    assert int(state.status[0, 0]) == REACHED
    assert float(state.stats.finish_time[0, 0]) == pytest.approx(4.1, abs=1e-5)
    s = summarise(spec, state)
    assert s.success_rate == 1.0
    assert s.extra_time_to_goal_s == pytest.approx(4.1 - 0.9 / 0.22, abs=1e-4)


def test_stop_and_stay_makes_a_finished_robot_an_obstacle():
    # Robot 0 reaches its goal at x = 1 quickly; robot 1 later drives through that point.
    starts = [[0.5, 0, 0], [1.0, -2.0, math.pi / 2]]
    goals = [[1.0, 0], [1.0, 2.0]]
    on, _ = run(make_spec(SIM, starts, goals, stop_and_stay=True))
    assert np.asarray(on.status[0]).tolist() == [REACHED, COLLIDED]
    off, _ = run(make_spec(SIM, starts, goals, stop_and_stay=False))
    assert np.asarray(off.status[0]).tolist() == [REACHED, REACHED]


def test_team_success_counts_the_episodes_in_which_every_robot_succeeded():
    # Episode 0: robot 0 reaches its goal, robot 1 then drives into it (stop and stay): one of
    # two robots succeeds, the team does not. Episode 1: the same pair, far apart: both reach.
    bad = make_spec(SIM, [[0.5, 0, 0], [1.0, -2.0, math.pi / 2]], [[1.0, 0], [1.0, 2.0]])
    good = make_spec(SIM, [[0.5, 0, 0], [5.0, -2.0, math.pi / 2]], [[1.0, 0], [5.0, 2.0]])
    spec = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), bad, good)
    state, _ = run(spec, record=False)
    assert np.asarray(state.status).tolist() == [[REACHED, COLLIDED], [REACHED, REACHED]]
    s = summarise(spec, state)
    assert s.success_rate == 0.75 and s.team_success_rate == 0.5
    # Restricted to robot 0 (who succeeds in both), every "team" succeeds.
    assert summarise(spec, state, np.array([[True, False]] * 2)).team_success_rate == 1.0


def test_frozen_robot_never_moves_is_an_obstacle_and_is_not_counted():
    spec = make_spec(SIM, [[0, 0, 0], [1.5, 0, 0]], [[3, 0], [1.5, 0]], frozen=[False, True])
    state, traj = run(spec)
    assert np.asarray(state.status[0]).tolist() == [COLLIDED, FROZEN]
    assert np.allclose(np.asarray(traj.pose[:, 0, 1]), [1.5, 0, 0])
    s = summarise(spec, state)
    assert s.robots == 1 and s.collision_rate == 1.0


def test_timeout_at_the_time_limit():
    spec = make_spec(SIM, [[0, 0, 0]], [[1, 0]], controller="stationary", time_limit=2.0)
    state, traj = run(spec)
    status = np.asarray(traj.status[:, 0, 0])
    assert int(state.status[0, 0]) == TIMEOUT
    assert int(np.argmax(status == TIMEOUT)) == 20  # 2.0 s at 10 Hz
    assert np.all(status[:20] == TRAVELLING)


def test_default_time_limit_is_four_times_the_longest_straight_line_time():
    spec = make_spec(SIM, [[0, 0, 0], [0, 1, 0]], [[5, 0], [2, 1]])
    assert float(spec.time_limit[0]) == pytest.approx(4 * 4.9 / 0.22, rel=1e-6)
    short = make_spec(SIM, [[0, 0, 0]], [[0.5, 0]])
    assert float(short.time_limit[0]) == pytest.approx(SIM.min_time_limit)


def test_discrete_actions_turn_at_full_rate_left_and_right():
    spec = make_spec(SIM, [[0, 0, 0]] * 1 + [[5, 5, 0]], [[9, 0], [9, 5]])
    state = env.reset(SIM, spec, KEY)
    default = env.default_commands(SIM, spec, state)
    cmd, over = env.commands_from_actions(SIM, default, jnp.array([[env.TURN_LEFT, env.FOLLOW]]))
    assert np.asarray(over).tolist() == [[True, False]]
    assert np.allclose(np.asarray(cmd[0, 0]), [0.22, 2.84])
    cmd, _ = env.commands_from_actions(SIM, default, jnp.array([[env.TURN_RIGHT, env.FOLLOW]]))
    assert np.allclose(np.asarray(cmd[0, 0]), [0.22, -2.84])
    nxt, _ = step(SIM, spec, state, cmd, over)
    assert float(nxt.pose[0, 0, 2]) == pytest.approx(-0.284, abs=1e-6)
    assert float(nxt.pose[0, 0, 1]) < 0  # turning right moves to -y


def test_direct_commands_are_clipped_to_the_profile():
    spec = make_spec(SIM, [[0, 0, 0]], [[9, 0]])
    state = env.reset(SIM, spec, KEY)
    nxt, _ = step(SIM, spec, state, jnp.array([[[5.0, 9.0]]]), jnp.array([[True]]))
    assert float(nxt.pose[0, 0, 2]) == pytest.approx(0.284, abs=1e-6)
    assert float(jnp.linalg.norm(nxt.pose[0, 0, :2])) == pytest.approx(
        2 * 0.22 / 2.84 * math.sin(0.142), abs=1e-6
    )
    back, _ = step(SIM, spec, state, jnp.array([[[-1.0, 0.0]]]), jnp.array([[True]]))
    assert np.allclose(np.asarray(back.pose), np.asarray(state.pose))  # no reversing


def test_restrictiveness_counts_overridden_steps_while_travelling():
    spec = make_spec(SIM, [[0, 0, 0]], [[1, 0]])

    def every_third(params, inp, memory, key):
        over = (inp.state.step % 3 == 0)[:, None]
        return inp.default, over, memory

    state, _ = run(spec, policy=every_third, record=False)
    travel = int(state.stats.travel_steps[0, 0])
    assert travel == 41  # stops counting once the goal is reached
    assert int(state.stats.override_steps[0, 0]) == len(range(0, 41, 3))
    assert summarise(spec, state).restrictiveness == pytest.approx(14 / 41)


def test_observation_noise_has_the_configured_spread_and_does_not_touch_the_truth():
    sim = SimConfig(pos_noise=0.01, heading_noise=0.02)
    cfg = scenarios.make_config("difficult", num_agents=8)
    spec = scenarios.sample(KEY, cfg, sim, 512)
    state = env.reset(sim, spec, KEY)
    obs = np.asarray(env.observe(sim, state))
    err = obs - np.asarray(state.pose)
    err[..., 2] = np.remainder(err[..., 2] + np.pi, 2 * np.pi) - np.pi
    assert err[..., 0].std() == pytest.approx(0.01, rel=0.05)
    assert err[..., 1].std() == pytest.approx(0.01, rel=0.05)
    assert err[..., 2].std() == pytest.approx(0.02, rel=0.05)
    assert abs(err[..., :2].mean()) < 1e-3
    # Same state, same view; the next step draws afresh.
    assert np.array_equal(obs, np.asarray(env.observe(sim, state)))
    nxt, _ = jax.jit(env.step, static_argnums=0)(
        sim, spec, state, env.default_commands(sim, spec, state), jnp.zeros((512, 8), bool)
    )
    err2 = np.asarray(env.observe(sim, nxt)) - np.asarray(nxt.pose)
    assert not np.allclose(err2[..., :2], err[..., :2])


def test_padding_with_absent_robots_changes_nothing_for_the_real_ones():
    cfg = scenarios.make_config("moderate", num_agents=4)
    spec = scenarios.sample(KEY, cfg, SIM, 16)
    padded = pad_spec(spec, 7)
    a, _ = run(spec, record=False)
    b, _ = run(padded, record=False)
    assert np.array_equal(np.asarray(a.status), np.asarray(b.status[:, :4]))
    assert np.all(np.asarray(b.status[:, 4:]) == ABSENT)
    assert np.allclose(np.asarray(a.pose), np.asarray(b.pose[:, :4]), atol=1e-6)
    assert summarise(spec, a) == summarise(padded, b)


def test_a_batch_equals_its_episodes_run_alone():
    cfg = scenarios.make_config("moderate", num_agents=5)
    spec = scenarios.sample(KEY, cfg, SIM, 6)
    together, _ = run(spec, record=False)
    for k in (0, 3, 5):
        one = jax.tree_util.tree_map(lambda a, k=k: a[k : k + 1], spec)
        alone, _ = episodes.rollout(SIM, one, KEY, num_steps=env.max_steps(SIM, spec))
        assert np.array_equal(np.asarray(alone.status[0]), np.asarray(together.status[k]))
        assert np.allclose(np.asarray(alone.pose[0]), np.asarray(together.pose[k]), atol=1e-5)


@pytest.mark.parametrize("team", [("burger",), ("waffle_pi",), ("waffle_pi", "burger")])
def test_single_robot_goal_reaching_gets_to_random_goals_within_the_limit(team):
    # Goals anywhere, including right beside or behind the robot (inside its turning circle:
    # a waffle_pi's, 0.143 m, can hold a goal beyond the 0.1 m tolerance all round, and it
    # then slows onto the arc through the goal instead of circling it for ever).
    sim = SimConfig(team=tuple(PROFILES[name] for name in team))
    rng = np.random.default_rng(3)
    b = 400
    start = np.column_stack([np.zeros(b), np.zeros(b), rng.uniform(-np.pi, np.pi, b)])
    r = np.concatenate([rng.uniform(0.12, 0.4, b // 2), rng.uniform(0.4, 4.0, b - b // 2)])
    a = rng.uniform(-np.pi, np.pi, b)
    goal = np.column_stack([r * np.cos(a), r * np.sin(a)])
    from lrcam.controllers import controller_id
    from lrcam.scenarios.base import finish_spec

    spec = finish_spec(
        sim,
        jnp.asarray(start[:, None], jnp.float32),
        jnp.asarray(goal[:, None], jnp.float32),
        jnp.full((b, 1), controller_id("goal")),
        jnp.zeros((b, 1), bool),
        True,
    )
    state, _ = run(spec, sim, record=False)
    assert np.all(np.asarray(state.status) == REACHED)
    assert np.all(np.asarray(state.stats.finish_time[:, 0]) <= np.asarray(spec.time_limit))


def test_path_follower_visits_its_waypoints_and_ends_at_the_last():
    wps = [[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]
    spec = make_spec(SIM, [[0, 0, 0]], [wps[-1]], controller="path", waypoints=[wps])
    state, traj = run(spec)
    assert int(state.status[0, 0]) == REACHED
    xy = np.asarray(traj.pose[:, 0, 0, :2])
    for wp in wps:
        assert np.min(np.linalg.norm(xy - wp, axis=1)) < SIM.lookahead
    # Pure pursuit cuts corners a little but stays near the polyline.
    assert xy[:, 0].max() < 1.2 and xy[:, 1].max() < 1.2


def test_a_wanderer_keeps_regoaling_round_its_ring_and_survives_the_time_limit():
    # A 2 m square ring (8 m a lap, 36 s at v_max); 60 s: the ring's first point passes twice.
    ring = [[2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [0.0, 0.0]]
    spec = make_spec(SIM, [[0, 0.0, 0]], [ring[0]], controller="wanderer", waypoints=[ring],
                     time_limit=60.0)
    state, traj = run(spec)
    status = np.asarray(traj.status[:, 0, 0])
    assert not np.any(status == REACHED)  # its goal is never counted as reached
    assert np.all(status[:-1] == TRAVELLING) and status[-1] == SURVIVED
    assert len(status) - 1 == 600  # it travelled to the limit
    # Arrivals, counted from the poses alone: within the tolerance of the next ring point.
    xy, k, arrivals = np.asarray(traj.pose[:, 0, 0, :2]), 0, 0
    for p in xy:
        if np.linalg.norm(p - ring[k]) <= SIM.goal_tolerance:
            k, arrivals = (k + 1) % len(ring), arrivals + 1
    assert arrivals >= len(ring) + 1  # round the whole ring and on to its first point again
    assert int(state.waypoint[0, 0]) == arrivals % len(ring)  # the env's index agrees
    s = summarise(spec, state)
    assert (s.success_rate, s.timeout_rate, s.collision_rate) == (1.0, 0.0, 0.0)
    assert math.isnan(s.extra_time_to_goal_s)  # no goal, no time to it
    assert s.restrictiveness == 0.0


def test_six_robots_on_the_difficult_scenario_collide_with_default_controllers():
    cfg = scenarios.make_config("difficult", num_agents=6)
    spec = scenarios.sample(KEY, cfg, SIM, 64)
    state, _ = run(spec, record=False)
    s = summarise(spec, state)
    assert s.collision_rate > 0.9  # the problem is real
    assert s.success_rate < 0.1


def test_large_batches_and_teams_step():
    cfg = scenarios.make_config("difficult", num_agents=16, radius=3.0)
    spec = scenarios.sample(KEY, cfg, SIM, 4096)
    state, _ = episodes.rollout(SIM, spec, KEY, num_steps=3)
    assert state.pose.shape == (4096, 16, 3)
    assert np.all(np.asarray(state.step) == 3)


def test_chunked_run_equals_one_scan_of_the_exact_length_for_a_stateful_policy():
    """run_episodes runs fixed-size chunks and stops after the first at whose end nobody
    travels; finished robots idle, so the outcome, every tally of the stats and the (padded)
    recording equal one scan of exactly max_steps steps (LR-CAM's memory and the noise key
    travel across chunks)."""
    from lrcam.policies import make_policy

    cfg = scenarios.make_config("moderate", num_agents=4)
    spec = scenarios.sample(KEY, cfg, SIM, 5)
    n_steps = env.max_steps(SIM, spec)
    assert n_steps % episodes.ROLLOUT_CHUNK  # the last chunk runs past the limit
    pol = make_policy("lrcam", SIM)
    a, ta = episodes.run_episodes(SIM, spec, KEY, policy=pol.act, record=True, params=pol.params,
                             policy_init=pol.init)
    b, tb = episodes.rollout(SIM, spec, KEY, policy=pol.act, num_steps=n_steps, record=True,
                        params=pol.params, policy_init=pol.init)
    assert ta.pose.shape == tb.pose.shape == (n_steps + 1, 5, 4, 3)
    assert np.array_equal(np.asarray(a.status), np.asarray(b.status))
    assert np.allclose(np.asarray(a.pose), np.asarray(b.pose), atol=1e-5)
    assert np.array_equal(np.asarray(ta.overriding), np.asarray(tb.overriding))
    assert np.array_equal(np.asarray(ta.status), np.asarray(tb.status))
    assert summarise(spec, a) == summarise(spec, b)
    for tally_a, tally_b in zip(a.stats, b.stats, strict=True):
        assert np.array_equal(np.asarray(tally_a), np.asarray(tally_b), equal_nan=True)
    assert int(a.step[0]) < n_steps  # it stopped early: the last chunks were never run


def test_the_danger_radius_follows_the_footprints():
    """Issue 36's safety defect: two waffle_pi robots (footprint 0.22 m each) touch at 0.44 m,
    but d stayed 0.3 m whatever the profile. d = r_i + r_j + 0.09 m: the paper's 0.3 m for two
    burgers, exactly; 0.53 m for two waffle_pi, in the simulator, the HJ problem and the ROS
    node alike. An explicit danger_radius still wins."""
    from lrcam.config import DANGER_RADIUS_M, PROFILES, pair_danger_radius

    burger, waffle = PROFILES["burger"], PROFILES["waffle_pi"]
    assert SimConfig().danger_radius == DANGER_RADIUS_M == pair_danger_radius(burger, burger)
    sim = SimConfig(profile=waffle)
    assert sim.danger_radius == pytest.approx(0.53) == waffle.radius_m * 2 + 0.09
    assert SimConfig(profile=waffle, danger_radius=0.4).danger_radius == 0.4
    # Two waffles driving apart from 0.5 m: a collision (their footprints overlap at 0.44 m),
    # which the 0.3 m rule did not see; two burgers at 0.5 m are apart.
    spec = make_spec(sim, [[0, 0, np.pi], [0.5, 0, 0]], [[-3, 0], [3, 0]])
    state, info = env.step(sim, spec, env.reset(sim, spec, KEY), jnp.zeros((1, 2, 2)),
                           jnp.zeros((1, 2), bool))
    assert np.asarray(info.collided).all()
    burgers = SimConfig()
    spec = make_spec(burgers, [[0, 0, np.pi], [0.5, 0, 0]], [[-3, 0], [3, 0]])
    _, info = env.step(burgers, spec, env.reset(burgers, spec, KEY), jnp.zeros((1, 2, 2)),
                       jnp.zeros((1, 2), bool))
    assert not np.asarray(info.collided).any()


@pytest.mark.parametrize("name", ["burger", "waffle_pi"])
def test_the_ros_goal_follower_commands_what_the_goal_controller_does(name):
    """lrcam.ros.kinematics.goal_command (the ROS goal node's, one robot in plain floats) and
    the simulator's goal controller agree on random poses round a goal, inside the turning
    circle (where a waffle_pi slows onto the arc) and beyond it."""
    from lrcam.controllers import ControllerInput, goal_reaching
    from lrcam.ros.kinematics import goal_command

    sim = SimConfig(profile=PROFILES[name])
    p = sim.profile
    rng = np.random.default_rng(7)
    r = np.concatenate([rng.uniform(0.1, 0.35, 300), rng.uniform(0.35, 3.0, 100)])
    a = rng.uniform(-np.pi, np.pi, 400)
    pose = np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(-np.pi, np.pi, 400)])
    goal = np.zeros((400, 2))
    ours = np.asarray(goal_reaching(ControllerInput(
        jnp.asarray(pose[:, None], jnp.float32), jnp.asarray(goal[:, None], jnp.float32),
        jnp.asarray(goal[:, None], jnp.float32), jnp.zeros(400), sim)))[:, 0]
    ros = np.asarray([goal_command(tuple(q), (0.0, 0.0), p.v_max, p.w_max, sim.goal_gain,
                                   sim.goal_tolerance)[:2] for q in pose])
    assert np.allclose(ours, ros, atol=2e-4), np.abs(ours - ros).max(axis=0)
    slowed = ours[:, 0] < p.v_max - 1e-6
    assert slowed.any() == (name == "waffle_pi")  # only a turning circle beyond the tolerance
    assert np.all(np.abs(ours[slowed, 1]) == np.float32(p.w_max))
