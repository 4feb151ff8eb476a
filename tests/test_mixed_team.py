"""Teams of mixed robot models (SimConfig.team): each robot's limits, each pair's danger radius,
each robot's obstacle radius, scene files naming profiles, the CLI, ORCA on a mixed team and
the refusal of the one-model policies; against hand computation."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import make_spec
from lrcam import env, obstacles, robots, scenarios
from lrcam.cli import main
from lrcam.config import FROM_PROFILE, PROFILES, SimConfig, load_profile, load_team
from lrcam.env import COLLIDED, REACHED, TRAVELLING
from lrcam.evaluation import run_policy
from lrcam.policies import make_policy
from lrcam.scenarios import custom
from lrcam.scenarios.base import finish_spec

BURGER, WAFFLE = PROFILES["burger"], PROFILES["waffle_pi"]
# No observation noise: these tests look at the physics.
MIXED = SimConfig(team=(BURGER, WAFFLE), pos_noise=0.0, heading_noise=0.0)
KEY = jax.random.key(0)
step = jax.jit(env.step, static_argnums=0)


def one_step(sim, spec, command):
    """The state and step info after one step of ``command`` [N, 2] (overriding every robot)."""
    state = env.reset(sim, spec, KEY)
    cmd = jnp.asarray(np.asarray(command, np.float32)[None])
    return step(sim, spec, state, cmd, jnp.ones(cmd.shape[:2], bool))


# ---- the team and its arrays -----------------------------------------------------------------


def test_robot_i_is_the_i_mod_k_th_model():
    sim = SimConfig(team=(BURGER, WAFFLE, WAFFLE))
    assert [sim.robot(i).name for i in range(7)] == [
        "burger", "waffle_pi", "waffle_pi", "burger", "waffle_pi", "waffle_pi", "burger"]
    lim = robots.limits(sim, 4)
    np.testing.assert_allclose(lim.v_max, [0.22, 0.26, 0.26, 0.22], rtol=1e-6)
    np.testing.assert_allclose(lim.w_max, [2.84, 1.82, 1.82, 2.84], rtol=1e-6)
    np.testing.assert_allclose(lim.obstacle_radius, [0.15, 0.265, 0.265, 0.15], rtol=1e-6)
    assert sim.profile == BURGER and sim.team_names() == "burger,waffle_pi,waffle_pi"


def test_pair_danger_radii_follow_the_footprints():
    d = robots.danger_matrix(SimConfig(team=(BURGER, WAFFLE)), 3)
    by_hand = {(0, 0): 0.105 + 0.105 + 0.09, (0, 1): 0.105 + 0.22 + 0.09,
               (1, 1): 0.22 + 0.22 + 0.09}
    for i in range(3):
        for j in range(3):
            np.testing.assert_allclose(d[i, j], by_hand[min(i % 2, j % 2), max(i % 2, j % 2)],
                                       rtol=1e-6)
    np.testing.assert_allclose(by_hand[(0, 1)], 0.415)
    assert SimConfig(team=(BURGER, WAFFLE)).danger_radius == pytest.approx(0.53)  # the largest


def test_a_team_of_one_model_is_that_profile():
    assert SimConfig(team=(BURGER,)) == SimConfig()
    assert SimConfig(team=(WAFFLE, WAFFLE)) == SimConfig(profile=WAFFLE)
    assert not SimConfig(team=(WAFFLE,)).mixed_models
    assert SimConfig(team=(WAFFLE,)).danger_radius == pytest.approx(0.53)
    assert robots.limits(SimConfig(), 3).v_max == 0.22  # a Python float, not an array


def test_a_mixed_team_takes_no_danger_radius_of_its_own():
    with pytest.raises(ValueError, match="danger_radius 0.4 does not apply to the team "
                       "burger,waffle_pi"):
        SimConfig(team=(BURGER, WAFFLE), danger_radius=0.4)
    # dataclasses.replace hands the team's own back: accepted.
    assert dataclasses.replace(MIXED, cmd_delay=0.1).danger_radius == MIXED.danger_radius
    with pytest.raises(ValueError, match="team must be a tuple of RobotProfile"):
        SimConfig(team=("burger",))


def test_load_team_reads_comma_separated_profiles():
    assert load_team("burger,waffle_pi") == (BURGER, WAFFLE)
    assert load_team("waffle_pi") == (WAFFLE,)
    slow = load_team("burger,waffle_pi", accel_max=1.0)
    assert [p.accel_max for p in slow] == [1.0, 1.0]
    with pytest.raises(ValueError, match="v_max and w_max override one robot's limits"):
        load_team("burger,waffle_pi", v_max=0.2)
    with pytest.raises(ValueError, match="a name is empty"):
        load_team("burger,,waffle_pi")
    with pytest.raises(ValueError, match="names several robots"):
        load_profile("burger,waffle_pi")


# ---- physics ---------------------------------------------------------------------------------


def arc(v, w, dt=0.1):
    """The pose after one exact arc from (0, 0, 0) at (v, w), by hand: radius R = v / w."""
    r = v / w
    return [r * math.sin(w * dt), r * (1 - math.cos(w * dt)), w * dt]


def test_avoid_actions_turn_each_robot_at_its_own_limits():
    # Robot 0 a burger, robot 1 a waffle_pi, 3 m apart; action 1 (left) for both, then 2.
    spec = make_spec(MIXED, [[0, 0, 0], [0, 3, 0]], [[5, 0], [5, 3]])
    state = env.reset(MIXED, spec, KEY)
    default = env.default_commands(MIXED, spec, state)
    for action, sign in ((env.TURN_LEFT, 1.0), (env.TURN_RIGHT, -1.0)):
        cmd, over = env.commands_from_actions(MIXED, default, jnp.full((1, 2), action))
        np.testing.assert_allclose(cmd[0], [[0.22, sign * 2.84], [0.26, sign * 1.82]],
                                   rtol=1e-6)
        after, _ = step(MIXED, spec, state, cmd, over)
        want = np.array([arc(0.22, sign * 2.84), arc(0.26, sign * 1.82)]) + [[0, 0, 0],
                                                                            [0, 3, 0]]
        np.testing.assert_allclose(after.pose[0], want, atol=1e-6)


def test_default_controllers_drive_each_robot_at_its_own_speed():
    # Goals straight ahead: each drives straight at its own v_max.
    spec = make_spec(MIXED, [[0, 0, 0], [0, 3, 0], [0, 6, 0]], [[5, 0], [5, 3], [5, 6]])
    state = env.reset(MIXED, spec, KEY)
    default = env.default_commands(MIXED, spec, state)
    np.testing.assert_allclose(default[0], [[0.22, 0], [0.26, 0], [0.22, 0]], atol=1e-7)
    after, _ = step(MIXED, spec, state, default, jnp.zeros((1, 3), bool))
    np.testing.assert_allclose(after.pose[0, :, 0], [0.022, 0.026, 0.022], atol=1e-7)
    # A goal behind: the full turn at each robot's own w_max.
    spec = make_spec(MIXED, [[0, 0, 0], [0, 3, 0]], [[-5, 0], [-5, 3]])
    default = env.default_commands(MIXED, spec, env.reset(MIXED, spec, KEY))
    np.testing.assert_allclose(np.abs(default[0, :, 1]), [2.84, 1.82], rtol=1e-6)


def test_commands_are_clipped_to_each_robots_limits():
    spec = make_spec(MIXED, [[0, 0, 0], [0, 3, 0]], [[5, 0], [5, 3]])
    after, _ = one_step(MIXED, spec, [[1.0, 9.0], [1.0, -9.0]])
    want = np.array([arc(0.22, 2.84), arc(0.26, -1.82)]) + [[0, 0, 0], [0, 3, 0]]
    np.testing.assert_allclose(after.pose[0], want, atol=1e-6)


def test_rate_limits_are_each_robots_own():
    slow = dataclasses.replace(BURGER, accel_max=0.5, alpha_max=5.0)
    sim = SimConfig(team=(slow, WAFFLE), pos_noise=0.0, heading_noise=0.0)
    assert sim.timed
    spec = make_spec(sim, [[0, 0, 0], [0, 3, 0]], [[5, 0], [5, 3]])
    after, _ = one_step(sim, spec, [[0.22, 2.0], [0.26, 1.5]])
    # From rest: the burger gains at most 0.05 m/s and 0.5 rad/s, the waffle all at once.
    np.testing.assert_allclose(after.timing.vel[0], [[0.05, 0.5], [0.26, 1.5]], atol=1e-7)


def two_robot_gap(sim, gap, slots=2):
    """Whether robots 0 and 1, ``gap`` apart (others, if any, parked far), collide on a step
    standing still."""
    starts = [[0, 0, 0], [gap, 0, math.pi]] + [[20.0 * k, 50, 0] for k in range(1, slots - 1)]
    goals = [[5, 0], [-5, 0]] + [[20.0 * k, 55] for k in range(1, slots - 1)]
    spec = make_spec(sim, starts, goals)
    _, info = one_step(sim, spec, np.zeros((slots, 2)))
    return bool(info.collided[0, 0]), bool(info.collided[0, 1])


@pytest.mark.parametrize("slots", [2, 70])  # every pair; the neighbour grid (N > 65)
def test_each_pair_collides_at_its_own_danger_radius(slots):
    # Robot 0 burger, robot 1 waffle_pi: d = 0.415 m.
    assert two_robot_gap(MIXED, 0.414, slots) == (True, True)
    assert two_robot_gap(MIXED, 0.42, slots) == (False, False)
    waffles = SimConfig(team=(WAFFLE, WAFFLE, BURGER), pos_noise=0.0, heading_noise=0.0)
    assert two_robot_gap(waffles, 0.529, slots) == (True, True)  # d = 0.53 m
    assert two_robot_gap(waffles, 0.535, slots) == (False, False)
    burgers = SimConfig(team=(BURGER, BURGER, WAFFLE), pos_noise=0.0, heading_noise=0.0)
    assert two_robot_gap(burgers, 0.299, slots) == (True, True)  # d = 0.3 m
    assert two_robot_gap(burgers, 0.31, slots) == (False, False)


def test_each_robot_hits_obstacles_at_its_own_radius():
    # A pillar of radius 0.1 beside each robot, 0.2 m from its centre to the surface: inside
    # the waffle's obstacle radius (0.22 + 0.045 = 0.265 m), outside the burger's (0.15 m).
    start = jnp.asarray([[[0.3, 0.0, 0.0], [0.3, 3.0, 0.0]]])
    pillars = np.array([[0.0, 0.0, 0.1], [0.0, 3.0, 0.1]])
    spec = finish_spec(MIXED, start, start[..., :2] + jnp.asarray([5.0, 0.0]),
                       jnp.zeros((1, 2), jnp.int32), jnp.zeros((1, 2), bool), True,
                       obstacles=obstacles.stack([(np.zeros((0, 4)), pillars)]))
    _, info = one_step(MIXED, spec, np.zeros((2, 2)))
    assert info.collided[0].tolist() == [False, True]  # robot 0 burger, robot 1 waffle_pi
    # One model: every robot at d/2 (two burgers: neither is hit).
    _, info = one_step(SimConfig(pos_noise=0.0, heading_noise=0.0), spec, np.zeros((2, 2)))
    assert info.collided[0].tolist() == [False, False]


def test_identical_numbers_under_two_names_run_as_one_model():
    # A team of burger and a renamed copy takes the per-robot path; its rollout is the
    # one-model rollout (the arrays hold the same numbers as the floats).
    twin = dataclasses.replace(BURGER, name="burger-twin")
    sim_two = SimConfig(team=(BURGER, twin))
    assert sim_two.mixed_models
    cfg = scenarios.make_config("difficult", num_agents=6)
    spec = scenarios.sample(KEY, cfg, SimConfig(), 4)
    none = make_policy("none", SimConfig())
    one, _ = run_policy(none, SimConfig(), spec, KEY)
    two, _ = run_policy(none, sim_two, spec, KEY)
    np.testing.assert_array_equal(one.status, two.status)
    np.testing.assert_allclose(one.pose, two.pose, atol=1e-5)
    np.testing.assert_allclose(one.stats.finish_time, two.stats.finish_time, atol=1e-6)


# ---- scene files -----------------------------------------------------------------------------


SCENE = """
[[robot]]
start = [-1.5, 0.0, 0.0]
goal = [1.5, 0.0]
{first}

