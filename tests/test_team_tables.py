"""The HJ layers on a team of mixed robot models (lrcam.shield.team): each pair's value is its
own pair table's, a pair whose other robot is faster is read on that robot's table (the slower
one as its pursuer), the pursuer's helping command against a hand-stepped computation; on many
random crossings of a burger and a waffle_pi hj-pairwise never lets the pair collide, and
LR-CAM keeps mixed circles and dense squares apart; against a scene's obstacles each robot is
weighed as a team of its own model would be."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import make_spec
from lrcam import env, episodes, obstacles, robots, scenarios
from lrcam import reachability as hj
from lrcam.config import PROFILES, SimConfig
from lrcam.dynamics import relative_state, reversed_relative_state, unicycle_step
from lrcam.env import COLLIDED
from lrcam.evaluation import run_policy
from lrcam.policies import make_policy
from lrcam.shield.frame import pair_states
from lrcam.shield.team import load_team_tables

BURGER, WAFFLE = PROFILES["burger"], PROFILES["waffle_pi"]
TEAM = SimConfig(team=(BURGER, WAFFLE, WAFFLE), pos_noise=0.0, heading_noise=0.0)


def test_each_pair_reads_its_own_table_and_the_slower_robot_leaves_a_faster_one_be():
    tables, eps = load_team_tables(TEAM)
    assert [m.name for m in tables.models] == ["burger", "waffle_pi"]
    assert tables.tables[1] is None  # burger evading waffle_pi: no finite tube
    shipped = {(a, b): hj.load_pair_table(a, b) for a, b in (
        (BURGER, BURGER), (WAFFLE, WAFFLE), (WAFFLE, BURGER))}
    assert eps == max(hj.filter_eps(t, a, TEAM.dt) for (a, _), t in shipped.items())
    rng = np.random.default_rng(0)
    n = 6  # robots: burger, waffle, waffle, burger, waffle, waffle
    starts = np.column_stack([rng.uniform(-0.8, 0.8, (n, 2)), rng.uniform(-math.pi, math.pi, n)])
    spec = make_spec(TEAM, starts, starts[:, :2] + 5.0)
    state = env.reset(TEAM, spec, jax.random.key(0))
    x, v, nb = pair_states(TEAM, spec, state, tables)
    x, v, robot = np.asarray(x[0]), np.asarray(v[0]), np.asarray(nb.robot[0])
    for i in range(n):
        for m in range(v.shape[1]):
            j = robot[i, m]
            if j == i:
                assert v[i, m] == np.inf
                continue
            mi, mj = TEAM.robot(i), TEAM.robot(j)
            if mi == BURGER and mj == WAFFLE:  # the waffle's to keep apart: on its table
                back = np.asarray(reversed_relative_state(jnp.asarray(x[i, m])))
                want = float(hj.lookup(shipped[(WAFFLE, BURGER)], back[None])[0][0])
            else:
                want = float(hj.lookup(shipped[(mi, mj)], x[i, m][None])[0][0])
            assert v[i, m] == pytest.approx(want, abs=1e-5), (i, j)


def test_a_burger_and_a_waffle_pi_crossing_at_any_angle_never_collide():
    """Random crossings (any angle, any offset), each robot to its goal with its default
    controller: without a layer most collide; with hj-pairwise none does, the waffle_pi taking
    over in every one (its guarantee) and the burger helping in some."""
    sim = SimConfig(team=(BURGER, WAFFLE))
    rng = np.random.default_rng(1)
    trials = 48
    angle = rng.uniform(math.radians(30), math.pi, trials)
    offset = rng.uniform(-0.15, 0.15, trials)
    starts, goals = [], []
    for a, o in zip(angle, offset, strict=True):  # robot 1 heads at angle a to robot 0
        u0, u1 = np.array([1.0, 0.0]), np.array([math.cos(a), math.sin(a)])
        meet = np.array([0.0, o])
        starts.append([[*(meet - 2.2 * u0), 0.0], [*(-2.2 * u1), a]])
        goals.append([meet + 2.2 * u0, 2.2 * u1])
    specs = [make_spec(sim, st, gl) for st, gl in zip(starts, goals, strict=True)]
    spec = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *specs)
    outcome = {}
    for name in ("none", "hj-pairwise"):
        policy = make_policy(name, sim)
        state, traj = episodes.rollout(sim, spec, jax.random.key(2), policy.act, 200,
                                       record=True, params=policy.params,
                                       policy_init=policy.init)
        outcome[name] = (np.asarray(state.status), np.asarray(traj.overriding))
    assert (outcome["none"][0] == COLLIDED).any(axis=1).mean() > 0.5  # a real conflict
    status, overriding = outcome["hj-pairwise"]
    assert not (status == COLLIDED).any()
    conflict = (outcome["none"][0] == COLLIDED).any(axis=1)
    assert overriding[:, conflict, 1].any(axis=0).all() and overriding[..., 0].any()


@pytest.mark.parametrize("circling", [False, True])
def test_each_robot_weighs_the_obstacles_as_a_team_of_its_own_model_would(circling):
    """The obstacle layer on a burger/waffle_pi team: each robot's candidates, and their
    margins to walls and a pillar, are those a team of its model alone gets (its own speeds,
    obstacle radius 0.15 or 0.265 m, obstacle table or turning circle); a waffle_pi's differ
    from a burger's at the same pose."""
    from lrcam.shield import scene

    mixed = SimConfig(team=(BURGER, WAFFLE), pos_noise=0.0, heading_noise=0.0)
    alone = {m.name: SimConfig(profile=m, pos_noise=0.0, heading_noise=0.0)
             for m in (BURGER, WAFFLE)}
    walls = np.asarray([[-3.0, -1.2, 3.0, -1.2], [-3.0, 1.2, 3.0, 1.2], [1.5, -1.2, 1.5, 0.2]])
    room = obstacles.stack([(walls, np.asarray([[-0.8, 0.4, 0.25]]))])
    rng = np.random.default_rng(7)
    n = 8
    pose = np.column_stack([rng.uniform(-2.8, 2.8, n), rng.uniform(-0.9, 0.9, n),
                            rng.uniform(-math.pi, math.pi, n)])
    spec = make_spec(mixed, pose, pose[:, :2])._replace(obstacles=room)
    rule = ((1.0, 0.0), (1.0, 1.0), (1.0, -1.0), (0.0, 0.5)) if not circling else (
        (1.0, 0.0), (1.0, 1.0), (1.0, -1.0))
    command = jnp.asarray(rng.uniform([0, -1], [0.2, 1], (1, n, 2)), jnp.float32)
    p = jnp.asarray(pose[None], jnp.float32)

    def margins(sim):
        cand = scene.candidates(sim, rule, command)
        return np.asarray(cand), np.asarray(scene.scene_margins(sim, spec, p, cand, circling))

    got_c, got = margins(mixed)
    own = {name: margins(sim) for name, sim in alone.items()}
    for i in range(n):
        name = mixed.robot(i).name
        assert alone[name].obstacle_radius == pytest.approx(
            float(np.asarray(robots.obstacle_radii(mixed, n))[i]))
        np.testing.assert_allclose(got_c[0, i], own[name][0][0, i], rtol=1e-6)
        np.testing.assert_allclose(got[0, i], own[name][1][0, i], rtol=1e-5, atol=1e-5)
    waffles = [i for i in range(n) if mixed.robot(i) == WAFFLE]
    assert np.abs(got[0, waffles] - own["burger"][1][0, waffles]).max() > 0.05


