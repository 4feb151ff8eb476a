"""The shipped LR-CAM policy: it loads, beats `none`, follows its default when nothing is near,
and the shield and partial-adoption options do what they say."""

import json
import math

import jax
import numpy as np
import pytest

from helpers import make_spec
from lrcam import scenarios
from lrcam.cli import main
from lrcam.config import SimConfig
from lrcam.evaluation import evaluate, run_policy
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


def test_lrcam_follows_the_default_when_alone():
    spec = make_spec(SIM, [[0, 0, 0], [0, 4, 0]], [[3, 0], [3, 4]])
    state, traj = run_policy(make_policy("lrcam", SIM), SIM, spec, jax.random.key(0), record=True)
    assert np.asarray(state.status[0]).tolist() == [1, 1]  # both reached
    assert np.asarray(traj.overriding).mean() < 0.1


def test_shield_overrides_whenever_the_hj_value_is_low():
    spec = make_spec(SIM, [[0, 0, 0], [0.6, 0, math.pi]], [[3, 0], [-3, 0]])
    policy = make_policy("lrcam-shield", SIM)
    from lrcam import env

    state = env.reset(SIM, spec, jax.random.key(0))
    default = env.default_commands(SIM, spec, state)
    memory = policy.init(policy.params, SIM, spec)
    cmd, over, _ = policy.act(policy.params, env.PolicyInput(SIM, spec, state, default), memory,
                              jax.random.key(1))
    assert np.asarray(over).tolist() == [[True, True]]
    assert np.allclose(np.asarray(cmd[..., 0]), SIM.profile.v_max)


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


def test_the_old_partial_adoption_option_is_refused_with_its_new_name():
    with pytest.raises(ValueError, match="now the scenario option num_filtered"):
        make_policy("lrcam", SIM, lrcam_agents=2)


@pytest.mark.parametrize("top_k", [None, 6])
def test_unseen_eight_robot_team_runs_with_all_or_the_six_most_critical(top_k):
    cfg = scenarios.make_config("difficult", num_agents=8)
    policy = make_policy("lrcam", SIM, **({} if top_k is None else {"top_k": top_k}))
    res = evaluate(policy, "difficult", cfg, SIM, trials=4, repeats=1, progress=False)
    assert res.agents == 8 and res.stat("success_rate")["mean"] is not None


def _min_values_before_each_step(sim, traj):
    """min_j V_ij of every robot on the true poses each decision was made from, computed
    independently of the policy (noise-free sim: the policy saw the same poses)."""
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


@pytest.mark.parametrize(("args", "message"), [
    (["--policy", "lrcam", "--gate", "0"], "--gate: must be a positive number or inf, got 0"),
    (["--policy", "lrcam", "--gate", "soon"], "--gate: expected a number or inf, got 'soon'"),
    (["--policy", "hj-rule", "--gate", "0.3"], "--gate applies to --policy lrcam"),
    (["--policy", "lrcam", "--horizon", "-1"], "--horizon: must be >= 0, got -1"),
    (["--policy", "lrcam", "--horizon", "inf"], "--horizon: must be a finite number, got inf"),
    (["--policy", "orca", "--horizon", "1"], "--horizon applies to --policy lrcam"),
])
def test_bad_gate_or_horizon_is_a_one_line_error(args, message, capsys):
    assert main(["evaluate", *args, "--trials", "2", "--repeats", "1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) <= 2
