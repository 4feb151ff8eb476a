"""Training on the scene families beyond the circle: random squares (density drawn per task
and iteration, mixed default controllers), mixed teams (robots that do not run the layer and
take no part in the loss), validation on those families, fine-tuning from a policy with another
neighbour count; a run on them resumes to the same parameters as a straight one."""

import dataclasses
import json

import jax
import numpy as np
import pytest

from lrcam import env
from lrcam.config import SimConfig
from lrcam.learned import checkpoint as policy_ckpt
from lrcam.learned.observation import ObservationConfig
from lrcam.policies.lrcam import shipped_checkpoint
from lrcam.training.config import TrainConfig
from lrcam.training.loop import sample_tasks, tasks_of
from lrcam.training.train import init_params_from, train, validate, validation_cells

# Multi-task PPO: the scenes, the mixed teams and the resume are the same code for every meta
# mode, and first-order MAML's update compiles about 2.4 times slower (it trains end to end in
# tests/test_training.py and tests/test_training_shield.py).
SCENES = TrainConfig(
    agents=(6,), scenarios=("random", "difficult"), controllers=("goal", "path", "wanderer"),
    max_unfiltered=2, max_frozen=1, envs_per_task=4, minibatches=2, steps=16, epochs=1,
    iterations=2, eval_every=100, eval_trials=4, checkpoint_every=1, heatup_iterations=0,
    observation=ObservationConfig(top_k=3), meta="multitask",
)


def test_random_tasks_draw_densities_controllers_and_mixed_teams_in_range():
    cfg = dataclasses.replace(SCENES, envs_per_task=8, density_range=(0.05, 0.4))
    tasks = tasks_of(cfg)
    sides, unfiltered, controllers = [], set(), set()
    for i in range(40):
        (spec,) = sample_tasks(cfg, SimConfig(), tasks, np.random.default_rng(i),
                               jax.random.key(i))
        xy = np.concatenate([np.asarray(spec.start[:8, :, :2]), np.asarray(spec.goal[:8])],
                            axis=1)  # the random task's episodes come first in the group
        sides.append(float(np.ptp(xy, axis=1).max()))
        moving = ~np.asarray(spec.frozen)
        filt = np.asarray(spec.filtered)
        counts = (moving & ~filt).sum(axis=1)  # moving robots that do not run the layer
        assert len(set(counts[:8])) == 1  # one draw per task and iteration
        assert ((filt & moving).sum(axis=1) >= 1).all()
        unfiltered.add(int(counts[0]))
        controllers |= set(np.asarray(spec.controller[:8]).ravel().tolist())
    # L = sqrt(6 / density): from 3.9 m (0.4 robots/m^2) to 11 m (0.05).
    assert max(sides) <= np.sqrt(6 / 0.05)
    assert max(sides) > 7.0 and min(sides) < 5.0
    assert unfiltered == {0, 1, 2}
    assert len(controllers) == 3
    with pytest.raises(ValueError, match="density_range"):
        TrainConfig(density_range=(0.3, 0.1))
    with pytest.raises(ValueError, match="controllers must be a list of goal/path/wanderer"):
        TrainConfig(controllers=("goal", "teleport"))


def test_validation_covers_the_trained_families():
    names = [c[0] for c in validation_cells((6,), SCENES)]
    assert names == ["6", "random_sparse", "random_dense", "mixed"]
    assert [c[0] for c in validation_cells((2, 3))] == ["2", "3", "crossing"]
    moderate = dataclasses.replace(SCENES, agents=(3, 5), scenarios=("difficult", "moderate"))
    cells = validation_cells((3, 5), moderate)
    assert [c[0] for c in cells] == ["3", "5", "moderate", "mixed"]
    assert cells[2][2].num_agents == 5  # the largest trained team