def test_the_pursuers_helping_command_is_the_best_worst_case_stepped_by_hand():
    """pursuer_command_worst_values on the waffle_pi-vs-burger table: for each burger command,
    the least V one step ahead over the waffle's turns, both robots stepped as poses."""
    table = hj.load_pair_table(WAFFLE, BURGER)
    commands = ((1.0, 0.0), (1.0, 1.0), (1.0, -1.0), (0.0, 0.5))
    rng = np.random.default_rng(4)
    x = np.column_stack([rng.uniform(-1, 1, (16, 2)), rng.uniform(-math.pi, math.pi, 16)])
    got = np.asarray(hj.pursuer_command_worst_values(table, jnp.asarray(x, jnp.float32), BURGER,
                                                     TEAM.dt, commands))
    for e, xe in enumerate(x):
        for k, (s, w) in enumerate(commands):
            worst = np.inf
            for level in hj.OPPONENT_LEVELS:
                me = unicycle_step(jnp.zeros(3), WAFFLE.v_max, level * WAFFLE.w_max, TEAM.dt)
                it = unicycle_step(jnp.asarray(xe, jnp.float32), s * BURGER.v_max,
                                   w * BURGER.w_max, TEAM.dt)
                nxt = np.asarray(relative_state(me, it))
                worst = min(worst, float(hj.lookup(table, nxt[None])[0][0]))
            assert got[e, k] == pytest.approx(worst, abs=2e-5), (e, k)
    with pytest.raises(ValueError, match="is not the value table's pursuer"):
        hj.pursuer_command_worst_values(table, jnp.zeros(3), WAFFLE, TEAM.dt, commands)


