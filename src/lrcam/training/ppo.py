"""The update (CleanRL-style, one readable pass): GAE, the PPO loss with the paper's KL penalty,
the critic loss against the target critic's bootstrap, the LSTM-VAE's ELBO, and the meta-update
(first- or second-order MAML across tasks, or plain multi-task PPO).

Frames are re-encoded with gradients once per minibatch; each step's 4-frame window is then
gathered from those shared encodings by index (exact: the same latents the window would get if
encoded on its own, at a quarter of the encoder passes).

The data come in groups, one per team size (see ``rollout``): each group's tasks are computed at
that group's own shapes (N robots, M = N - 1 slots) instead of all padded to the largest team,
and the loss is the mean over every task of every group, as if they were one batch.
"""

from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax import Array

from lrcam.learned.agent import Agent, empty_latent
from lrcam.learned.model import Params, augment
from lrcam.training.config import TrainConfig
from lrcam.training.rollout import Batch


def gae(rewards: Array, values: Array, alive: Array, terminal: Array, gamma: float, lam: float
        ) -> tuple[Array, Array]:
    """Generalised advantage estimation over [T, ...] with per-robot episode ends.

    ``values`` has T + 1 entries (the last bootstraps robots still travelling at the end).
    A robot's data stops once it is no longer alive; ``terminal`` marks the step that ended it
    (goal, collision, time limit: no bootstrap past it).
    """
    not_term = 1.0 - terminal.astype(values.dtype)

    def back(carry: Array, t: Array) -> tuple[Array, Array]:
        delta = rewards[t] + gamma * values[t + 1] * not_term[t] - values[t]
        adv = delta + gamma * lam * not_term[t] * carry
        adv = jnp.where(alive[t], adv, 0.0)
        return adv, adv

    t = rewards.shape[0]
    _, adv = jax.lax.scan(back, jnp.zeros_like(values[0]), jnp.arange(t - 1, -1, -1))
    adv = adv[::-1]
    return adv, adv + values[:-1]


class MiniBatch(NamedTuple):
    batch: Batch
    adv: Array
    ret: Array


def _masked_mean(x: Array, mask: Array) -> Array:
    m = mask.astype(x.dtype)
    return jnp.sum(x * m) / jnp.maximum(jnp.sum(m), 1.0)


def actor_terms(logp_all: Array, old_logp_all: Array, actions: Array, adv: Array, mask: Array,
                clip: float, kl_beta: float, entropy_coef: float) -> tuple[Array, dict[str, Array]]:
    """Per-sample actor loss (paper eq.): -min(r A, clip(r, 1-eps, 1+eps) A)
    + beta KL(pi_old || pi) - c H(pi), with A normalised over the masked samples."""
    logp = jnp.take_along_axis(logp_all, actions[..., None], axis=-1)[..., 0]
    old_logp = jnp.take_along_axis(old_logp_all, actions[..., None], axis=-1)[..., 0]
    ratio = jnp.exp(logp - old_logp)
    mean = _masked_mean(adv, mask)
    std = jnp.sqrt(_masked_mean((adv - mean) ** 2, mask) + 1e-8)
    a = (adv - mean) / std
    surrogate = jnp.minimum(ratio * a, jnp.clip(ratio, 1 - clip, 1 + clip) * a)
    kl = jnp.sum(jnp.exp(old_logp_all) * (old_logp_all - logp_all), axis=-1)
    entropy = -jnp.sum(jnp.exp(logp_all) * logp_all, axis=-1)
    per = -surrogate + kl_beta * kl - entropy_coef * entropy
    return per, {"kl": kl, "entropy": entropy,
                 "clipped": (jnp.abs(ratio - 1) > clip).astype(jnp.float32)}


