"""The shipped LR-CAM policy: it loads, beats `none`, follows its default when nothing is near,
and the shield and partial-adoption options do what they say."""

import json
import math

import jax
import numpy as np
import pytest

from helpers import make_spec
from lrcam import protocol, scenarios
from lrcam.cli import main
from lrcam.config import SimConfig
from lrcam.evaluation import evaluate, run_policy
from lrcam.io import data_path
from lrcam.policies import make_policy
from lrcam.policies.lrcam import shipped_checkpoint

SIM = SimConfig()


def test_shipped_policy_loads_and_beats_none_on_four_robots():
    assert shipped_checkpoint().exists()
    cfg = scenarios.make_config("difficult", num_agents=4)
    lr = evaluate(make_policy("lrcam", SIM), "difficult", cfg, SIM, trials=20, repeats=1,
                  progress=False)
    none = evaluate(make_policy("none", SIM), "difficult", cfg, SIM, trials=20, repeats=1,
                    progress=False)
    assert none.stat("success_rate")["mean"] < 0.1
    assert lr.stat("success_rate")["mean"] >= 0.9
    assert lr.stat("restrictiveness")["mean"] < 0.5


def test_each_built_in_robot_gets_its_own_shipped_policy_and_it_keeps_a_team_apart():
    """waffle_pi (0.26 m/s, 1.82 rad/s, d = 0.53 m) gets lrcam_waffle_pi.msgpack, fine-tuned
    from burger's with configs/waffle_pi_adapt.toml; on the circle of 6 no waffle touches
    another and all arrive."""
    from lrcam.config import PROFILES, load_profile

    waffle = PROFILES["waffle_pi"]
    assert shipped_checkpoint(waffle).name == "lrcam_waffle_pi.msgpack"
    assert shipped_checkpoint(PROFILES["burger"]) == shipped_checkpoint()
    # Another robot (speeds of its own) falls back to burger's, which refuses it.
    assert shipped_checkpoint(load_profile("waffle_pi", v_max=0.3)) == shipped_checkpoint()
    sim = SimConfig(profile=waffle)
    cfg = scenarios.make_config("difficult", num_agents=6)
    result = evaluate(make_policy("lrcam", sim), "difficult", cfg, sim, trials=8, repeats=1,
                      progress=False)
    assert result.stat("collision_rate")["mean"] == 0.0
    assert result.stat("success_rate")["mean"] == 1.0


def test_lrcam_follows_the_default_when_alone():
    spec = make_spec(SIM, [[0, 0, 0], [0, 4, 0]], [[3, 0], [3, 4]])
    state, traj = run_policy(make_policy("lrcam", SIM), SIM, spec, jax.random.key(0), record=True)
    assert np.asarray(state.status[0]).tolist() == [1, 1]  # both reached
    assert np.asarray(traj.overriding).mean() < 0.1


@pytest.mark.parametrize("rule", ["stop", "turn"])
def test_shield_overrides_whenever_the_hj_value_is_low(rule):
    spec = make_spec(SIM, [[0, 0, 0], [0.6, 0, math.pi]], [[3, 0], [-3, 0]])
    policy = make_policy("lrcam-shield", SIM, shield_rule=rule)
    from lrcam import env

    state = env.reset(SIM, spec, jax.random.key(0))
    default = env.default_commands(SIM, spec, state)
    memory = policy.init(policy.params, SIM, spec)
    # One step, compiled as the rollout compiles it (op by op it takes several times longer).
    act = jax.jit(lambda p, s, d, m, k: policy.act(p, protocol.PolicyInput(SIM, spec, s, d), m, k))
    cmd, over, _ = act(policy.params, state, default, memory, jax.random.key(1))
    assert np.asarray(over).tolist() == [[True, True]]
    speed = np.asarray(cmd[..., 0])
    if rule == "turn":
        assert np.allclose(speed, SIM.profile.v_max)
    else:  # head on at 0.6 m, closing at 2 v_max: both stop (and turn in place)
        assert np.allclose(speed, 0.0) and np.all(np.abs(np.asarray(cmd[..., 1])) > 0)