@pytest.mark.parametrize("scene,n", [("difficult", 6), ("random", 16)])
def test_lrcam_keeps_a_mixed_team_apart(scene, n):
    """The shipped LR-CAM on burgers and waffle_pi in turn, on their pair tables: a circle of
    six and a dense random square of sixteen, no collision, everybody home."""
    sim = SimConfig(team=(BURGER, WAFFLE))
    extra = {"preset": "dense"} if scene == "random" else {}
    spec = scenarios.sample(jax.random.key(11), scenarios.make_config(scene, num_agents=n,
                                                                      **extra), sim, 12)
    state, _ = run_policy(make_policy("lrcam", sim), sim, spec, jax.random.key(12))
    status = np.asarray(state.status)
    assert not (status == COLLIDED).any()
    assert (status == env.REACHED).mean() >= 0.95
    none, _ = run_policy(make_policy("none", sim), sim, spec, jax.random.key(12))
    assert (np.asarray(none.status) == COLLIDED).any()  # a real test


@pytest.mark.parametrize("policy", ["lrcam", "hj-pairwise"])
def test_the_control_step_keeps_a_mixed_head_on_pair_apart(policy):
    """ControlStep on a burger and a waffle_pi driving at each other (their own speeds, each
    pose integrated here): they never come within their d_ij = 0.415 m, and each command stays
    within its robot's own limits."""
    from lrcam.control import ControlStep

    sim = SimConfig(team=(BURGER, WAFFLE))
    step = ControlStep(sim, policy=policy, num_robots=2)
    poses = np.array([[-1.5, 0.0, 0.0], [1.5, 0.03, math.pi]])
    closest, overridden = np.inf, np.zeros(2, bool)
    for _ in range(200):
        default = np.array([[BURGER.v_max, 0.0], [WAFFLE.v_max, 0.0]])
        cmd, over, _ = step(poses, default)
        assert cmd[0, 0] <= BURGER.v_max + 1e-6 and abs(cmd[1, 1]) <= WAFFLE.w_max + 1e-6
        overridden |= over
        poses = np.asarray(unicycle_step(jnp.asarray(poses, jnp.float32),
                                         jnp.asarray(cmd[:, 0], jnp.float32),
                                         jnp.asarray(cmd[:, 1], jnp.float32), sim.dt), np.float64)
        closest = min(closest, float(np.hypot(*(poses[0, :2] - poses[1, :2]))))
    assert closest >= 0.415 and overridden[1]
    assert poses[0, 0] > poses[1, 0] + 1.0  # past each other