def loss_fn(params: Params, agent: Agent, cfg: TrainConfig, mb: MiniBatch, rl_on: Array
            ) -> tuple[Array, dict[str, Array]]:
    """The total loss on one task's minibatch [T, e, N]; ``rl_on`` = 0 during heat-up."""
    nets, obs = agent.nets, agent.obs
    b = mb.batch
    h = obs.history
    t_len = b.actions.shape[0]
    alive = b.alive

    # LSTM-VAE: every frame encoded once.
    mu, logvar = nets.encode(params, b.features, b.masks, unrolled=True)  # [T + H - 1, e, N, Z]
    z_all = mu + jnp.exp(0.5 * logvar) * b.noise
    # The ELBO on every `elbo_stride`-th step's frame: an unbiased estimate of the same
    # objective at a fraction of the decoder's cost.
    st = cfg.elbo_stride
    z_e, mu_e, lv_e = z_all[h - 1::st], mu[h - 1::st], logvar[h - 1::st]
    alive_e = alive[::st]
    # The decoder always writes the model's full slot count; real slots fill a frame from the
    # back (most critical last), so a frame with fewer slots is its last ones.
    recon = nets.decode(params, z_e)[..., -b.features.shape[-2]:, :]
    err = jnp.sum((recon - b.features[h - 1::st]) ** 2, axis=-1)  # [T / st, e, N, M]
    slot_mask = b.masks[h - 1::st] & alive_e[..., None]
    recon_loss = jnp.sum(err * slot_mask) / jnp.maximum(jnp.sum(alive_e), 1.0)
    kl = 0.5 * jnp.sum(mu_e**2 + jnp.exp(lv_e) - 1.0 - lv_e, -1)
    vae_kl = _masked_mean(kl, alive_e)
    elbo_loss = recon_loss + cfg.vae_kl_weight * vae_kl

    # Z_t from the shared encodings: window (t, t-1, ..., t-H+1) gathered by index; slots
    # before the episode began hold the empty frame's latent, as the acting memory did.
    z_empty = empty_latent(nets, params)
    window = []
    for k in range(h):
        zk = z_all[h - 1 - k: h - 1 - k + t_len]
        inside = (b.age >= k)[:, :, None, None]
        window.append(jnp.where(inside, zk, z_empty))
    z_hist = jnp.stack(window, axis=-2)
    if not cfg.rl_through_encoder:
        z_hist = jax.lax.stop_gradient(z_hist)
    z_aug = augment(z_hist, b.prev_actions, obs.action_history)

    logits = nets.logits(params, z_aug)
    logp_all = jax.nn.log_softmax(logits)
    # Steps the shield drove train the actor only if cfg.shield_actor (TrainConfig).
    acting = alive if cfg.shield_actor else alive & ~b.shielded
    actor_per, terms = actor_terms(logp_all, jax.nn.log_softmax(b.logits), b.actions, mb.adv,
                                   acting, cfg.clip, cfg.kl_beta, cfg.entropy)
    actor_loss = _masked_mean(actor_per, acting)

    value = nets.value(params, z_aug)
    critic_loss = _masked_mean((value - mb.ret) ** 2, alive)

    total = rl_on * (actor_loss + 0.5 * critic_loss) + cfg.elbo_weight * elbo_loss
    stats = {
        "loss": total,
        "actor_loss": actor_loss,
        "critic_loss": critic_loss,
        "recon_loss": recon_loss,
        "vae_kl": vae_kl,
        "policy_kl": _masked_mean(terms["kl"], alive),
        "entropy": _masked_mean(terms["entropy"], alive),
        "clip_frac": _masked_mean(terms["clipped"], alive),
    }
    return total, stats


