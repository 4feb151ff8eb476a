"""The standoff tie-break (:mod:`lrcam.shield.standoff`): of two robots that hold each other
up, the one without priority holds still until the other is past; only a pair, only where the
other can pass, and a holding robot rejoins the game only where the shield's invariant holds."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import make_spec
from lrcam import env, obstacles, scenarios
from lrcam import reachability as hj
from lrcam.config import SimConfig
from lrcam.dynamics import relative_state
from lrcam.policies import make_policy
from lrcam.protocol import PolicyInput, policy_step
from lrcam.shield import standoff
from lrcam.shield.static import static_bound

SIM = SimConfig()
QUIET = SimConfig(pos_noise=0.0, heading_noise=0.0)


def _stuck(memory, robots):
    """The policy's memory with ``robots`` stuck (both leaky averages at 1)."""
    so = memory.standoff
    busy = so.busy.at[:, robots].set(1.0)
    return memory._replace(standoff=so._replace(busy=busy, close=so.close.at[:, robots].set(1)))


def _run(sim, spec, policy, memory, steps, key=0):
    """Step ``policy`` by hand from ``memory``: (poses [T + 1, B, N, 3], held [T, B, N],
    final state, final memory)."""
    state = env.reset(sim, spec, jax.random.key(key))

    @jax.jit
    def step(state, memory, k):
        inp = PolicyInput(sim, spec, state, env.default_commands(sim, spec, state))
        command, over, memory = policy_step(policy.act, policy.params, inp, memory, k)
        state, _ = env.step(sim, spec, state, command, over)
        return state, memory

    poses, held = [np.asarray(state.pose)], []
    for t in range(steps):
        state, memory = step(state, memory, jax.random.key(1000 + t))
        poses.append(np.asarray(state.pose))
        held.append(np.asarray(memory.standoff.held) > 0)
    return np.stack(poses), np.stack(held), state, memory


def test_of_two_robots_in_a_standoff_the_second_holds_still_until_the_first_is_past():
    """Side by side 0.4 m apart, each with its goal across the other's path, both stuck: robot 1
    (no priority) holds from the first step without moving, robot 0 drives round it to its goal
    at no less than d, and robot 1 moves again only once both values of the pair exceed eps,
    then reaches its goal too."""
    spec = make_spec(QUIET, [[0, 0.2, 0], [0, -0.2, 0]], [[2, -1.5], [2, 1.5]], time_limit=40.0)
    policy = make_policy("lrcam", QUIET)
    memory = _stuck(policy.init(policy.params, QUIET, spec), [0, 1])
    pose, held, state, _ = _run(QUIET, spec, policy, memory, 400)
    assert held[0].tolist() == [[False, True]]
    hold = held[:, 0, 1]
    end = int(np.argmin(hold))  # the first step it moves again
    assert 0 < end < len(hold) and not hold[end:].any()
    assert np.abs(pose[1:end + 1, 0, 1] - pose[0, 0, 1]).max() == 0.0  # it did not move
    xy = pose[..., :2]
    assert np.linalg.norm(xy[:, 0, 0] - xy[:, 0, 1], axis=-1).min() >= QUIET.danger_radius
    table, eps = hj.load_table(QUIET.profile, QUIET.danger_radius), policy.params.eps
    at = pose[end, 0]  # where it is released: the air3d invariant, both ways
    both = [hj.values(table, relative_state(jnp.asarray(at[i]), jnp.asarray(at[1 - i])))
            for i in (0, 1)]
    assert min(float(v) for v in both) > float(eps)
    assert np.asarray(state.status)[0].tolist() == [env.REACHED, env.REACHED]


def _holds(sim, starts, stuck, walls=()):
    """Who holds after one step of ``lrcam`` from ``starts`` with ``stuck`` robots stuck; wall
    segments ``walls`` [S, 4] in the scene."""
    n = len(starts)
    spec = make_spec(sim, starts, [[3, 0]] * n)
    if len(walls):
        spec = spec._replace(obstacles=obstacles.stack([(np.float32(walls),
                                                         np.zeros((0, 3), np.float32))]))
    policy = make_policy("lrcam", sim)
    memory = _stuck(policy.init(policy.params, sim, spec), stuck)
    _, held, _, _ = _run(sim, spec, policy, memory, 1)
    return held[0, 0].tolist()


