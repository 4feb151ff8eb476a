"""The PettingZoo adapter: API conformance, observation layout, rewards, agreement with the
batched simulator, seeding."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import jax
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from helpers import make_spec
from lrcam import env as lenv
from lrcam import episodes
from lrcam.config import SimConfig
from lrcam.dynamics import relative_state
from lrcam.interfaces import LrcamParallelEnv
from lrcam.rewards import COLLISION_REWARD, DEVIATION_PENALTY, GOAL_REWARD, distance_reward

EXACT = SimConfig(pos_noise=0.0, heading_noise=0.0)
FROZEN_WARNING = "No agents present but not all possible_agents are terminated or truncated"


def write_layout(path: Path, robots: list[dict], **top: object) -> str:
    lines = [f"{k} = {str(v).lower() if isinstance(v, bool) else v}" for k, v in top.items()]
    for r in robots:
        lines.append("[[robot]]")
        for k, v in r.items():
            lines.append(f"{k} = {str(v).lower() if isinstance(v, bool) else v}")
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def api_test_warnings(env: LrcamParallelEnv) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # On a 0.8 m circle every episode ends within 4 x 1.8 m / 0.22 m/s = 33 s (330 steps).
        parallel_api_test(env, num_cycles=400)
    return [str(w.message) for w in caught]


@pytest.mark.parametrize("n", [2, 4])
def test_parallel_api(n: int) -> None:
    env = LrcamParallelEnv("difficult", num_agents=n, radius=0.8)
    assert env.possible_agents == [f"robot_{i}" for i in range(n)]
    assert api_test_warnings(env) == []
    assert env.observation_space("robot_0").shape == (2 + 3 * (n - 1),)
    assert env.action_space("robot_0").n == 3


def test_parallel_api_with_a_frozen_robot() -> None:
    env = LrcamParallelEnv("difficult", num_agents=4, num_frozen=1, radius=0.8)
    caught = api_test_warnings(env)
    # A frozen robot is never an agent, so it never ends terminated or truncated: the API test
    # says so (and nothing else).
    assert caught and set(caught) == {FROZEN_WARNING}
    _, infos = env.reset(seed=5)
    status = np.asarray(env.sim_state.status[0])
    frozen = [a for a, s in zip(env.possible_agents, status, strict=True) if s == lenv.FROZEN]
    assert len(frozen) == 1 and frozen[0] not in env.agents and len(env.agents) == 3
    assert set(infos) == set(env.agents)


def test_observation_layout_matches_relative_state(tmp_path: Path) -> None:
    path = write_layout(
        tmp_path / "three.toml",
        [
            {"start": [0.0, 0.0, math.pi / 2], "goal": [1.0, 1.0]},
            {"start": [1.0, 0.0, 0.0], "goal": [-1.0, 0.5]},
            {"start": [-0.5, 1.5, -2.0], "goal": [0.3, -1.0]},
        ],
    )
    env = LrcamParallelEnv("custom", sim=EXACT, path=path)
    obs, _ = env.reset(seed=0)
    assert env.agents == ["robot_0", "robot_1", "robot_2"]
    assert all(o.dtype == np.float32 and o.shape == (8,) for o in obs.values())
    # By hand: robot 0 sits at the origin facing +y (left is -x).
    o0 = obs["robot_0"]
    np.testing.assert_allclose(o0[:2], [1.0, -1.0], atol=1e-6)  # goal (1, 1): ahead 1, right 1
    np.testing.assert_allclose(o0[2:5], [0.0, -1.0, -math.pi / 2], atol=1e-6)  # robot 1
    np.testing.assert_allclose(
        o0[5:8], [1.5, 0.5, 1.5 * math.pi - 2.0], atol=1e-6
    )  # robot 2 (wrapped)
    # Every agent: own goal in the body frame, then x_ij for j != i in index order.
    start = np.asarray(env.episode_spec.start[0])
    goal = np.asarray(env.episode_spec.goal[0])
    for i in range(3):
        o = obs[f"robot_{i}"]
        g = relative_state(start[i], np.array([*goal[i], 0.0], np.float32))
        np.testing.assert_allclose(o[:2], np.asarray(g)[:2], atol=1e-6)
        others = [j for j in range(3) if j != i]
        for slot, j in enumerate(others):
            x_ij = np.asarray(relative_state(start[i], start[j]))
            np.testing.assert_allclose(o[2 + 3 * slot : 5 + 3 * slot], x_ij, atol=1e-6)
        assert env.observation_space(f"robot_{i}").contains(o)


def test_observations_of_others_are_noisy_own_pose_true(tmp_path: Path) -> None:
    robots = [
        {"start": [0.0, 0.0, 0.3], "goal": [1.0, 1.0]},
        {"start": [1.0, 0.0, 0.0], "goal": [-1.0, 0.5]},
    ]
    path = write_layout(tmp_path / "two.toml", robots)
    noisy = LrcamParallelEnv("custom", path=path)  # default noise: 0.01 m, 0.01 rad
    exact = LrcamParallelEnv("custom", sim=EXACT, path=path)
    o_noisy, _ = noisy.reset(seed=1)
    o_exact, _ = exact.reset(seed=1)
    before = {}
    for a in ("robot_0", "robot_1"):
        # The goal is seen from the robot's own (true) pose: no noise.
        np.testing.assert_allclose(o_noisy[a][:2], o_exact[a][:2], atol=1e-6)
        before[a] = o_noisy[a][2:] - o_exact[a][2:]
        assert 1e-4 < np.abs(before[a]).max() < 0.3
    # Default controllers do not look, so both episodes move alike; each step draws anew.
    after, *_ = noisy.step({"robot_0": 0, "robot_1": 0})
    after_exact, *_ = exact.step({"robot_0": 0, "robot_1": 0})
    for a in ("robot_0", "robot_1"):
        np.testing.assert_allclose(after[a][:2], after_exact[a][:2], atol=1e-6)
        assert not np.allclose(after[a][2:] - after_exact[a][2:], before[a], atol=1e-6)


def test_zero_actions_reproduce_the_batched_simulator() -> None:
    env = LrcamParallelEnv("difficult", num_agents=4, num_frozen=1)
    env.reset(seed=3)
    spec = env.episode_spec
    steps, finished_at = 0, {}
    while env.agents:
        _, _, term, trunc, _ = env.step({a: 0 for a in env.agents})
        steps += 1
        finished_at.update({a: steps for a in term if term[a] or trunc[a]})
    ref, _ = episodes.run_episodes(env.sim, spec, jax.random.key(0))
    ours = env.sim_state
    np.testing.assert_array_equal(np.asarray(ours.status), np.asarray(ref.status))
    np.testing.assert_allclose(np.asarray(ours.pose), np.asarray(ref.pose), atol=1e-5)
    np.testing.assert_allclose(
        np.asarray(ours.stats.finish_time), np.asarray(ref.stats.finish_time), atol=1e-5
    )
    # Default controllers on the difficult scenario collide; the agents that collided left
    # `agents` on the step the simulator records.
    status = np.asarray(ref.status[0])
    assert np.any(status == lenv.COLLIDED)
    for a, k in finished_at.items():
        i = env.possible_agents.index(a)
        if status[i] == lenv.COLLIDED:
            assert math.isclose(float(ref.stats.finish_time[0, i]), k * env.sim.dt, abs_tol=1e-5)
    # The same episode through reset(options={"spec": ...}) on another instance.
    other = LrcamParallelEnv("difficult", num_agents=4)
    obs, _ = other.reset(seed=99, options={"spec": spec})
    assert other.episode_spec is spec and set(obs) == set(env.possible_agents) - {
        env.possible_agents[int(np.flatnonzero(status == lenv.FROZEN)[0])]
    }


def test_distance_reward_terms_batched() -> None:
    sim = EXACT
    # Episode 0: robot 0 turns while robot 1 is 2 m away; episode 1: the same robots 0.25 m
    # apart (inside d), with no collision flagged, to exercise the danger term alone.
    spec = make_spec(sim, [[0, 0, 0], [2, 0, 0]], [[1, 1], [3, 1]])
    close = make_spec(sim, [[0, 0, 0], [0.25, 0, 0]], [[1, 1], [3, 1]])
    spec = jax.tree_util.tree_map(lambda a, b: np.concatenate([a, b]), spec, close)
    state = lenv.reset(sim, spec, jax.random.key(0))
    action = np.array([[1, 0], [2, 0]])
    no = np.zeros((2, 2), bool)
    info = lenv.StepInfo(reached=no, collided=no, timed_out=no, done=np.zeros(2, bool),
                         survived=no)
    r = np.asarray(distance_reward(sim, spec, state, state, action, info, k=4.0))
    np.testing.assert_allclose(r[0], [DEVIATION_PENALTY, 0.0])
    np.testing.assert_allclose(r[1], [4.0 * (0.25 - sim.danger_radius)] * 2, rtol=1e-5)
    hit = no.copy()
    hit[1, 0] = True
    info = info._replace(collided=hit, reached=~hit & np.array([[False, False], [False, True]]))
    r = np.asarray(distance_reward(sim, spec, state, state, action, info))
    np.testing.assert_allclose(r[1], [COLLISION_REWARD, GOAL_REWARD])


def test_collision_gives_minus_300(tmp_path: Path) -> None:
    path = write_layout(
        tmp_path / "head_on.toml",
        [
            {"start": [-0.4, 0.0, 0.0], "goal": [1.0, 0.0]},
            {"start": [0.4, 0.0, math.pi], "goal": [-1.0, 0.0]},
        ],
    )
    env = LrcamParallelEnv("custom", sim=EXACT, path=path)
    env.reset(seed=0)
    history = []
    while env.agents:
        history.append(env.step({a: 0 for a in env.agents}))
    _, rew, term, trunc, infos = history[-1]
    assert rew == {"robot_0": COLLISION_REWARD, "robot_1": COLLISION_REWARD}
    assert term == {"robot_0": True, "robot_1": True} and not any(trunc.values())
    assert all(i["status"] == "collided" for i in infos.values())
    # Following the default controller before that costs nothing.
    assert all(r == 0.0 for step in history[:-1] for r in step[1].values())
    # They close at 2 v_max: from 0.8 m to under d = 0.3 m takes ceil(0.5 / 0.044) steps.
    assert len(history) == math.ceil(0.5 / (2 * EXACT.profile.v_max * EXACT.dt))


def test_reaching_the_goal_gives_plus_300_and_turning_alone_minus_5(tmp_path: Path) -> None:
    path = write_layout(
        tmp_path / "alone.toml",
        [
            {"start": [0.0, 0.0, 0.0], "goal": [0.5, 0.0]},
            {"start": [0.0, 3.0, 0.0], "frozen": True},  # a far obstacle: 3 m away
        ],
    )
    env = LrcamParallelEnv("custom", sim=EXACT, path=path)
    obs, _ = env.reset(seed=0)
    assert env.agents == ["robot_0"]
    _, rew, term, _, _ = env.step({"robot_0": 1})  # turning while nothing is near
    assert rew == {"robot_0": DEVIATION_PENALTY} and term == {"robot_0": False}
    _, rew, _, _, _ = env.step({"robot_0": 2})
    assert rew == {"robot_0": DEVIATION_PENALTY}
    rewards = []
    while env.agents:
        _, rew, term, trunc, infos = env.step({"robot_0": 0})
        rewards.append(rew["robot_0"])
    assert rewards[-1] == GOAL_REWARD and all(r == 0.0 for r in rewards[:-1])
    assert term == {"robot_0": True} and trunc == {"robot_0": False}
    assert infos["robot_0"]["status"] == "reached"
    assert env.step({}) == ({}, {}, {}, {}, {})


def test_turning_near_another_robot_costs_nothing_and_timeouts_truncate(tmp_path: Path) -> None:
    path = write_layout(
        tmp_path / "near.toml",
        [
            {"start": [0.0, 0.0, 0.0], "goal": [2.0, 0.0]},
            {"start": [0.0, 0.8, 0.0], "frozen": True},  # 0.8 m < 1 m: a possible danger
        ],
        time_limit=0.5,
    )
    env = LrcamParallelEnv("custom", sim=EXACT, path=path)
    env.reset(seed=0)
    for _ in range(5):
        _, rew, term, trunc, infos = env.step({"robot_0": 1})
        assert rew == {"robot_0": 0.0}
    assert trunc == {"robot_0": True} and term == {"robot_0": False}
    assert infos["robot_0"]["status"] == "timeout" and env.agents == []


def test_seeded_reset_is_reproducible() -> None:
    env = LrcamParallelEnv("moderate", num_agents=4)
    rng = np.random.default_rng(0)
    script = [
        {f"robot_{i}": int(a) for i, a in enumerate(rng.integers(0, 3, 4))} for _ in range(20)
    ]

    def play(seed: int) -> list:
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for actions in script:
            if not env.agents:
                break
            out.append(env.step({a: actions[a] for a in env.agents}))
        return out

    first, again, other = play(11), play(11), play(12)
    assert len(first) == len(again)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_equal(a, b)
    assert not np.allclose(first[0]["robot_0"], other[0]["robot_0"])
    # Without a seed, the next reset is a new episode.
    env.reset(seed=11)
    o1, _ = env.reset()
    np.testing.assert_raises(AssertionError, np.testing.assert_equal, o1, first[0])


def test_render_and_bad_input(tmp_path: Path) -> None:
    env = LrcamParallelEnv("difficult", num_agents=2, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img is not None and img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.std() > 0
    with pytest.raises(ValueError, match="action of robot_0"):
        env.step({"robot_0": 3})
    with pytest.raises(ValueError, match="unknown agent"):
        env.step({"robot_9": 0})
    with pytest.raises(ValueError, match="render mode"):
        LrcamParallelEnv("difficult", render_mode="human")
    with pytest.raises(ValueError, match="unknown scenario"):
        LrcamParallelEnv("nowhere")
    with pytest.raises(ValueError, match="number of agents"):
        LrcamParallelEnv("difficult", num_agents=0)


def test_a_robot_that_left_the_arena_is_reported_far_away(tmp_path: Path) -> None:
    path = write_layout(
        tmp_path / "leave.toml",
        [
            {"start": [0.0, 0.0, 0.0], "goal": [0.1, 0.0]},
            {"start": [0.0, 2.0, 0.0], "goal": [3.0, 2.0]},
        ],
        stop_and_stay=False,
    )
    env = LrcamParallelEnv("custom", sim=EXACT, path=path)
    env.reset(seed=0)
    obs, _, term, _, _ = env.step({"robot_0": 0, "robot_1": 0})
    assert term == {"robot_0": True, "robot_1": False} and env.agents == ["robot_1"]
    np.testing.assert_allclose(obs["robot_1"][2:5], [1.0e4, 0.0, 0.0])
