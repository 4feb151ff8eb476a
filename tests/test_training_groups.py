"""Team-size groups (one batch per team size) against the layout padded to the largest team:
the same loss, statistics and gradient, for first-order MAML and for multitask training."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lrcam.config import SimConfig
from lrcam.rewards import RewardConfig
from lrcam.shield.frame import load_hj
from lrcam.training import checkpoint as ckpt
from lrcam.training.loop import sample_tasks, tasks_of, team_groups
from lrcam.training.ppo import MiniBatch, gae, mean_task_loss, split_tasks
from lrcam.training.rollout import collect_groups, start_groups
from test_training import TINY, leaves


def _pad_batch(b, num_agents, slots):
    """A team-size group's chunk padded to ``num_agents`` robots and ``slots`` neighbour slots:
    the layout every task had when all were padded to the largest team (absent robots never
    alive; empty slots at the front of a frame, where the encoder skips them)."""
    def pad(x, axis, amount, front=False):
        width = [(0, 0)] * x.ndim
        width[axis] = (amount, 0) if front else (0, amount)
        return np.pad(np.asarray(x), width)

    extra = num_agents - b.actions.shape[2]
    fields = {name: (pad(x, 2, extra) if name != "age" else np.asarray(x))
              for name, x in b._asdict().items()}
    m = slots - b.features.shape[3]
    fields["features"] = pad(fields["features"], 3, m, front=True)
    fields["masks"] = pad(fields["masks"], 3, m, front=True)
    return type(b)(**{k: jnp.asarray(v) for k, v in fields.items()})


# The grouping is the same code for every meta mode; first-order MAML's own step (inner update,
# outer gradient) is tests/test_lrcam.py::test_maml_inner_step_changes_parameters_and_the_outer_
# gradient_matches_finite_differences, so its ~3x costlier compilation here runs with -m slow.
@pytest.mark.parametrize("meta", [pytest.param("fomaml", marks=pytest.mark.slow), "multitask"])
def test_team_size_groups_give_the_loss_and_gradient_of_the_padded_layout(meta):
    cfg = dataclasses.replace(TINY, agents=(2, 3), scenarios=("difficult", "moderate"),
                              steps=12, meta=meta)
    sim = SimConfig()
    table, _ = load_hj(sim)
    agent = ckpt.make_agent(cfg)
    params = agent.nets.init(jax.random.key(3))
    tasks = tasks_of(cfg)
    num_tasks = tuple(len(g) for g in team_groups(tasks))
    specs = sample_tasks(cfg, sim, tasks, np.random.default_rng(0), jax.random.key(0))
    carry = start_groups(agent, params, table, sim, specs, jax.random.key(1))
    batches, _ = collect_groups(agent, params, table, sim, RewardConfig(), carry, specs,
                                jax.random.key(2), cfg.steps)
    assert [b.features.shape[2:4] for b in batches] == [(2, 2), (3, 2)]  # >= MIN_SLOTS

    def minibatches(bs, ks):
        out = []
        for b, k in zip(bs, ks, strict=True):
            adv, ret = gae(b.rewards, b.values, b.alive, b.terminal, cfg.gamma, cfg.gae_lambda)
            out.append(split_tasks(MiniBatch(b, adv, ret), k))
        return tuple(out)

    padded = [_pad_batch(b, cfg.max_agents, agent.nets.slots) for b in batches]
    one = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs, axis=1), *padded)
    rl_on = jnp.float32(1.0)
    loss = jax.jit(jax.value_and_grad(mean_task_loss, has_aux=True), static_argnums=(1, 2))
    (l_g, s_g), g_g = loss(params, agent, cfg, minibatches(batches, num_tasks), rl_on)
    (l_p, s_p), g_p = loss(params, agent, cfg, minibatches((one,), (sum(num_tasks),)), rl_on)
    assert np.isclose(float(l_g), float(l_p), rtol=1e-5, atol=1e-6)
    for k in s_g:
        assert np.isclose(float(s_g[k]), float(s_p[k]), rtol=1e-4, atol=1e-6), k
    for x, y in zip(leaves(g_g), leaves(g_p), strict=True):
        assert np.allclose(x, y, rtol=1e-4, atol=1e-6)
