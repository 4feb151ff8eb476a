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


def _min_values_before_each_step(sim, traj, skip_parked=False):
    """min_j V_ij of every robot on the true poses each decision was made from, computed
    independently of the policy (noise-free sim: the policy saw the same poses); with
    ``skip_parked`` over the neighbours that had not reached their goal (stop-and-stay)."""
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
    return v.min(axis=2).reshape(t, b, n)


def test_the_gate_lets_lrcam_override_only_near_the_tube():
    sim = SimConfig(pos_noise=0.0, heading_noise=0.0)
    cfg = scenarios.make_config("difficult", num_agents=6)
    spec = scenarios.sample(jax.random.key(3), cfg, sim, 24)
    gate = 0.3
    _, traj = run_policy(make_policy("lrcam", sim, gate=gate), sim, spec, jax.random.key(4),
                         record=True)
    over = np.asarray(traj.overriding)
    vmin = _min_values_before_each_step(sim, traj)
    assert over.sum() > 100  # it does override, in the crowd
    assert vmin[over].max() < gate + 1e-4  # ... but only near the tube
    # Without the gate the same network overrides farther out too: the gate is not a no-op.
    _, raw = run_policy(make_policy("lrcam", sim, gate=math.inf), sim, spec, jax.random.key(4),
                        record=True)
    raw_over = np.asarray(raw.overriding)
    assert (_min_values_before_each_step(sim, raw)[raw_over] >= gate).sum() > 10


def test_parked_robots_do_not_open_the_gate_unless_asked():
    # Moderate scenes: robots park at goals scattered over the arena, beside others' routes.
    # Without the standoff tie-break, whose holds are overrides of their own (test_standoff).
    sim = SimConfig(pos_noise=0.0, heading_noise=0.0)
    spec = scenarios.sample(jax.random.key(5), scenarios.make_config("moderate", num_agents=8),
                            sim, 8)
    gate, eps = 0.3, make_policy("lrcam", sim).params.eps
    outside = {}
    for gate_parked in (False, True):
        policy = make_policy("lrcam", sim, gate=gate, gate_parked=gate_parked,
                             standoff_s=math.inf)
        _, traj = run_policy(policy, sim, spec, jax.random.key(6), record=True)
        over = np.asarray(traj.overriding)
        moving = _min_values_before_each_step(sim, traj, skip_parked=True)
        every = _min_values_before_each_step(sim, traj)
        # Overrides the gate (over the robots that may move) and the shield do not explain.
        outside[gate_parked] = int((over & (moving >= gate) & (every > eps + 1e-4)).sum())
        assert over.sum() > 100
    assert outside[False] == 0
    assert outside[True] > 10  # as trained, parked robots open it: the option is not a no-op
    with pytest.raises(ValueError, match="gate_parked must be true or false, got 'yes'"):
        make_policy("lrcam", sim, gate_parked="yes")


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