def test_only_a_stuck_pair_yields_and_never_where_it_would_close_a_passage():
    pair = [[0, 0.2, 0], [0, -0.2, 0]]
    assert _holds(QUIET, pair, [0, 1]) == [False, True]
    assert _holds(QUIET, pair, [1]) == [False, False]  # robot 0 is not stuck: no standoff
    assert _holds(QUIET, pair, [0]) == [False, False]
    # A third robot within both gates: a crowd, not a standoff of two.
    crowd = pair + [[-0.35, 0, 0]]
    assert _holds(QUIET, crowd, [0, 1, 2]) == [False, False, False]
    # Walls: robot 1 yields only where robot 0 can pass it on the planner's terms, a lane
    # b + d wide beside it: beside one wall at any gap, in a corridor only if it is that wide
    # on robot 1's far side.
    lane = static_bound(QUIET) + QUIET.danger_radius
    below = [-2, -0.4, 2, -0.4]  # 0.2 m below robot 1
    assert _holds(QUIET, pair, [0, 1], [below]) == [False, True]
    for room, holds in ((lane - 0.05, False), (lane + 0.05, True)):
        above = [-2, -0.2 + room, 2, -0.2 + room]
        assert _holds(QUIET, pair, [0, 1], [below, above]) == [False, holds], room
    # In the middle of a corridor 2 (lane - 0.05) wide, nearer neither wall: no lane beside it;
    # robot 0, 0.19 m from the upper wall, leaves one on its far side: it yields instead.
    half = lane - 0.05
    middle = [[-2, -0.2 - half, 2, -0.2 - half], [-2, -0.2 + half, 2, -0.2 + half]]
    assert _holds(QUIET, pair, [0, 1], middle) == [True, False]
    # Robot 1 in a corner (walls 0.2 m below it and 0.2 m to its left): no lane beside it, so
    # robot 0, on open floor above it, yields; with a third wall 0.2 m above robot 0, neither.
    corner = [below, [-0.2, -2, -0.2, 2]]
    assert _holds(QUIET, [[0.3, 0.2, 0], [0, -0.2, 0]], [0, 1], corner) == [True, False]
    boxed = [*corner, [-2, 0.4, 2, 0.4]]
    assert _holds(QUIET, [[0.3, 0.2, 0], [0, -0.2, 0]], [0, 1], boxed) == [False, False]


def test_a_holding_robot_stays_while_a_mover_is_within_the_one_step_margin():
    """Held longer than a standoff takes, a robot does not move again while a moving neighbour
    is at or below eps in the game: that neighbour takes the hold over (it may be blocked by
    the holding robot, or wait at a goal beside it), so that the first moves off the step
    after, against no player. A neighbour that stands for good (frozen) is no player at all."""
    spec = make_spec(QUIET, [[0, 0.17, 0], [0, -0.17, 0]], [[2, -1.5], [2, 1.5]])
    policy = make_policy("lrcam", QUIET)
    p = policy.params.standoff
    memory = policy.init(policy.params, QUIET, spec)
    so = memory.standoff
    long_held = so._replace(held=so.held.at[:, 1].set(int(p.stuck_steps) + 1),
                            partner=so.partner.at[:, 1].set(0))
    state = env.reset(QUIET, spec, jax.random.key(0))
    table = policy.params.table
    x, v, nb = _frame(spec, state, table)
    keep, partner = standoff.holds(p, long_held, spec, state, table, v, nb, spec.filtered)
    assert float(v[0, 1, 0]) <= float(p.eps)  # robot 0 is that close in the game
    assert keep[0].tolist() == [True, True] and partner[0].tolist() == [1, 0]
    frozen = state._replace(status=state.status.at[:, 0].set(env.FROZEN))
    x, v, nb = _frame(spec, frozen, table)
    keep, partner = standoff.holds(p, long_held, spec, frozen, table, v, nb, spec.filtered)
    assert keep[0].tolist() == [False, False] and partner[0].tolist() == [-1, -1]


def _frame(spec, state, table):
    from lrcam.shield.frame import pair_states

    return pair_states(QUIET, spec, state, table)


def test_over_many_random_starts_holding_robots_never_move_and_nobody_collides():
    """32 noisy episodes of the difficult circle, 8 robots, with a short standoff (1 s) so that
    robots yield often (too often to be worth it: this is the safety test, the success of the
    default is the scoreboard's): every step a robot holds it stands still, and no robot
    touches another."""
    cfg = scenarios.make_config("difficult", num_agents=8)
    spec = scenarios.sample(jax.random.key(5), cfg, SIM, 32)
    policy = make_policy("lrcam", SIM, standoff_s=1.0)
    memory = policy.init(policy.params, SIM, spec)
    pose, held, state, _ = _run(SIM, spec, policy, memory, env.max_steps(SIM, spec), key=6)
    assert held.sum() > 100  # robots did hold
    moved = np.linalg.norm(pose[1:, ..., :2] - pose[:-1, ..., :2], axis=-1)
    assert moved[held].max() == 0.0
    xy = pose[..., :2]
    gap = np.linalg.norm(xy[:, :, :, None] - xy[:, :, None, :], axis=-1)
    gap[:, :, np.arange(8), np.arange(8)] = np.inf
    assert gap.min() >= SIM.danger_radius
    assert not (np.asarray(state.status) == env.COLLIDED).any()


def test_the_standoff_option_is_checked():
    with pytest.raises(ValueError, match="standoff_s must be a positive time"):
        make_policy("lrcam", SIM, standoff_s=0)
    with pytest.raises(ValueError, match="standoff_s makes a yielding robot a stationary "
                                         "obstacle of the shield: it needs static_obstacles"):
        make_policy("lrcam", SIM, shield_rule="turn", standoff_s=4)
    assert make_policy("lrcam", SIM, shield_rule="turn").options.standoff_s == np.inf
    assert make_policy("lrcam", SIM).options.standoff_s == 12.0
