"""LR-CAM's acting core, shared by deployment (``policies.lrcam``) and training rollouts.

Per robot and step: encode the frame to z, keep the last ``history`` latents and
``action_history`` actions (the :class:`Memory`), form Z (paper eq. for Z), and pick 0 (follow
the default controller), 1 (turn left) or 2 (turn right). :func:`act_step` samples while
training and acts greedily when deployed. Reasons: docs/results/lrcam-history.md.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from lrcam import rng
from lrcam.learned.model import Networks, Params, augment
from lrcam.learned.observation import NUM_FEATURES, Frame, ObservationConfig


class Memory(NamedTuple):
    """What LR-CAM remembers between steps, per robot."""

    z: Array  # latents of the last frames [B, N, H, Z], newest first
    actions: Array  # last actions [B, N, A] (at least 1 slot), newest first


class Agent(NamedTuple):
    """Static description of an LR-CAM policy (hashable: a jit static argument)."""

    nets: Networks
    obs: ObservationConfig


def max_team_size(agent: Agent) -> int:
    """The largest team the policy claims: one whose every neighbour has a slot of its own, as
    in training (``slots`` = the largest training team - 1). Larger teams run with the nearest
    neighbours only (``top_k``); tests hold every size from 2 to this one to the same bar."""
    return agent.nets.slots + 1


def empty_latent(nets: Networks, params: Params) -> Array:
    """z [Z] of an empty frame (no neighbour yet): what the history holds before the first step.
    Every slot of an empty frame is skipped, so the slot count does not matter."""
    mu, _ = nets.encode(params, jnp.zeros((1, 1, NUM_FEATURES)), jnp.zeros((1, 1), bool))
    return mu[0]


def init_memory(agent: Agent, params: Params, b: int, n: int) -> Memory:
    z0 = empty_latent(agent.nets, params)
    z = jnp.broadcast_to(z0, (b, n, agent.obs.history, z0.shape[-1]))
    return Memory(z=z, actions=jnp.zeros((b, n, max(agent.obs.action_history, 1)), jnp.int32))


def act_step(
    agent: Agent,
    params: Params,
    fr: Frame,
    memory: Memory,
    key: Array,
    greedy: bool,
) -> tuple[Array, Memory, dict[str, Array]]:
    """One decision for every robot: (actions [B, N], new memory, extras for training)."""
    nets = agent.nets
    mu, logvar = nets.encode(params, fr.features, fr.mask)
    k_z, k_a = jax.random.split(key)
    if greedy:
        noise = jnp.zeros_like(mu)
    else:
        noise = rng.normal(k_z, mu.shape, mu.dtype)
    z = mu + jnp.exp(0.5 * logvar) * noise
    z_hist = jnp.concatenate([z[..., None, :], memory.z[..., :-1, :]], axis=-2)
    z_aug = augment(z_hist, memory.actions, agent.obs.action_history)
    logits = nets.logits(params, z_aug)
    if greedy:
        action = jnp.argmax(logits, axis=-1)
    else:
        action = rng.categorical(k_a, logits)
    action = action.astype(jnp.int32)
    actions = jnp.concatenate([action[..., None], memory.actions[..., :-1]], axis=-1)
    extras = {"noise": noise, "logits": logits, "z_aug": z_aug, "prev_actions": memory.actions}
    return action, Memory(z=z_hist, actions=actions), extras