def make_optimizer(cfg: TrainConfig) -> optax.GradientTransformation:
    """Adam with the paper's three learning rates (VAE, critic, actor); the target critic is not
    trained by gradients (Polyak averaging instead)."""
    labels = {"encoder": "vae", "decoder": "vae", "critic": "critic", "actor": "actor",
              "target_critic": "frozen"}
    steps = cfg.lr_decay_iterations * cfg.epochs * cfg.minibatches

    def lr(base: float) -> optax.Schedule:
        # Linear decay to lr_final_fraction of the base rate over the run (CleanRL's PPO anneals
        # to 0): late updates stop undoing what was learned.
        return optax.linear_schedule(base, base * cfg.lr_final_fraction, max(steps, 1))

    return optax.chain(
        optax.clip_by_global_norm(cfg.max_grad_norm),
        optax.multi_transform(
            {
                "vae": optax.adam(lr(cfg.lr_vae)),
                "critic": optax.adam(lr(cfg.lr_critic)),
                "actor": optax.adam(lr(cfg.lr_actor)),
                "frozen": optax.set_to_zero(),
            },
            lambda params: {k: labels[k] for k in params},
        ),
    )


def _sgd(params: Params, grads: Params, lr: float) -> Params:
    return {
        k: (v if k == "target_critic"
            else jax.tree_util.tree_map(lambda p, g: p - lr * g, v, grads[k]))
        for k, v in params.items()
    }


def maml_loss(loss: Any, params: Params, support: Any, query: Any, inner_lr: float,
              first_order: bool, inner_clip: float = 1.0) -> tuple[Array, Any]:
    """L_query(params - inner_lr * grad L_support(params)) for any ``loss(params, batch) ->
    (value, aux)``. ``first_order`` treats the inner gradient as a constant (FOMAML); otherwise
    the outer gradient differentiates through it (second order). The inner gradient is clipped
    to norm ``inner_clip`` (0 = no clipping); the target critic is never adapted."""
    g, _ = jax.grad(loss, has_aux=True)(params, support)
    if first_order:
        g = jax.lax.stop_gradient(g)
    if inner_clip:
        g = _clip(g, inner_clip)
    return loss(_sgd(params, g, inner_lr), query)


def meta_loss(params: Params, agent: Agent, cfg: TrainConfig, support: MiniBatch,
              query: MiniBatch, rl_on: Array) -> tuple[Array, dict[str, Array]]:
    """One task's MAML loss: adapt on the support half, score on the query half."""
    def task_loss(p: Params, mb: MiniBatch) -> tuple[Array, dict[str, Array]]:
        return loss_fn(p, agent, cfg, mb, rl_on)

    return maml_loss(task_loss, params, support, query, cfg.inner_lr,
                     first_order=cfg.meta == "fomaml")


def _clip(tree: Any, max_norm: float) -> Any:
    norm = optax.tree.norm(tree)
    scale = jnp.minimum(1.0, max_norm / jnp.maximum(norm, 1e-12))
    return jax.tree_util.tree_map(lambda x: x * scale, tree)


def _select(batch_tree: Any, idx: Array) -> Any:
    """From task-major leaves [K, T, E, ...] take envs idx [K, e] -> [K, T, e, ...]."""
    def take(x: Array) -> Array:
        return jax.vmap(lambda xk, ik: jnp.take(xk, ik, axis=1))(x, idx)

    return jax.tree_util.tree_map(take, batch_tree)


