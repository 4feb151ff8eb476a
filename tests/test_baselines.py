"""The classical baselines: hj-pairwise, hj-mip (against brute force), hj-rule; and the
discrete-time avoidance rule against the chattering bang-bang law."""

import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import make_spec
from lrcam import env, protocol, scenarios
from lrcam.config import SimConfig
from lrcam.evaluation import evaluate, run_policy
from lrcam.metrics import summarise
from lrcam.policies import make_policy
from lrcam.policies.hj_mip import brute_force_assignment, coverage, solve_assignment
from lrcam.scenarios.base import finish_spec

SIM = SimConfig()


def crossing_spec(b=1000, seed=0):
    """Two robots whose straight paths cross at random angles and offsets, timed to meet."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(0.3, np.pi - 0.3, b)
    off = rng.uniform(-0.3, 0.3, b)
    start = np.zeros((b, 2, 3), np.float32)
    goal = np.zeros((b, 2, 2), np.float32)
    start[:, 0] = [-1.5, 0, 0]
    goal[:, 0] = [1.5, 0]
    start[:, 1, 0] = off - 1.5 * np.cos(a)
    start[:, 1, 1] = -1.5 * np.sin(a)
    start[:, 1, 2] = a
    goal[:, 1, 0] = off + 1.5 * np.cos(a)
    goal[:, 1, 1] = 1.5 * np.sin(a)
    return finish_spec(SIM, jnp.asarray(start), jnp.asarray(goal), jnp.zeros((b, 2), jnp.int32),
                       jnp.zeros((b, 2), bool), True)


@pytest.fixture(scope="module")
def crossing():
    return crossing_spec()


def test_none_collides_on_the_crossings(crossing):
    state, _ = run_policy(make_policy("none", SIM), SIM, crossing, jax.random.key(0))
    assert summarise(crossing, state).collision_rate > 0.5


def test_the_one_step_rule_never_collides_on_the_crossings(crossing):
    """hj-pairwise's one-step rule keeps every crossing pair apart (the textbook law
    w_max sign(...), which collides there at 10 Hz, is contrasted with it in
    tests/test_reachability.py's closed loop)."""
    safe, _ = run_policy(make_policy("hj-pairwise", SIM), SIM, crossing, jax.random.key(0))
    s_safe = summarise(crossing, safe)
    assert s_safe.collision_rate == 0.0
    assert s_safe.min_separation_m > SIM.danger_radius


def test_pairwise_follows_the_default_exactly_when_everyone_is_far():
    spec = make_spec(SIM, [[0, 0, 0], [0, 3, 0]], [[3, 0], [3, 3]])
    policy = make_policy("hj-pairwise", SIM)
    state, traj = run_policy(policy, SIM, spec, jax.random.key(0), record=True)
    plain, traj0 = run_policy(make_policy("none", SIM), SIM, spec, jax.random.key(0), record=True)
    assert not np.any(np.asarray(traj.overriding))
    assert np.allclose(np.asarray(traj.pose), np.asarray(traj0.pose))


@pytest.mark.parametrize("name", ["hj-pairwise", "hj-mip", "hj-rule"])
def test_hj_baselines_keep_two_head_on_robots_apart(name):
    cfg = scenarios.make_config("difficult", num_agents=2)
    res = evaluate(make_policy(name, SIM), "difficult", cfg, SIM, trials=50, repeats=1,
                   progress=False)
    assert res.stat("collision_rate")["mean"] == 0.0
    assert res.stat("restrictiveness")["mean"] > 0.0  # it did have to act


def test_hj_rule_turns_clockwise_at_full_rate_when_triggered():
    spec = make_spec(SIM, [[0, 0, 0], [0.7, 0, math.pi]], [[3, 0], [-3, 0]])
    policy = make_policy("hj-rule", SIM)
    state = env.reset(SIM, spec, jax.random.key(0))
    default = env.default_commands(SIM, spec, state)
    cmd, over, _ = policy.act(policy.params, protocol.PolicyInput(SIM, spec, state, default), (),
                              jax.random.key(1))
    assert np.asarray(over).tolist() == [[True, True]]
    assert np.allclose(np.asarray(cmd[0]), [[0.22, -2.84], [0.22, -2.84]])


@pytest.mark.parametrize("tau", [-1.0, 0.0, math.nan, math.inf, True])
def test_hj_rule_refuses_a_tau_that_would_never_act_in_time(tau):
    """At tau <= 0 the rule turns only once the pair is inside the danger set already; NaN
    never compares true: both switch it off silently, so they are refused, as is a boolean."""
    with pytest.raises(ValueError, match=r"^tau must be a positive number, got "):
        make_policy("hj-rule", SIM, tau=tau)


def test_hj_rule_beats_pairwise_on_six_robots():
    cfg = scenarios.make_config("difficult", num_agents=6)
    rule = evaluate(make_policy("hj-rule", SIM), "difficult", cfg, SIM, trials=40, repeats=1,
                    progress=False)
    pair = evaluate(make_policy("hj-pairwise", SIM), "difficult", cfg, SIM, trials=40,
                    repeats=1, progress=False)
    assert rule.stat("success_rate")["mean"] > 0.9
    assert pair.stat("success_rate")["mean"] < 0.5


def _patterns(n):
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    for bits in itertools.product([False, True], repeat=len(pairs)):
        c = np.zeros((n, n), bool)
        for (i, j), on in zip(pairs, bits, strict=True):
            c[i, j] = on
        yield c


def test_mip_matches_brute_force_on_all_64_patterns_of_three_robots():
    rng = np.random.default_rng(0)
    for c in _patterns(3):
        v = rng.uniform(-0.2, 0.1, (3, 3))
        assign = solve_assignment(v, c)
        _, best = brute_force_assignment(v, c)
        from lrcam.policies.hj_mip import conflict_weights

        got = coverage(assign, conflict_weights(v, c))
        assert got == pytest.approx(best, abs=1e-9)
        # Feasible: each robot avoids at most one robot it is in conflict with.
        for i, j in enumerate(assign):
            assert j < 0 or c[i, j]


def test_mip_matches_brute_force_on_random_patterns_of_four_robots():
    from lrcam.policies.hj_mip import conflict_weights

    rng = np.random.default_rng(1)
    patterns = list(_patterns(4))
    for k in rng.choice(len(patterns), 300, replace=False):
        c = patterns[k]
        v = rng.uniform(-0.2, 0.1, (4, 4))
        got = coverage(solve_assignment(v, c), conflict_weights(v, c))
        assert got == pytest.approx(brute_force_assignment(v, c)[1], abs=1e-9)


def test_mip_prefers_covering_more_conflicts_then_the_most_critical():
    # Robot 0 is in conflict with 1 and 2; 1 and 2 only with 0 (one-directional). Robot 0 can
    # avoid only one, so the other conflict stays uncovered: it must pick the more critical.
    c = np.zeros((3, 3), bool)
    c[0, 1] = c[0, 2] = True
    v = np.full((3, 3), 1.0)
    v[0, 1], v[0, 2] = -0.05, -0.1
    assert solve_assignment(v, c).tolist() == [2, -1, -1]
    # If 1 can also avoid 0, both conflicts are covered: 0 takes 2, 1 takes 0.
    c[1, 0] = True
    assert solve_assignment(v, c).tolist() == [2, 0, -1]
