"""Real timing (lrcam.latency, lrcam.prediction): delays and rate limits in the simulator, the
layer's prediction of the present, the default controllers under a command delay, and the
options' errors."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import make_spec
from lrcam import env, prediction, protocol, scenarios
from lrcam.cli import main
from lrcam.config import PROFILES, SimConfig, load_profile
from lrcam.evaluation import run_policy
from lrcam.policies import make_policy

BURGER = PROFILES["burger"]
LIMITED = dataclasses.replace(BURGER, accel_max=1.0, alpha_max=4.0)


def _drive(sim: SimConfig, commands: np.ndarray, n: int = 3, steps: int = 30):
    """Poses [T+1, N, 3] and states of robots far apart driven by ``commands`` [T, N, 2]."""
    starts = [[4.0 * i, 0.0, 0.3 * i] for i in range(n)]
    spec = make_spec(sim, starts, [[4.0 * i, 50.0] for i in range(n)], time_limit=100.0)
    st = env.reset(sim, spec, jax.random.key(0))
    poses, states = [np.asarray(st.pose[0])], [st]
    for t in range(steps):
        st, _ = env.step_jit(sim, spec, st, jnp.asarray(commands[t][None]), jnp.zeros((1, n), bool))
        poses.append(np.asarray(st.pose[0]))
        states.append(st)
    return np.stack(poses), states, spec


def _random_commands(seed: int, steps: int = 30, n: int = 3) -> np.ndarray:
    r = np.random.default_rng(seed)
    v = r.uniform(0.0, BURGER.v_max, (steps, n))
    w = r.uniform(-BURGER.w_max, BURGER.w_max, (steps, n))
    return np.stack([v, w], axis=-1).astype(np.float32)


@pytest.mark.parametrize("k", [1, 3])
def test_a_command_delay_shifts_the_motion_by_whole_periods(k):
    cmds = _random_commands(1)
    ideal, _, _ = _drive(SimConfig(), cmds)
    late, _, _ = _drive(SimConfig(cmd_delay=round(k * 0.1, 1)), cmds)
    # The first k steps the robots wait (stops in flight), then they replay the ideal motion.
    np.testing.assert_allclose(late[: k + 1], np.broadcast_to(ideal[0], late[: k + 1].shape),
                               atol=1e-6)
    np.testing.assert_allclose(late[k:], ideal[: len(ideal) - k], atol=1e-5)


def test_rate_limits_bound_each_change_and_reach_the_command():
    sim = SimConfig(profile=LIMITED)
    cmds = _random_commands(2, steps=40)
    cmds[20:] = [BURGER.v_max, BURGER.w_max]  # then hold one command
    _, states, _ = _drive(sim, cmds, steps=40)
    vel = np.stack([np.asarray(s.timing.vel[0]) for s in states])  # [T+1, N, 2]
    step = np.abs(np.diff(vel, axis=0))
    assert step[..., 0].max() <= 1.0 * 0.1 + 1e-6 and step[..., 1].max() <= 4.0 * 0.1 + 1e-6
    assert step[..., 1].max() > 0.39  # the limit binds
    # Full turn rate from anywhere within [-w_max, w_max] takes at most 2 w_max / (4 dt) steps.
    np.testing.assert_allclose(vel[-1], np.broadcast_to([BURGER.v_max, BURGER.w_max], (3, 2)),
                               atol=1e-5)
    # The arc of each step is the one of the (v, w) it drove.
    pose = np.stack([np.asarray(s.pose[0]) for s in states])
    chord = np.linalg.norm(np.diff(pose[..., :2], axis=0), axis=-1)
    assert np.all(chord <= vel[1:, :, 0] * 0.1 + 1e-6)


def test_the_view_is_the_pose_of_obs_delay_ago():
    sim = SimConfig(obs_delay=0.3)
    poses, states, _ = _drive(sim, _random_commands(3))
    for t in (0, 2, 3, 17, 30):
        seen = prediction.view(sim, states[t])
        np.testing.assert_array_equal(np.asarray(seen.pose[0]), poses[max(t - 3, 0)])
        assert seen.timing.past.shape[-2] == 0  # the poses in between are not given away
    assert prediction.view(SimConfig(), states[5]) is states[5]


@pytest.mark.parametrize("sim", [SimConfig(obs_delay=0.2, cmd_delay=0.1),
                                 SimConfig(obs_delay=0.3, profile=LIMITED),
                                 SimConfig(cmd_delay=0.3, profile=LIMITED)])
def test_the_present_predicted_from_the_view_is_the_state_the_command_meets(sim):
    """Every robot runs the layer: what it drove since the view and the commands in flight give
    the pose at step t + K_c exactly (noise aside, and these poses carry none)."""
    cmds = _random_commands(4, steps=30)
    poses, states, spec = _drive(sim, cmds, steps=30)
    k_c = sim.cmd_steps
    for t in (4, 11, 25):
        guess = prediction.present(sim, spec, prediction.view(sim, states[t]))
        np.testing.assert_allclose(np.asarray(guess.pose[0]), poses[t + k_c], atol=2e-5)
        np.testing.assert_allclose(np.asarray(guess.timing.vel[0]),
                                   np.asarray(states[t + k_c].timing.vel[0]), atol=2e-5)


def test_robots_the_layer_does_not_command_are_predicted_at_their_seen_twist():
    sim = SimConfig(obs_delay=0.2, cmd_delay=0.1)
    poses, states, spec = _drive(sim, _random_commands(5), steps=30)
    spec = spec._replace(filtered=jnp.asarray([[True, False, True]]))
    t = 12
    seen = prediction.view(sim, states[t])
    guess = np.asarray(prediction.present(sim, spec, seen).pose[0])
    v, w = np.asarray(prediction.seen_velocity(sim, seen.timing)[0, 1])
    expect = np.asarray(seen.pose[0, 1])
    for _ in range(3):  # K_o + K_c periods on the arc of the seen (v, w)
        from lrcam.dynamics import unicycle_step
        expect = np.asarray(unicycle_step(jnp.asarray(expect), v, w, 0.1))
    np.testing.assert_allclose(guess[1], expect, atol=1e-5)
    np.testing.assert_allclose(guess[[0, 2]], poses[t + 1][[0, 2]], atol=2e-5)


@pytest.mark.parametrize("cmd_delay", [0.1, 0.3])
def test_goal_controllers_reach_a_goal_behind_them_under_a_command_delay(cmd_delay):
    """A goal straight behind, a little to either side, with the opposite full turn in flight
    (as an override leaves it): a controller that turned towards the side would swing past
    "behind" and back for ever, drifting away from the goal; this one turns left there."""
    sim = SimConfig(cmd_delay=cmd_delay)
    offsets = np.linspace(-0.25, 0.25, 11)
    starts = [[4.0 * k, 0.0, 0.0] for k in range(len(offsets))]
    goals = [[4.0 * k - 2.0 * math.cos(a), -2.0 * math.sin(a)] for k, a in enumerate(offsets)]
    spec = make_spec(sim, starts, goals, time_limit=30.0)
    st = env.reset(sim, spec, jax.random.key(0))
    away = np.where(offsets > 0, BURGER.w_max, -BURGER.w_max)  # turning from the goal's side
    queue = np.broadcast_to(np.stack([np.full_like(away, BURGER.v_max), away], -1)[None, :, None],
                            st.timing.queue.shape)
    st = st._replace(timing=st.timing._replace(queue=jnp.asarray(queue, jnp.float32)))
    none = jnp.zeros((1, len(offsets)), bool)
    for _ in range(300):
        st, _ = env.step_jit(sim, spec, st, env.default_commands_jit(sim, spec, st), none)
    assert np.all(np.asarray(st.status[0]) == env.REACHED), np.asarray(st.status[0])


def test_lrcam_predicting_the_present_keeps_teams_apart_with_delays():
    """Random dense squares of 16 robots, poses 0.2 s old and commands 0.1 s late: behind its
    prediction no pair of lrcam's robots touches; deciding on the late poses, some do (14 of
    these 128 robots)."""
    sim = SimConfig(obs_delay=0.2, cmd_delay=0.1)
    cfg = scenarios.make_config("random", num_agents=16, preset="dense")
    spec = scenarios.sample(jax.random.key(5), cfg, sim, 8)
    runs = {}
    for predict in (True, False):
        policy = make_policy("lrcam", sim, predict=predict)
        state, _ = run_policy(policy, sim, spec, jax.random.key(4))
        runs[predict] = int(np.sum(np.asarray(state.status) == env.COLLIDED))
    assert runs[True] == 0
    assert runs[False] > 0


def test_the_margin_keeps_lrcam_off_a_robot_it_does_not_command_under_delays():
    """One lrcam robot crossing a square past a wanderer it does not command (outside
    ``filtered``; its present is predicted at the twist it was seen with, while it swings its
    turn rate between its ring's points), poses 0.3 s old and commands 0.1 s late: from every
    start whose predicted V clears the margin m_j (0.594 m here, lrcam.shield.unseen) and eps,
    the shield's robot never touches it; without the margin it does in some starts."""
    from lrcam import reachability as hj
    from lrcam.controllers import controller_id
    from lrcam.dynamics import relative_state
    from lrcam.scenarios.base import finish_spec
    from lrcam.shield.unseen import unseen_margins

    sim = SimConfig(obs_delay=0.3, cmd_delay=0.1)
    rng = np.random.default_rng(0)
    b = 384
    start, goal = np.zeros((b, 2, 3)), np.zeros((b, 2, 2))
    y = rng.uniform(-0.5, 0.5, (2, b))
    start[:, 0] = np.column_stack([np.full(b, -1.5), y[0], rng.uniform(-0.3, 0.3, b)])
    goal[:, 0] = np.column_stack([np.full(b, 1.5), y[1]])
    a, r = rng.uniform(-np.pi, np.pi, b), rng.uniform(0.8, 1.5, b)
    start[:, 1] = np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(-np.pi, np.pi, b)])
    goal[:, 1] = -start[:, 1, :2]
    ctrl = jnp.asarray([[controller_id("goal"), controller_id("wanderer")]] * b, jnp.int32)
    spec = finish_spec(sim, jnp.asarray(start, jnp.float32), jnp.asarray(goal, jnp.float32),
                       ctrl, jnp.zeros((b, 2), bool), True, time_limit=30.0,
                       filtered=jnp.asarray(np.tile([True, False], (b, 1))))
    table = hj.load_table(sim.profile, sim.danger_radius)
    margin = float(unseen_margins(sim, table)[0])
    assert margin == pytest.approx(0.594, abs=2e-3)
    v0 = np.asarray(hj.values(table, relative_state(spec.start[:, 0], spec.start[:, 1])))
    fair = v0 > margin + hj.filter_eps(table, sim.profile, sim.dt)
    assert fair.mean() > 0.6
    hits = {}
    for on in (True, False):
        state, _ = run_policy(make_policy("lrcam", sim, unseen_margin=on), sim, spec,
                              jax.random.key(1))
        hits[on] = int(np.sum(np.asarray(state.status[:, 0])[fair] == env.COLLIDED))
    assert hits[True] == 0
    assert hits[False] > 0