def _shield_inputs(n=12, envs=8):
    from lrcam import env
    from lrcam import reachability as hj

    cfg = scenarios.make_config("random", num_agents=n, preset="dense")
    spec = scenarios.sample(jax.random.key(5), cfg, SIM, envs)
    state = env.reset(SIM, spec, jax.random.key(6))
    table = hj.load_table(SIM.profile, SIM.danger_radius)
    return spec, state, table, env.default_commands(SIM, spec, state)


def test_the_turn_rule_is_hj_pairwise_avoidance_and_the_stop_rule_is_never_worse():
    from lrcam import reachability as hj
    from lrcam.policies.hj_common import avoid_command
    from lrcam.shield import guard
    from lrcam.shield.config import ShieldConfig
    from lrcam.shield.frame import most_critical, pair_states

    spec, state, table, default = _shield_inputs()
    active = np.ones(default.shape[:2], bool)

    @jax.jit  # one program, as the rollout runs it (op by op it takes several times longer)
    def rules(spec, state, table, default, active):
        x, v, _ = pair_states(SIM, spec, state, table)
        _, _, x_j = most_critical(x, v)
        turn, guarded = guard.apply(ShieldConfig("turn"), SIM, spec, state, table, np.inf,
                                    default, active)
        stop, _ = guard.apply(ShieldConfig("stop", static_obstacles=False), SIM, spec, state,
                              table, np.inf, default, active)
        return (turn, guarded, stop, avoid_command(SIM, table, x_j),
                hj.command_worst_values(table, x_j, SIM.profile, SIM.dt,
                                        guard.rule_commands("stop")))

    turn, guarded, stop, avoid, every = rules(spec, state, table, default, active)
    assert np.asarray(guarded).all()  # eps = inf: the shield drives every robot
    np.testing.assert_array_equal(np.asarray(turn), np.asarray(avoid))
    # Each robot's one-step worst case of every candidate against its most critical neighbour,
    # then of the command each rule drove (found among the candidates by its value).
    every = np.asarray(every)  # [B, N, 10]
    scale = np.array([SIM.profile.v_max, SIM.profile.w_max])
    cands = np.asarray(guard.rule_commands("stop")) * scale

    def worst(cmd):
        match = np.all(np.isclose(np.asarray(cmd)[..., None, :], cands), axis=-1)
        assert (match.sum(-1) == 1).all()  # every command driven is one of the candidates
        return np.take_along_axis(every, match.argmax(-1)[..., None], -1)[..., 0]

    w_stop, w_turn = worst(stop), worst(turn)
    assert (w_stop >= w_turn).all()
    stopped = np.asarray(stop)[..., 0] == 0.0
    assert stopped.any() and (w_stop[stopped] > w_turn[stopped]).all()  # it stops only to gain


