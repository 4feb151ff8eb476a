"""Training behind the HJ shield (``shield = true``): rollouts run as lrcam-shield deploys, a
step records the turn the shield drove, a step into the shield's region pays the penalty, and
a network trained behind the shield is deployed behind it. (A shielded run that resumes:
tests/test_training_scenes.py.)"""

import dataclasses
from pathlib import Path

import jax
import numpy as np
import pytest

from helpers import FIXTURES, ROOT
from lrcam import env, scenarios
from lrcam import reachability as hj
from lrcam.config import SimConfig
from lrcam.evaluation import run_policy
from lrcam.learned.checkpoint import load_policy_checkpoint, save_policy
from lrcam.policies import make_policy
from lrcam.policies.lrcam import shipped_checkpoint
from lrcam.policy_options import trained_behind_shield
from lrcam.rewards import RewardConfig
from lrcam.training import checkpoint as ckpt
from lrcam.training.config import TrainConfig, differences, load_config
from lrcam.training.ppo import MiniBatch, loss_fn
from lrcam.training.rollout import TrainingShield, collect, start

PAIRS = TrainConfig(agents=(2,), scenarios=("crossing",), shield=True)


@pytest.fixture(scope="module")
def head_on():
    """A fresh (untrained, sampling) network on 32 head-on pairs, 200 steps behind the
    shield with penalty 0 and -3, and without it; the same keys for all three."""
    sim = SimConfig()
    agent = ckpt.make_agent(PAIRS)
    params = agent.nets.init(jax.random.key(0))
    table = hj.load_table(sim.profile, sim.danger_radius)
    eps = hj.filter_eps(table, sim.profile, sim.dt)
    sc = scenarios.make_config("crossing", num_agents=2, angle_deg=180.0)
    spec = scenarios.sample(jax.random.key(4), sc, sim, 32)
    carry = start(agent, params, table, sim, spec, jax.random.key(1))

    def run(shield):
        batch, _ = collect(agent, params, table, sim, RewardConfig(), carry, spec,
                           jax.random.key(2), 200, shield=shield)
        return jax.tree_util.tree_map(np.asarray, batch)

    return eps, run(None), run(TrainingShield(eps, 0.0)), run(TrainingShield(eps, -3.0))


def test_behind_the_shield_head_on_pairs_never_collide(head_on):
    _, bare, shielded, _ = head_on
    assert bare.collided.sum() >= 10  # the random network alone crashes the pairs
    assert shielded.collided.sum() == 0 and shielded.reached.sum() > 0
    assert not bare.shielded.any()
    assert shielded.shielded.any() and not (shielded.shielded & ~shielded.alive).any()


def test_a_shielded_step_records_the_turn_it_drove_with_its_log_probability(head_on):
    _, _, b, _ = head_on
    # The avoidance turn is never "straight" for a head-on pair inside the margin, so every
    # shielded step is recorded as a full turn, whatever the network sampled.
    assert np.isin(b.actions[b.shielded], (env.TURN_LEFT, env.TURN_RIGHT)).all()
    logp = jax.nn.log_softmax(b.logits)
    taken = np.take_along_axis(np.asarray(logp), b.actions[..., None], axis=-1)[..., 0]
    assert np.allclose(b.logp[b.alive], taken[b.alive], atol=1e-5)


def test_the_step_into_the_shields_region_pays_the_penalty(head_on):
    _, _, free, paid = head_on
    assert (free.actions == paid.actions).all()  # the penalty changes no decision
    diff = paid.rewards - free.rewards
    assert np.allclose(diff[diff != 0], -3.0 * RewardConfig().scale)
    # It is paid on step t exactly when the shield drives the same robot on step t + 1.
    pays = diff[:-1] < 0
    assert pays.sum() > 0
    still = paid.alive[:-1] & paid.alive[1:] & ~paid.terminal[:-1]
    assert (pays[still] == paid.shielded[1:][still]).all()


def test_shielded_steps_train_the_actor_only_with_shield_actor(head_on):
    _, _, b, _ = head_on
    agent = ckpt.make_agent(PAIRS)
    params = agent.nets.init(jax.random.key(0))
    rng = np.random.default_rng(0)
    adv = rng.normal(size=b.rewards.shape).astype(np.float32)
    ret = np.zeros_like(adv)
    # Other advantages and actions on the shielded steps only.
    adv2 = np.where(b.shielded, adv + 3.0 * rng.normal(size=adv.shape), adv).astype(np.float32)
    batch2 = b._replace(actions=np.where(b.shielded, (b.actions + 1) % 3, b.actions))

    grads = {}
    for flag in (False, True):
        cfg = dataclasses.replace(PAIRS, shield_actor=flag)
        grads[flag] = jax.jit(jax.grad(
            lambda p, mb, cfg=cfg: loss_fn(p, agent, cfg, mb, 1.0)[1]["actor_loss"]))

    def actor(flag, batch, a):
        # The actor loss's gradient (its value at the old parameters is -c H whatever A is).
        grad = grads[flag](params, MiniBatch(batch, a, ret))
        return np.concatenate([np.ravel(g) for g in jax.tree_util.tree_leaves(grad)])

    assert b.shielded.sum() > 20
    without = actor(False, b, adv)
    assert np.array_equal(without, actor(False, batch2, adv2))
    with_ = actor(True, b, adv)
    changed = with_ - actor(True, batch2, adv2)
    assert np.linalg.norm(changed) > 0.1 * np.linalg.norm(with_)
    assert not np.allclose(with_, without)


