"""The random scene (separations, density, headings, controllers), frozen robots in every scene,
and mixed teams (--filtered K) honoured by every policy, against independent computations."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lrcam import controllers, scenarios
from lrcam.config import SimConfig
from lrcam.controllers import controller_id
from lrcam.dynamics import unicycle_step
from lrcam.env import TRAVELLING
from lrcam.evaluation import evaluate, run_policy
from lrcam.policies import make_policy

SIM = SimConfig()
D = SIM.danger_radius


def pair_gaps(xy):
    """Every pairwise distance [B, N, N], +inf on the diagonal."""
    diff = xy[:, :, None, :] - xy[:, None, :, :]
    return np.sqrt((diff**2).sum(-1)) + np.where(np.eye(xy.shape[1], dtype=bool), np.inf, 0)


@pytest.mark.parametrize(("n", "options", "density"), [
    (16, {"num_frozen": 3}, 0.056),
    (16, {"density": 0.5}, 0.5),
    (32, {"preset": "dense"}, 0.22),
])
def test_random_layouts_are_apart_uniform_in_the_square_of_their_density(n, options, density):
    cfg = scenarios.make_config("random", num_agents=n, **options)
    spec = scenarios.sample(jax.random.key(11), cfg, SIM, 200)
    side = math.sqrt(n / density)
    assert cfg.side_length() == pytest.approx(side)
    start, goal = np.asarray(spec.start), np.asarray(spec.goal)
    frozen = np.asarray(spec.frozen)
    for xy in (start[..., :2], goal):
        assert np.all(np.abs(xy) <= side / 2 + 1e-5)
        assert np.all(pair_gaps(xy) >= 2 * D - 1e-5)
        # Uniform: a quarter of the points in the central half-side square, mean at the centre.
        assert np.mean(np.all(np.abs(xy) < side / 4, axis=-1)) == pytest.approx(0.25, abs=0.03)
        assert np.abs(xy.mean(axis=(0, 1))).max() < 0.03 * side
    travel = np.linalg.norm(goal - start[..., :2], axis=-1)
    assert np.all(travel >= side / 4 - 1e-5)  # no trivial episode
    # No moving robot's goal within 2d of a frozen robot (it could never get there).
    to_frozen = np.linalg.norm(goal[:, :, None] - start[:, None, :, :2], axis=-1)
    assert not np.any((to_frozen < 2 * D) & frozen[:, None, :] & ~frozen[:, :, None])
    assert np.all(frozen.sum(1) == cfg.num_frozen)
    # Headings uniform on the circle: mean resultant length near 0, every quadrant visited.
    heading = start[..., 2]
    assert np.hypot(np.cos(heading).mean(), np.sin(heading).mean()) < 0.05
    quadrant = np.floor((heading + math.pi) / (math.pi / 2)).astype(int)
    assert np.bincount(quadrant.ravel(), minlength=4)[:4].min() > 0.2 * heading.size


def test_random_side_option_and_headings_towards_the_goal():
    cfg = scenarios.make_config("random", num_agents=6, side=5.0, heading="goal")
    assert cfg.side_length() == 5.0
    spec = scenarios.sample(jax.random.key(3), cfg, SIM, 100)
    start, goal = np.asarray(spec.start), np.asarray(spec.goal)
    assert np.all(np.abs(start[..., :2]) <= 2.5 + 1e-5) and np.abs(start[..., :2]).max() > 2.3
    bearing = np.arctan2(goal[..., 1] - start[..., 1], goal[..., 0] - start[..., 0])
    err = np.remainder(start[..., 2] - bearing + math.pi, 2 * math.pi) - math.pi
    assert np.abs(err).max() < 1e-5


def test_random_controllers_are_mixed_with_their_paths_and_rings():
    cfg = scenarios.make_config("random", num_agents=16, num_frozen=2,
                                controllers=("goal", "path", "wanderer"), waypoints=3)
    spec = scenarios.sample(jax.random.key(5), cfg, SIM, 150)
    ctrl, frozen = np.asarray(spec.controller), np.asarray(spec.frozen)
    wps, goal, start = np.asarray(spec.waypoints), np.asarray(spec.goal), np.asarray(spec.start)
    ids = {name: controller_id(name) for name in ("goal", "path", "wanderer")}
    shares = {name: np.mean(ctrl == i) for name, i in ids.items()}
    assert all(abs(s - 1 / 3) < 0.03 for s in shares.values()), shares
    assert wps.shape == (150, 16, 3, 2)
    is_goal, is_path, is_ring = (ctrl == ids[k] for k in ("goal", "path", "wanderer"))
    assert np.allclose(wps[is_goal], goal[is_goal][:, None])  # straight for the goal
    assert np.allclose(wps[is_path][:, -1], goal[is_path])  # a path ends at the goal
    assert np.allclose(wps[is_ring][:, 0], goal[is_ring])  # a ring starts at it
    # Intermediate and ring points keep 2d from frozen robots and from where robots park.
    extra = np.where(is_path[..., None, None], wps[:, :, :-1], wps[:, :, 1:])  # [B, N, 2, 2]
    park = np.concatenate([start[..., :2], goal], axis=1)
    parked = np.concatenate([frozen, ~is_ring & ~frozen], axis=1)
    gap = np.linalg.norm(extra[:, :, :, None] - park[:, None, None], axis=-1)
    travels = (is_path | is_ring)[:, :, None, None]
    assert not np.any((gap < 2 * D) & parked[:, None, None, :] & travels)
    # The time limit's rule: 4 x the longest nominal time; a wanderer's is its first leg.
    first_leg = np.linalg.norm(wps[:, :, 0] - start[..., :2], axis=-1)
    ring_nominal = np.maximum(first_leg - SIM.goal_tolerance, 0) / SIM.profile.v_max
    assert np.allclose(np.asarray(spec.nominal_time)[is_ring], ring_nominal[is_ring], atol=1e-4)
    longest = np.max(np.where(frozen, 0, np.asarray(spec.nominal_time)), axis=1)
    assert np.allclose(np.asarray(spec.time_limit), np.maximum(4 * longest, 10), rtol=1e-5)


@pytest.mark.parametrize(("name", "options", "message"), [
    ("random", {"num_agents": 64, "density": 2.0}, "64 robots cannot be placed 2d = 0.6 m apart"),
    ("random", {"num_agents": 8, "side": 2.0}, "(at most 1.24 robots/m^2)"),
    ("random", {"preset": "crowded"}, "unknown preset 'crowded' (known: sparse, dense)"),
    ("random", {"density": 0.1, "side": 4.0}, "give the density or the side, not both"),
    ("random", {"controllers": ("goal", "stationary")}, "unknown controller 'stationary'"),
    ("random", {"heading": "north"}, "unknown heading 'north'"),
    ("random", {"num_agents": 4, "num_filtered": 5}, "filtered robots must be in [0, 4]"),
    ("moderate", {"num_agents": 4, "num_frozen": 1, "num_filtered": 4},
     "filtered robots must be in [0, 3]"),
    ("difficult", {"filtered_random": True}, "filtered_random needs num_filtered"),
])
def test_bad_scene_options_are_one_line_naming_the_value(name, options, message):
    with pytest.raises(ValueError) as err:
        cfg = scenarios.make_config(name, **options)
        scenarios.validate(cfg, SIM)
    assert message in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(("name", "options"), [("random", {"side": 5.0, "heading": "goal"}),
                                             ("moderate", {})])
def test_frozen_robots_in_random_and_moderate(name, options):
    cfg = scenarios.make_config(name, num_agents=6, num_frozen=2, **options)
    spec = scenarios.sample(jax.random.key(2), cfg, SIM, 100)
    frozen, start, goal = np.asarray(spec.frozen), np.asarray(spec.start), np.asarray(spec.goal)
    assert np.all(frozen.sum(1) == 2)
    assert len({tuple(f) for f in frozen}) > 5  # drawn per episode
    to_frozen = np.linalg.norm(goal[:, :, None] - start[:, None, :, :2], axis=-1)
    assert not np.any((to_frozen < 2 * D) & frozen[:, None, :] & ~frozen[:, :, None])
    state, _ = run_policy(make_policy("none", SIM), SIM, spec, jax.random.key(0))
    assert np.array_equal(np.asarray(state.pose)[frozen], start[frozen])  # never moved


def test_filtered_random_draws_k_moving_robots_per_episode_and_leaves_the_episodes_alone():
    base = scenarios.make_config("difficult", num_agents=6, num_frozen=1)
    mixed = scenarios.make_config("difficult", num_agents=6, num_frozen=1, num_filtered=3,
                                  filtered_random=True)
    fixed = scenarios.make_config("difficult", num_agents=6, num_filtered=2)
    key = jax.random.key(9)
    a, b = scenarios.sample(key, base, SIM, 300), scenarios.sample(key, mixed, SIM, 300)
    for field in ("start", "goal", "frozen", "controller", "time_limit"):
        assert np.array_equal(np.asarray(getattr(a, field)), np.asarray(getattr(b, field)))
    filtered, frozen = np.asarray(b.filtered), np.asarray(b.frozen)
    assert np.asarray(a.filtered).all()  # by default every robot runs the safety layer
    assert np.all(filtered.sum(1) == 3) and not np.any(filtered & frozen)
    # Every moving robot is filtered in about 3 of 5 episodes: no index is favoured.
    share = filtered.sum(0) / (~frozen).sum(0)
    assert np.all(np.abs(share - 0.6) < 0.12), share
    first_two = np.asarray(scenarios.sample(key, fixed, SIM, 300).filtered)
    assert np.all(first_two == (np.arange(6) < 2))  # without --filtered-random: robots 0..K-1


POLICIES = ["none", "hj-pairwise", "hj-rule", "hj-mip", "orca", "lrcam", "lrcam-shield"]


@pytest.fixture(scope="module")
def mixed_team():
    """Difficult N = 5 (every path crosses the centre), 2 robots filtered at random, 4 episodes."""
    cfg = scenarios.make_config("difficult", num_agents=5, num_filtered=2, filtered_random=True)
    return scenarios.sample(jax.random.key(0), cfg, SIM, 4)


@pytest.mark.parametrize("name", POLICIES)
def test_unfiltered_robots_follow_their_default_controller_at_every_step(name, mixed_team):
    spec = mixed_team
    filtered = np.asarray(spec.filtered)
    assert np.all(filtered.sum(1) == 2) and len({tuple(f) for f in filtered}) > 1
    _, traj = run_policy(make_policy(name, SIM), SIM, spec, jax.random.key(1), record=True)
    pose, over, status = (np.asarray(a) for a in (traj.pose, traj.overriding, traj.status))
    assert not over[:, ~filtered].any()
    if name != "none":
        assert over[:, filtered].any()  # the others did take over
    # Replay each step of the unfiltered robots with their own controller and the exact arc.
    t = pose.shape[0] - 1
    inp = controllers.ControllerInput(
        pose=jnp.asarray(pose[:-1]), goal=jnp.broadcast_to(spec.goal, (t, *spec.goal.shape)),
        target=jnp.broadcast_to(spec.goal, (t, *spec.goal.shape)),
        t=jnp.zeros((t, spec.num_envs)), sim=SIM)
    cmd = np.asarray(controllers.goal_reaching(inp))
    replay = np.asarray(unicycle_step(jnp.asarray(pose[:-1]), jnp.asarray(cmd[..., 0]),
                                      jnp.asarray(cmd[..., 1]), SIM.dt))
    moving = (status[:-1] == TRAVELLING) & ~filtered
    assert moving.sum() > 500
    gap = replay - pose[1:]
    gap[..., 2] = np.remainder(gap[..., 2] + math.pi, 2 * math.pi) - math.pi
    assert np.abs(gap[moving]).max() < 1e-5


def test_a_mixed_team_is_scored_on_its_filtered_robots_and_a_whole_team_on_all():
    """EvalResult.layer_stat (what training validation ranks on): the robots that ran the
    layer. In the circle the three ORCA robots keep clear of everyone, the three that drive
    straight through collide among themselves, so the filtered and the whole team differ."""
    pol = make_policy("orca", SIM)
    mixed = evaluate(pol, "difficult", scenarios.make_config(
        "difficult", num_agents=6, num_filtered=3), SIM, trials=4, repeats=2, progress=False)
    for m in ("success_rate", "collision_rate", "restrictiveness"):
        assert mixed.layer_stat(m) == mixed.group_stat("filtered", m)
    assert mixed.layer_stat("success_rate")["mean"] > mixed.stat("success_rate")["mean"] + 0.2
    whole = evaluate(pol, "difficult", scenarios.make_config("difficult", num_agents=6), SIM,
                     trials=4, repeats=2, progress=False)
    assert not whole.groups and whole.layer_stat("success_rate") == whole.stat("success_rate")