def test_the_layer_is_given_the_view():
    sim = SimConfig(obs_delay=0.1)
    _, states, spec = _drive(sim, _random_commands(6), steps=5)
    inp = protocol.observed_input(sim, spec, states[5], jnp.zeros((1, 3, 2)))
    np.testing.assert_array_equal(np.asarray(inp.state.pose), np.asarray(states[4].pose))


def test_profile_rate_limits_load_and_are_checked(tmp_path):
    path = tmp_path / "slow.toml"
    path.write_text('v_max = 0.22\nw_max = 2.84\naccel_max = 2.5\nalpha_max = 3.2\n')
    p = load_profile(str(path))
    assert (p.accel_max, p.alpha_max) == (2.5, 3.2)
    assert load_profile("waffle_pi", alpha_max=1.5).name == "waffle_pi"
    assert math.isinf(load_profile("burger").accel_max)
    with pytest.raises(ValueError, match="alpha_max must be a positive number or inf, got -1"):
        load_profile("burger", alpha_max=-1)
    for kw, msg in [({"obs_delay": 0.05}, "obs_delay must be a whole number of control periods"),
                    ({"cmd_delay": 2.5}, r"cmd_delay must be a number in \[0, 2\], got 2.5")]:
        with pytest.raises(ValueError, match=msg):
            SimConfig(**kw)
    assert SimConfig(obs_delay=0.2).obs_steps == 2 and not SimConfig().timed


@pytest.mark.parametrize(("argv", "message"), [
    (["evaluate", "--obs-delay", "0.25"], "--obs-delay must be a whole number of control "
     "periods (dt = 0.1 s), got 0.25"),
    (["evaluate", "--cmd-delay", "-0.1"], "--cmd-delay: must be >= 0, got -0.1"),
    (["simulate", "--cmd-delay", "3"], "--cmd-delay must be a number in [0, 2], got 3"),
    (["evaluate", "--alpha-max", "0"], "--alpha-max: must be a positive number or inf, got 0"),
])
def test_timing_flags_refuse_bad_values_in_one_line(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