[[robot]]
start = [1.5, 0.45, 3.14159]
goal = [-1.5, 0.45]
"""


def test_a_scene_file_names_each_robots_profile(tmp_path):
    f = tmp_path / "scene.toml"
    f.write_text(SCENE.format(first='profile = "waffle_pi"'))
    lay = custom.load_layout(f)
    assert lay.profiles == (WAFFLE, None)
    sim = custom.scene_sim(f, SimConfig())
    assert sim.team == (WAFFLE, BURGER)
    # Starts 0.45 m apart: clear of the pair's 0.415 m although the team's largest d is 0.53.
    spec = custom.sample(KEY, custom.CustomConfig(path=str(f)), sim, 1)
    np.testing.assert_allclose(spec.nominal_time[0], [(3.0 - 0.1) / 0.26, (3.0 - 0.1) / 0.22],
                               rtol=1e-6)
    # The simulator must run the file's robots.
    with pytest.raises(ValueError, match="robot 0 is a waffle_pi, but the simulator's robot 0 "
                       "is a burger"):
        custom.sample(KEY, custom.CustomConfig(path=str(f)), SimConfig(), 1)
    # A file naming only what the simulator runs leaves it as it is.
    plain = SimConfig(profile=WAFFLE)
    f.write_text(SCENE.format(first='profile = "waffle_pi"').replace(
        "goal = [-1.5, 0.45]", 'goal = [-1.5, 0.45]\nprofile = "waffle_pi"').replace(
        "0.45", "0.6"))
    assert custom.scene_sim(f, plain) is plain


def test_a_scene_profile_file_is_read_from_the_scene_folder(tmp_path):
    (tmp_path / "tiny.toml").write_text('name = "tiny"\nv_max = 0.1\nw_max = 1.0\n'
                                        'radius = 0.05\n')
    f = tmp_path / "scene.toml"
    f.write_text(SCENE.format(first='profile = "tiny.toml"'))
    sim = custom.scene_sim(f, SimConfig())
    assert sim.robot(0).name == "tiny" and sim.robot(0).radius_m == 0.05
    np.testing.assert_allclose(robots.danger_matrix(sim, 2)[0, 1], 0.05 + 0.105 + 0.09,
                               rtol=1e-6)


@pytest.mark.parametrize(("line", "message"), [
    ('profile = "segway"', "scene.toml: robot 0: unknown robot profile 'segway'"),
    ("profile = 3", "scene.toml: robot 0: profile must be a robot model's name or a .toml "
     "file, got 3"),
    ('profile = "missing.toml"', "scene.toml: robot 0: profile file .*missing.toml' does not "
     "exist"),
])
def test_a_bad_scene_profile_is_one_line_naming_the_robot(tmp_path, line, message):
    f = tmp_path / "scene.toml"
    f.write_text(SCENE.format(first=line))
    with pytest.raises(ValueError, match=message) as err:
        custom.load_layout(f)
    assert "\n" not in str(err.value)


def test_scene_starts_are_checked_at_each_pairs_danger_radius(tmp_path):
    f = tmp_path / "scene.toml"
    # Robot 1 (a burger) starts beside robot 0 (a waffle_pi): 0.41 m is inside their 0.415 m,
    # 0.42 m is clear (though not of two waffles' 0.53 m).
    for gap, refused in ((0.41, True), (0.42, False)):
        f.write_text(SCENE.format(first='profile = "waffle_pi"').replace(
            "start = [1.5, 0.45, 3.14159]", f"start = [-1.5, {gap}, 0.0]"))
        sim = custom.scene_sim(f, SimConfig())
        if refused:
            with pytest.raises(ValueError, match=r"start 0.410 m apart, closer than d = 0.415 m"):
                custom.sample(KEY, custom.CustomConfig(path=str(f)), sim, 1)
        else:
            custom.sample(KEY, custom.CustomConfig(path=str(f)), sim, 1)


# ---- policies and the CLI --------------------------------------------------------------------


def test_a_policy_registered_for_one_model_refuses_a_mixed_team():
    from lrcam import policies

    policies.register_policy("one-model", policies.REGISTRY["hj-pairwise"],
                             policies.OPTIONS["hj-pairwise"])
    try:
        with pytest.raises(ValueError, match="policy 'one-model' runs one robot model, not the "
                           "team burger,waffle_pi: per-pair HJ tables for mixed teams are not "
                           "wired into it yet .a team of mixed models runs none, hj-pairwise, "
                           "hj-mip, hj-rule, orca, orca-full-speed, lrcam or lrcam-shield."):
            make_policy("one-model", MIXED)
        make_policy("one-model", SimConfig())  # one model: as registered
    finally:
        del policies.REGISTRY["one-model"], policies.OPTIONS["one-model"]


def test_orca_keeps_a_mixed_team_apart():
    # A circle of six (burger, waffle_pi in turn) swapping places, and a head-on pair, over
    # random trials: the simulator's own collision flags stay down.
    sim = SimConfig(team=(BURGER, WAFFLE))
    policy = make_policy("orca", sim)
    for name, n in (("difficult", 6), ("crossing", 2)):
        cfg = scenarios.make_config(name, num_agents=n)
        spec = scenarios.sample(jax.random.key(3), cfg, sim, 6)
        state, _ = run_policy(policy, sim, spec, jax.random.key(4))
        status = np.asarray(state.status)
        assert not (status == COLLIDED).any(), name
        assert (status == REACHED).mean() > 0.9, name
        assert not (status == TRAVELLING).any()
        # The closest approach kept each pair's own d_ij: at least the smallest (two burgers').
        assert float(np.min(state.stats.min_separation)) >= 0.3


def test_orca_gives_each_agent_its_own_radius_and_speed():
    from lrcam import protocol
    from lrcam.policies.orca import OrcaPolicy
    from lrcam.policy_options import OrcaConfig

    cfg = OrcaConfig()
    runner = OrcaPolicy(MIXED, cfg)
    spec = make_spec(MIXED, [[0, 0, 0], [0.6, 0, math.pi], [0, 3, 0]], [[3, 0], [-3, 0], [3, 3]])
    state = env.reset(MIXED, spec, KEY)
    inp = protocol.PolicyInput(MIXED, spec, state, env.default_commands(MIXED, spec, state))
    runner.act(None, inp, (), KEY)
    rvo = runner._episodes[0].rvo
    for k, model in enumerate((BURGER, WAFFLE, BURGER)):
        assert rvo.get_agent_radius(k) == pytest.approx(model.radius_m + 0.045 + cfg.radius_margin)
        assert rvo.get_agent_max_speed(k) == pytest.approx(model.v_max)


def test_cli_runs_a_mixed_team_with_orca_and_refuses_a_bad_profile(capsys):
    argv = ["evaluate", "--profile", "burger,waffle_pi", "--agents", "4", "--trials", "2",
            "--repeats", "1", "--quiet"]
    assert main(argv + ["--policy", "orca"]) == 0
    assert "orca" in capsys.readouterr().out
    assert main(["evaluate", "--profile", "burger,segway", "--policy", "orca"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "unknown robot profile 'segway'" in err


def test_cli_simulate_names_each_robots_model(tmp_path, capsys):
    f = tmp_path / "scene.toml"
    f.write_text(SCENE.format(first='profile = "waffle_pi"'))
    assert main(["simulate", "--scenario", "custom", "--scenario-file", str(f),
                 "--policy", "orca"]) == 0
    out = capsys.readouterr().out
    assert "robot 0 (waffle_pi): reached" in out and "robot 1 (burger): reached" in out


def test_the_danger_radius_of_a_one_model_team_may_still_be_given():
    sim = SimConfig(team=(WAFFLE,), danger_radius=0.6)
    assert sim.danger_radius == 0.6 and sim.obstacle_radius == 0.3
    assert dataclasses.replace(MIXED, team=(), danger_radius=FROM_PROFILE).danger_radius == 0.3