def test_partial_adoption_reports_both_groups(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["evaluate", "--policy", "lrcam", "--agents", "5", "--filtered", "2",
                 "--trials", "6", "--repeats", "1", "--quiet", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert set(result["groups"]) == {"filtered", "unfiltered"}
    assert "filtered robots" in capsys.readouterr().out
    # Robots 2..4 never override.
    cfg = scenarios.make_config("difficult", num_agents=5, num_filtered=2)
    spec = scenarios.sample(jax.random.key(0), cfg, SIM, 4)
    _, traj = run_policy(make_policy("lrcam", SIM), SIM, spec, jax.random.key(1), record=True)
    assert not np.asarray(traj.overriding)[..., 2:].any()
    assert np.asarray(traj.overriding)[..., :2].any()


def test_a_misspelled_or_unknown_option_is_refused_with_its_name():
    with pytest.raises(ValueError, match=r"unknown option 'gat' for policy 'lrcam' \(known: "
                       r"checkpoint, shield, top_k,"):
        make_policy("lrcam", SIM, gat=0.2)
    with pytest.raises(ValueError, match="unknown option 'lrcam_agents' for policy 'lrcam'"):
        make_policy("lrcam", SIM, lrcam_agents=2)  # now the scenario's num_filtered
    with pytest.raises(ValueError, match="shield_rule must be one of stop, turn, got 'brake'"):
        make_policy("lrcam", SIM, shield_rule="brake")


@pytest.mark.parametrize("top_k", [None, 6])
def test_unseen_eight_robot_team_runs_with_all_or_the_six_most_critical(top_k):
    cfg = scenarios.make_config("difficult", num_agents=8)
    policy = make_policy("lrcam", SIM, **({} if top_k is None else {"top_k": top_k}))
    res = evaluate(policy, "difficult", cfg, SIM, trials=4, repeats=1, progress=False)
    assert res.agents == 8 and res.stat("success_rate")["mean"] is not None


def _min_values_before_each_step(sim, traj, skip_parked=False, skip=None):
    """min_j V_ij of every robot on the true poses each decision was made from, computed
    independently of the policy (noise-free sim: the policy saw the same poses); with
    ``skip_parked`` over the neighbours that had not reached their goal (stop-and-stay), and
    without the pairs ``skip`` [T, B, N, N]."""
    from lrcam import reachability as hj
    from lrcam.dynamics import pairwise_relative_states

    table = hj.load_table(sim.profile, sim.danger_radius)
    pose = np.asarray(traj.pose[:-1])  # [T, B, N, 3]
    t, b, n, _ = pose.shape
    flat = pose.reshape(t * b, n, 3)
    v = np.array(hj.values(table, pairwise_relative_states(flat, flat)))
    v[:, np.arange(n), np.arange(n)] = np.inf
    status = np.asarray(traj.status[:-1]).reshape(t * b, n)
    from lrcam.env import ABSENT

    v[np.broadcast_to(status[:, None, :] == ABSENT, v.shape)] = np.inf
    if skip_parked:
        from lrcam.env import REACHED

        v[np.broadcast_to(status[:, None, :] == REACHED, v.shape)] = np.inf
    if skip is not None:
        v[skip.reshape(v.shape)] = np.inf
    return v.min(axis=2).reshape(t, b, n)


def _behind_walls(traj, segments):
    """[T, B, N, N]: the segment between robots i and j crosses one of their episode's wall
    segments [B, S, 4], on the poses each decision was made from."""
    p = np.asarray(traj.pose[:-1], np.float64)[..., :2]  # [T, B, N, 2]
    walls = np.asarray(segments, np.float64)[None, :, None, None]  # [1, B, 1, 1, S, 4]
    return _crosses(p[:, :, :, None, :], p[:, :, None, :, :], walls)


def _crosses(a, b, walls):
    """[...]: the segments a -> b [..., 2] properly cross one of ``walls`` [..., S, 4] (by
    orientations: written here apart from the package's geometry)."""
    p, q = a[..., None, :], b[..., None, :]
    c, d = walls[..., :2], walls[..., 2:]

    def side(o, u, w):  # the sign of the turn o -> u -> w
        return np.sign((u[..., 0] - o[..., 0]) * (w[..., 1] - o[..., 1])
                       - (u[..., 1] - o[..., 1]) * (w[..., 0] - o[..., 0]))

    cross = (side(p, q, c) * side(p, q, d) < 0) & (side(c, d, p) * side(c, d, q) < 0)
    return cross.any(axis=-1)


def test_a_robot_behind_a_wall_does_not_open_the_gate():
    """Doorways (two rooms, eight robots): with ``gate_sight`` on, no robot is
    overridden where the gate over the neighbours in sight is shut, the shield's mover test
    passes against every neighbour and it is clear of walls and stationary robots (the
    shield's own cases), as computed here from the poses; without it robots behind the wall
    open the gate too, and the network overrides there (the option is not a no-op)."""
    from lrcam.shield.static import static_bound

    sim = SimConfig(pos_noise=0.0, heading_noise=0.0)
    spec = scenarios.sample(jax.random.key(5), scenarios.make_config("doorway", num_agents=8),
                            sim, 8)
    gate, eps = 0.3, make_policy("lrcam", sim).params.eps
    segments = np.asarray(spec.obstacles.segments)
    outside = {}
    for sight in (True, False):
        policy = make_policy("lrcam", sim, gate=gate, gate_sight=sight, standoff_s=math.inf)
        _, traj = run_policy(policy, sim, spec, jax.random.key(6), record=True)
        over = np.asarray(traj.overriding)
        hidden = _behind_walls(traj, segments)
        in_sight = _min_values_before_each_step(sim, traj, skip_parked=True, skip=hidden)
        every = _min_values_before_each_step(sim, traj)
        pose = np.asarray(traj.pose[:-1], np.float64)
        # The shield's own cases, with room: within d/2 + 0.15 m of a wall, or within two of
        # its bounds from a stationary robot (where the gaps it closes between two lie).
        clear = _wall_clearance(pose[..., :2], segments) > sim.obstacle_radius + 0.15
        status = np.asarray(traj.status[:-1])
        still = (status != 0)[:, :, None, :]  # parked or wrecked: the shield's obstacles
        near = np.linalg.norm(pose[:, :, :, None, :2] - pose[:, :, None, :, :2], axis=-1)
        clear &= ~np.any(still & (near < 2 * static_bound(sim) + 0.03) & (near > 0), axis=-1)
        outside[sight] = int((over & (in_sight >= gate) & (every > eps + 1e-4) & clear).sum())
        assert over.sum() > 100
    assert outside[True] == 0
    assert outside[False] > 10


def test_hidden_is_a_crossed_wall_or_a_pillar_between_the_centres():
    """``lrcam.shield.gate.hidden`` on 4,000 random pairs among random walls and pillars,
    against the crossing by orientations and the distance of 2,001 points of the segment from
    each pillar's centre (pairs within 1 mm of a touch left out)."""
    from lrcam import obstacles
    from lrcam.shield.gate import hidden

    rng = np.random.default_rng(11)
    walls = rng.uniform(-2, 2, (6, 4))
    pillars = np.column_stack([rng.uniform(-2, 2, (4, 2)), rng.uniform(0.1, 0.4, 4)])
    obs = obstacles.stack([(walls, pillars)])
    a, b = rng.uniform(-2.5, 2.5, (2, 1, 4000, 2))
    got = np.asarray(hidden(obs, a, b))[0]
    s = np.linspace(0, 1, 2001)[:, None, None]
    pts = a[0] + s * (b[0] - a[0])  # [2001, 4000, 2]
    gap = np.linalg.norm(pts[:, :, None] - pillars[:, :2], axis=-1).min(axis=0) - pillars[:, 2]
    crossed = _crosses(a[0], b[0], walls)
    want = crossed | np.any(gap < 0, axis=-1)
    sure = np.all(np.abs(gap) > 1e-3, axis=-1)
    assert sure.sum() > 3800 and 500 < want[sure].sum() < 3500
    assert np.array_equal(got[sure], want[sure])


def _wall_clearance(xy, segments):
    """[T, B, N]: the distance of each robot centre from its episode's nearest wall segment."""
    p = xy[..., None, :]  # [T, B, N, 1, 2]
    q = np.asarray(segments, np.float64)[None, :, None]  # [1, B, 1, S, 4]
    c, d = q[..., :2], q[..., 2:]
    u = d - c
    t = np.clip(np.sum((p - c) * u, -1) / np.maximum(np.sum(u * u, -1), 1e-12), 0, 1)
    return np.linalg.norm(p - c - t[..., None] * u, axis=-1).min(axis=-1)


@pytest.mark.parametrize(("args", "message"), [
    (["--policy", "lrcam", "--gate", "0"], "--gate: must be a positive number or inf, got 0"),
    (["--policy", "lrcam", "--gate", "soon"], "--gate: expected a number or inf, got 'soon'"),
    (["--policy", "hj-rule", "--gate", "0.3"], "--gate applies to --policy lrcam"),
    (["--policy", "lrcam", "--horizon", "-1"], "--horizon: must be >= 0, got -1"),
    (["--policy", "lrcam", "--horizon", "inf"], "--horizon: must be a finite number, got inf"),
    (["--policy", "orca", "--horizon", "1"], "--horizon applies to --policy lrcam"),
    (["--policy", "orca", "--shield-rule", "turn"], "--shield-rule applies to --policy lrcam"),
    (["--policy", "hj-mip", "--gate-parked"], "--gate-parked applies to --policy lrcam"),
    (["--policy", "lrcam", "--shield-rule", "brake"], "invalid choice: 'brake'"),
    (["--policy", "orca", "--static-obstacles", "on"], "--static-obstacles applies to --policy"),
    (["--policy", "lrcam", "--static-obstacles", "yes"], "invalid choice: 'yes'"),
    (["--policy", "lrcam", "--static-obstacles", "on", "--shield-rule", "turn"],
     "static_obstacles needs the shield rule stop"),
    (["--policy", "lrcam", "--circle-turns", "0"], "must be a positive number or inf, got 0"),
    (["--policy", "hj-rule", "--circle-turns", "2"], "--circle-turns applies to --policy lrcam"),
    (["--policy", "lrcam", "--standoff-s", "-1"], "must be a positive number or inf, got -1"),
    (["--policy", "orca", "--standoff-s", "12"], "--standoff-s applies to --policy lrcam"),
    (["--policy", "lrcam", "--static-obstacles", "off", "--standoff-s", "12"],
     "standoff_s makes a yielding robot a stationary obstacle of the shield"),
    (["--policy", "lrcam", "--checkpoint", str(data_path("lrcam_burger_paper.msgpack")),
      "--circle-turns", "2"], "circle_turns hands a circling robot to its default behind"),
])
def test_bad_gate_or_horizon_is_a_one_line_error(args, message, capsys):
    assert main(["evaluate", *args, "--trials", "2", "--repeats", "1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) <= 2


def test_a_network_that_circles_hands_the_robot_to_its_default_for_a_while():
    """Fed the same near miss step after step, the network overrides; once it has turned
    its robot circle_turns full turns without a break, its gate stays shut for CIRCLE_PAUSE_S
    (the actions it remembers read "followed"), then opens again. The rule is replayed here
    from the remembered actions alone."""
    from lrcam import env
    from lrcam.protocol import PolicyInput
    from lrcam.shield.gate import CIRCLE_PAUSE_S

    turns = 0.5
    policy = make_policy("lrcam", SIM, circle_turns=turns)
    spec = make_spec(SIM, [[0, 0, 0], [0.7, 0.2, np.pi]], [[3, 0], [-3, 0]])
    state = env.reset(SIM, spec, jax.random.key(0))
    default = np.tile(np.float32([SIM.profile.v_max, 0.0]), (1, 2, 1))
    inp = PolicyInput(SIM, spec, state, default)
    act = jax.jit(lambda m: policy.act(policy.params, inp, m, jax.random.key(1)))
    memory = policy.init(policy.params, SIM, spec)
    acted = []
    for _ in range(60):
        _, _, memory = act(memory)
        acted.append(int(memory.gated.actions[0, 0, 0]) != env.FOLLOW)
    per_step = SIM.profile.w_max * SIM.dt  # both overrides turn at full rate
    pause, turned, shut, shut_steps = round(CIRCLE_PAUSE_S / SIM.dt), 0.0, 0, 0
    for a in acted:
        if shut:
            assert not a
            shut, shut_steps = shut - 1, shut_steps + 1
            continue
        turned = turned + per_step if a else 0.0
        if turned >= 2 * np.pi * turns - 1e-6:
            turned, shut = 0.0, pause
    assert shut_steps >= pause and sum(acted) > 2 * np.pi * turns / per_step
    with pytest.raises(ValueError, match="circle_turns must be a positive number of turns"):
        make_policy("lrcam", SIM, circle_turns=0)
    with pytest.raises(ValueError, match="circle_turns .* needs the shield"):
        make_policy("lrcam", SIM, shield=False, circle_turns=2)