def split_tasks(tree: Any, num_tasks: int) -> Any:
    """[T, B, ...] with B = K * E (tasks contiguous) -> [K, T, E, ...]."""
    def f(x: Array) -> Array:
        t, b = x.shape[:2]
        return jnp.moveaxis(x.reshape(t, num_tasks, b // num_tasks, *x.shape[2:]), 1, 0)

    return jax.tree_util.tree_map(f, tree)


class TrainState(NamedTuple):
    params: Params
    opt_state: Any
    key: Array


def task_losses(params: Params, agent: Agent, cfg: TrainConfig, mb: MiniBatch, rl_on: Array
                ) -> tuple[Array, dict[str, Array]]:
    """Each task's loss (MAML's, or plain with ``multitask``) and statistics, [K], from
    task-major minibatches [K, T, e, ...] of one team size."""
    if cfg.meta == "multitask":
        out: tuple[Array, dict[str, Array]] = jax.vmap(
            lambda m: loss_fn(params, agent, cfg, m, rl_on))(mb)
        return out
    half = mb.adv.shape[2] // 2
    sup = jax.tree_util.tree_map(lambda x: x[:, :, :half], mb)
    qry = jax.tree_util.tree_map(lambda x: x[:, :, half:], mb)
    out = jax.vmap(lambda s, q: meta_loss(params, agent, cfg, s, q, rl_on))(sup, qry)
    return out


def mean_task_loss(params: Params, agent: Agent, cfg: TrainConfig, groups: tuple[MiniBatch, ...],
                   rl_on: Array) -> tuple[Array, dict[str, Array]]:
    """The loss to minimise: the mean over every task of every team-size group, each group
    computed at its own shapes; and the mean of each statistic over the tasks."""
    losses, stats = zip(*(task_losses(params, agent, cfg, mb, rl_on) for mb in groups),
                        strict=True)
    mean_stats = jax.tree_util.tree_map(lambda *xs: jnp.mean(jnp.concatenate(xs)), *stats)
    return jnp.mean(jnp.concatenate(losses)), mean_stats


@partial(jax.jit, static_argnames=("agent", "cfg", "num_tasks"))
def update(agent: Agent, cfg: TrainConfig, num_tasks: tuple[int, ...], ts: TrainState,
           batches: tuple[Batch, ...], rl_on: Array) -> tuple[TrainState, dict[str, Array]]:
    """Epochs x minibatches of meta-updates on one iteration's data: ``batches`` holds one
    chunk per team-size group, with ``num_tasks`` tasks (contiguous) each."""
    data = []
    for batch, k in zip(batches, num_tasks, strict=True):
        adv, ret = gae(batch.rewards, batch.values, batch.alive, batch.terminal, cfg.gamma,
                       cfg.gae_lambda)
        data.append(split_tasks(MiniBatch(batch, adv, ret), k))
    total_tasks = sum(num_tasks)
    e = batches[0].actions.shape[1] // num_tasks[0]  # envs per task
    per_mb = e // cfg.minibatches
    tx = make_optimizer(cfg)
    key, k_perm = jax.random.split(ts.key)
    # Each task's envs are shuffled on their own every epoch (tasks numbered group by group).
    perms = jax.vmap(lambda k: jax.vmap(lambda kk: jax.random.permutation(kk, e))(
        jax.random.split(k, total_tasks)))(jax.random.split(k_perm, cfg.epochs))  # [ep, K, E]
    idx = perms.reshape(cfg.epochs, total_tasks, cfg.minibatches, per_mb)
    idx = jnp.moveaxis(idx, 2, 1).reshape(cfg.epochs * cfg.minibatches, total_tasks, per_mb)
    starts = [sum(num_tasks[:g]) for g in range(len(num_tasks))]

    def grad_step(carry: tuple[Params, Any], ids: Array) -> tuple[tuple[Params, Any], dict]:
        params, opt_state = carry
        mbs = tuple(_select(d, ids[s:s + k])  # [K_g, T, e, ...]
                    for d, s, k in zip(data, starts, num_tasks, strict=True))
        grads, stats = jax.grad(mean_task_loss, has_aux=True)(params, agent, cfg, mbs, rl_on)
        updates, opt_state = tx.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        tau = cfg.target_tau
        params = {**params, "target_critic": jax.tree_util.tree_map(
            lambda t, c: (1 - tau) * t + tau * c, params["target_critic"], params["critic"])}
        stats["grad_norm"] = optax.tree.norm(grads)
        return (params, opt_state), stats

    (params, opt_state), stats = jax.lax.scan(grad_step, (ts.params, ts.opt_state), idx)
    return TrainState(params, opt_state, key), jax.tree_util.tree_map(jnp.mean, stats)