def test_a_run_on_random_scenes_and_mixed_teams_resumes_to_the_same_parameters(tmp_path):
    # Behind the shield, with the override cost, as the shipped default was trained; the runs
    # do not validate (eval_every = 0: no val_ fields, no best.msgpack), the end validates once.
    cfg = dataclasses.replace(SCENES, shield=True, override_cost=-0.5, eval_every=0)
    init = init_params_from(shipped_checkpoint(), cfg)  # other top_k than the shipped one
    straight = train(cfg, tmp_path / "a", progress=False, init_params=init)
    train(dataclasses.replace(cfg, iterations=1), tmp_path / "b", progress=False,
          init_params=init)
    resumed = train(cfg, tmp_path / "b", progress=False, resume=True)
    assert resumed["agent_steps"] == straight["agent_steps"] > 0
    _, pa, _ = policy_ckpt.load_policy_checkpoint(tmp_path / "a" / "policy.msgpack")
    agent, pb, _ = policy_ckpt.load_policy_checkpoint(tmp_path / "b" / "policy.msgpack")
    for x, y in zip(jax.tree_util.tree_leaves(pa), jax.tree_util.tree_leaves(pb), strict=True):
        assert np.allclose(np.asarray(x), np.asarray(y), atol=1e-6)
    lines = [json.loads(x) for x in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    assert [m["iteration"] for m in lines] == [1, 2]
    assert all(0 <= m["train_shield_share"] <= 1 for m in lines)
    assert not any(k.startswith("val_") for m in lines for k in m)
    assert not (tmp_path / "b" / "best.msgpack").exists()
    # Validation on every family the run trains (the circle, both random presets, mixed teams).
    val = validate(agent, pb, SimConfig(), cfg, (6,))
    rates = {k: v for k, v in val.items() if k.startswith("val_success_")}
    assert sorted(rates) == sorted(f"val_success_{c[0]}" for c in validation_cells((6,), cfg))
    assert all(0.0 <= v <= 1.0 for v in rates.values()) and np.isfinite(val["val_score"])
    # A network trained behind the shield says so, and is deployed behind it.
    assert policy_ckpt.load_policy_checkpoint(tmp_path / "b" / "policy.msgpack")[2]["info"][
        "shield"] is True
    with pytest.raises(ValueError, match="model/observation settings differ"):
        init_params_from(shipped_checkpoint(), dataclasses.replace(
            SCENES, observation=ObservationConfig(history=2)))


def test_robots_outside_the_filtered_set_follow_their_default_and_are_not_trained():
    from lrcam import reachability as hj
    from lrcam.learned.agent import Agent
    from lrcam.rewards import RewardConfig
    from lrcam.training.rollout import collect, start

    sim = SimConfig()
    cfg = dataclasses.replace(SCENES, max_unfiltered=3, envs_per_task=8)
    agent, params, _ = policy_ckpt.load_policy_checkpoint(shipped_checkpoint())
    agent = Agent(agent.nets, cfg.observation)
    table = hj.load_table(sim.profile, sim.danger_radius)
    tasks = tasks_of(cfg)
    (spec,) = sample_tasks(cfg, sim, tasks, np.random.default_rng(3), jax.random.key(3))
    carry = start(agent, params, table, sim, spec, jax.random.key(1))
    batch, _ = collect(agent, params, table, sim, RewardConfig(), carry, spec,
                       jax.random.key(2), 32)
    outside = ~np.asarray(spec.filtered)  # fixed for the first episodes of the chunk
    assert outside.any()
    alive, actions = np.asarray(batch.alive), np.asarray(batch.actions)
    assert not alive[:, outside].any()
    assert (actions[:, outside] == env.FOLLOW).all()
    assert np.asarray(batch.rewards)[:, outside].sum() == 0
    assert alive.any()


def test_large_teams_train_on_the_random_scene_only():
    cfg = TrainConfig(agents=(3,), scenarios=("difficult", "random"), random_agents=(3, 12))
    assert [(t.scenario, t.agents) for t in tasks_of(cfg)] == [
        ("difficult", 3), ("random", 3), ("random", 12)]
    assert cfg.max_agents == 12
    with pytest.raises(ValueError, match='add "random" to scenarios'):
        TrainConfig(random_agents=(12,))


def test_tasks_with_walls_train_beside_open_floor_and_the_shield_keeps_robots_off_them():
    """A doorway task and a circle task of one team size share a batch (the circle's episodes
    padded with far-away features), and behind the training shield no robot of either reaches
    a wall, where the bare network drives several into them."""
    from lrcam import obstacles
    from lrcam import reachability as hj
    from lrcam.learned.agent import Agent
    from lrcam.rewards import RewardConfig
    from lrcam.training.rollout import TrainingShield, collect, start

    sim = SimConfig()
    cfg = dataclasses.replace(SCENES, agents=(4,), scenarios=("difficult", "doorway"),
                              max_unfiltered=0, max_frozen=0, envs_per_task=8)
    tasks = tasks_of(cfg)
    (spec,) = sample_tasks(cfg, sim, tasks, np.random.default_rng(0), jax.random.key(0))
    clear = np.asarray(obstacles.clearance(spec.obstacles, spec.start[..., :2]))
    assert (clear[:8] > 1e4).all() and (clear[8:] < 5).all()  # circle first, then doorway
    agent, params, _ = policy_ckpt.load_policy_checkpoint(shipped_checkpoint())
    agent = Agent(agent.nets, cfg.observation)
    table, eps = hj.load_table(sim.profile, sim.danger_radius), 0.087
    hits = []
    for shield in (None, TrainingShield(eps, -1.0)):
        carry = start(agent, params, table, sim, spec, jax.random.key(1))
        batch, carry = collect(agent, params, table, sim, RewardConfig(), carry, spec,
                               jax.random.key(2), 100, shield=shield)
        assert (np.asarray(carry.state.step) == 100).all()  # no episode restarted
        hits.append(int(np.asarray(carry.state.stats.hit_obstacle).sum()))
        assert np.isfinite(np.asarray(batch.rewards)).all()
    assert hits[0] >= 3 and hits[1] == 0