def test_a_network_trained_behind_the_shield_is_deployed_behind_it(tmp_path):
    sim = SimConfig()
    circle = str(FIXTURES / "lrcam_burger_circle.msgpack")
    agent, params, meta = load_policy_checkpoint(circle)
    shielded = tmp_path / "shielded.msgpack"
    save_policy(shielded, agent, params, meta["profile"], {**meta["info"], "shield": True})
    assert not trained_behind_shield(meta)
    assert trained_behind_shield(load_policy_checkpoint(shielded)[2])
    sc = scenarios.make_config("crossing", num_agents=2, angle_deg=180.0)
    spec = scenarios.sample(jax.random.key(7), sc, sim, 16)

    def overrides(policy):
        state, _ = run_policy(policy, sim, spec, jax.random.key(8))
        return np.asarray(state.stats.override_steps)

    def make(sim, **options):
        return make_policy("lrcam", sim, **options)

    as_trained = make(sim, checkpoint=str(shielded))
    assert as_trained.name == "lrcam"
    assert (overrides(as_trained) == overrides(make(sim, checkpoint=circle, shield=True))).all()
    assert (overrides(make(sim, checkpoint=str(shielded), shield=False))
            == overrides(make(sim, checkpoint=circle))).all()
    # The shipped default is such a network.
    assert trained_behind_shield(load_policy_checkpoint(shipped_checkpoint())[2])
    with pytest.raises(ValueError, match="shield must be true or false, got 'yes'"):
        make_policy("lrcam", sim, shield="yes")


def test_the_shipped_recipe_is_the_config_the_default_was_trained_with():
    # Two stages: v3 (configs/general_shield.toml), then v4 from it
    # (configs/general_shield_finetune.toml, `--init lrcam_burger_v3.msgpack`).
    run = load_policy_checkpoint(shipped_checkpoint())[2]["info"]["run"]
    trained_with, init = run.split(",")[0].split(" --init ")
    assert Path(trained_with).name == "v4_config.toml"
    finetune = load_config(ROOT / "configs" / "general_shield_finetune.toml")
    assert finetune == load_config(ROOT / trained_with)
    assert Path(init).name == "lrcam_burger_v3.msgpack"  # kept with the tests' fixtures
    first = load_policy_checkpoint(FIXTURES / Path(init).name)[2]["info"]["run"].split(",")[0]
    assert Path(first).name == "v3_config.toml"
    recipe = load_config(ROOT / "configs" / "general_shield.toml")
    assert recipe == load_config(ROOT / first)
    assert recipe.shield and not recipe.shield_actor
    # The second stage changes the learning rates and the length only.
    assert differences(recipe, finetune) == ["lr_vae", "lr_critic", "lr_actor"]


@pytest.mark.parametrize("field,value,message", [
    ("shield", 1, "shield must be true or false, got 1"),
    ("shield_actor", "no", "shield_actor must be true or false, got 'no'"),
    ("shield_penalty", 2.0, "shield_penalty must be a number in [-1000, 0], got 2.0"),
    ("shield_penalty", float("nan"), "shield_penalty must be a number in [-1000, 0], got nan"),
    ("override_cost", 1, "override_cost must be a number in [-300, 0], got 1"),
])
def test_bad_shield_settings_are_named(field, value, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        dataclasses.replace(PAIRS, **{field: value})


def test_adapting_a_shielded_checkpoint_keeps_it_behind_the_shield(tmp_path):
    """`lrcam adapt` trains on behind the shield the checkpoint was trained behind and says so
    in what it writes (issue 39: it used to write shield = false, and the adapted policy then
    collided like `none` on the head-on crossing)."""
    from lrcam.metrics import summarise
    from lrcam.training.adapt import adapt

    out = tmp_path / "adapted.msgpack"
    adapt(shipped_checkpoint(), "difficult", 2, 1, out, progress=False,
          overrides={"envs_per_task": 8, "eval_trials": 8})
    info = load_policy_checkpoint(out)[2]["info"]
    assert info["shield"] is True and info["shield_actor"] is False
    assert info["shield_penalty"] == PAIRS.shield_penalty
    sim = SimConfig()
    sc = scenarios.make_config("crossing", num_agents=2, angle_deg=180.0)
    spec = scenarios.sample(jax.random.key(7), sc, sim, 16)
    adapted = make_policy("lrcam", sim, checkpoint=str(out))
    assert adapted.options.shield is True
    collided = {name: summarise(spec, run_policy(p, sim, spec, jax.random.key(8))[0])
                .collision_rate for name, p in (("adapted", adapted),
                                                ("none", make_policy("none", sim)))}
    assert collided["adapted"] == 0.0 and collided["none"] > 0.5


@pytest.mark.parametrize("info", [[1, 2], "shield", 3])
def test_a_checkpoint_info_that_is_not_a_table_is_refused(info):
    with pytest.raises(ValueError, match="^checkpoint: its info is .* not a table$"):
        trained_behind_shield({"info": info})
    assert trained_behind_shield({}) is False  # none at all: trained without it
