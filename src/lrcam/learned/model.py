"""LR-CAM's networks (paper Sec. IV, Fig. "Architecture of LSTM-VAE"), in Flax.

- :class:`Encoder` q_phi(z | o_t): an LSTM over a frame's neighbour slots (the most critical
  last), giving the mean and log-variance of z; padded slots are skipped (the carry passes
  through unchanged), so padding cannot change the encoding.
- :class:`Decoder` p_phi(o_t | z): an LSTM fed z at every slot, reconstructing the frame.
- :class:`Actor` pi_theta(a | Z) and :class:`Critic` Q_psi(Z): MLPs on the augmented latent
  Z_t = (z_t, z_t-1, z_t-2, z_t-3, a_t-1, a_t-2, a_t-3) (actions one-hot).

Parameters live in one dict ``{"encoder", "decoder", "actor", "critic", "target_critic"}`` so
optimisers, MAML and checkpoints treat them as one pytree.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax import Array

from lrcam.checks import int_in
from lrcam.env import NUM_ACTIONS
from lrcam.learned.observation import NUM_FEATURES

Params = dict[str, Any]
MAX_WIDTH = 4096  # largest LSTM, latent or MLP width a ModelConfig accepts
MAX_LAYERS = 8


@dataclass(frozen=True)
class ModelConfig:
    """Attributes:
    hidden: LSTM width of encoder and decoder.
    latent: size of z (16 in the paper's spirit; it does not give a number).
    mlp: widths of the actor's and critic's hidden layers.
    """

    hidden: int = 64
    latent: int = 16
    mlp: tuple[int, ...] = (128, 128)

    def __post_init__(self) -> None:
        # Bounded, so a checkpoint's declared sizes cannot ask for an absurd network.
        int_in(self.hidden, "hidden", 1, MAX_WIDTH)
        int_in(self.latent, "latent", 1, MAX_WIDTH)
        if not isinstance(self.mlp, tuple) or len(self.mlp) > MAX_LAYERS:
            raise ValueError(f"mlp must be a list of at most {MAX_LAYERS} layer widths, "
                             f"got {self.mlp!r}")
        for w in self.mlp:
            int_in(w, "mlp width", 1, MAX_WIDTH)


def _masked_step(cell: nn.OptimizedLSTMCell, carry: tuple[Array, Array],
                 xs: tuple[Array, Array]) -> tuple[tuple[Array, Array], Array]:
    """One slot: the cell's step where the slot is kept, the carry unchanged where it is not."""
    x, keep = xs
    new_carry, y = cell(carry, x)
    keep = keep[..., None]
    carry = (jnp.where(keep, new_carry[0], carry[0]), jnp.where(keep, new_carry[1], carry[1]))
    return carry, jnp.where(keep, y, 0.0)


# The encoder loops over the slots for acting (its forward pass runs about twice as fast as one
# copy of the cell per slot, and the programs holding it, one per capacity of
# lrcam.learned.gated, compile faster), and is unrolled where it is differentiated (the PPO loss:
# its backward pass is about a quarter faster unrolled). The same values to float rounding, and
# the same parameter names either way (docs/performance.md, "The LSTM over the slots").
_scan_slots = nn.scan(_masked_step, variable_broadcast="params", split_rngs={"params": False})


class _MaskedLSTM(nn.Module):
    hidden: int
    unrolled: bool = False

    @nn.compact
    def __call__(self, inputs: Array, mask: Array) -> tuple[Array, Array]:
        """inputs [..., M, D], mask [..., M] -> (final hidden [..., H], all outputs [..., M, H])."""
        cell = nn.OptimizedLSTMCell(self.hidden)
        batch = inputs.shape[:-2]
        carry = (jnp.zeros((*batch, self.hidden)), jnp.zeros((*batch, self.hidden)))
        xs, keep = jnp.moveaxis(inputs, -2, 0), jnp.moveaxis(mask, -1, 0)  # slots first
        if self.unrolled:
            steps = []
            for m in range(xs.shape[0]):  # M <= 15
                carry, y = _masked_step(cell, carry, (xs[m], keep[m]))
                steps.append(y)
            outs = jnp.stack(steps)
        else:
            carry, outs = _scan_slots(cell, carry, (xs, keep))
        return carry[1], jnp.moveaxis(outs, 0, -2)


class Encoder(nn.Module):
    cfg: ModelConfig
    unrolled: bool = False

    @nn.compact
    def __call__(self, features: Array, mask: Array) -> tuple[Array, Array]:
        h, _ = _MaskedLSTM(self.cfg.hidden, self.unrolled)(features, mask)
        mu = nn.Dense(self.cfg.latent)(h)
        logvar = jnp.clip(nn.Dense(self.cfg.latent)(h), -8.0, 4.0)
        return mu, logvar


class Decoder(nn.Module):
    cfg: ModelConfig
    slots: int

    @nn.compact
    def __call__(self, z: Array) -> Array:
        inputs = jnp.broadcast_to(z[..., None, :], (*z.shape[:-1], self.slots, z.shape[-1]))
        ones = jnp.ones(inputs.shape[:-1], bool)
        _, outs = _MaskedLSTM(self.cfg.hidden, unrolled=True)(inputs, ones)  # only in the loss
        return nn.Dense(NUM_FEATURES)(outs)


class _MLP(nn.Module):
    widths: tuple[int, ...]
    out: int
    out_scale: float = 1.0

    @nn.compact
    def __call__(self, x: Array) -> Array:
        for w in self.widths:
            x = nn.tanh(nn.Dense(w, kernel_init=nn.initializers.orthogonal(jnp.sqrt(2.0)))(x))
        return nn.Dense(self.out, kernel_init=nn.initializers.orthogonal(self.out_scale))(x)


class Actor(nn.Module):
    cfg: ModelConfig

    @nn.compact
    def __call__(self, z_aug: Array) -> Array:
        # Small last layer: a near-uniform initial policy (CleanRL's choice for PPO).
        return _MLP(self.cfg.mlp, NUM_ACTIONS, out_scale=0.01)(z_aug)


class Critic(nn.Module):
    cfg: ModelConfig

    @nn.compact
    def __call__(self, z_aug: Array) -> Array:
        return _MLP(self.cfg.mlp, 1, out_scale=1.0)(z_aug)[..., 0]


@dataclass(frozen=True)
class Networks:
    """The four modules for one model configuration and slot count."""

    cfg: ModelConfig
    slots: int
    history: int
    action_history: int

    @property
    def encoder(self) -> Encoder:
        return Encoder(self.cfg)

    @property
    def decoder(self) -> Decoder:
        return Decoder(self.cfg, self.slots)

    @property
    def actor(self) -> Actor:
        return Actor(self.cfg)

    @property
    def critic(self) -> Critic:
        return Critic(self.cfg)

    @property
    def z_aug_size(self) -> int:
        return self.cfg.latent * self.history + NUM_ACTIONS * self.action_history

    def init(self, key: Array) -> Params:
        """Fresh parameters; the target critic starts as a copy of the critic. The modules are
        initialised in one compiled program (docs/performance.md, "Other timings")."""
        params: Params = dict(self._init(key))
        params["target_critic"] = jax.tree_util.tree_map(jnp.array, params["critic"])
        return params

    @partial(jax.jit, static_argnums=0)
    def _init(self, key: Array) -> Params:
        k1, k2, k3, k4 = jax.random.split(key, 4)
        feats = jnp.zeros((1, self.slots, NUM_FEATURES))
        mask = jnp.ones((1, self.slots), bool)
        z = jnp.zeros((1, self.cfg.latent))
        za = jnp.zeros((1, self.z_aug_size))
        return {
            "encoder": self.encoder.init(k1, feats, mask)["params"],
            "decoder": self.decoder.init(k2, z)["params"],
            "actor": self.actor.init(k3, za)["params"],
            "critic": self.critic.init(k4, za)["params"],
        }

    def encode(self, params: Params, features: Array, mask: Array, unrolled: bool = False
               ) -> tuple[Array, Array]:
        """(mu, logvar) of z; ``unrolled`` for a program that differentiates through it."""
        out: Any = Encoder(self.cfg, unrolled).apply({"params": params["encoder"]}, features,
                                                     mask)
        return out

    def decode(self, params: Params, z: Array) -> Array:
        out: Any = self.decoder.apply({"params": params["decoder"]}, z)
        return out

    def logits(self, params: Params, z_aug: Array) -> Array:
        out: Any = self.actor.apply({"params": params["actor"]}, z_aug)
        return out

    def value(self, params: Params, z_aug: Array, target: bool = False) -> Array:
        p = params["target_critic"] if target else params["critic"]
        out: Any = self.critic.apply({"params": p}, z_aug)
        return out


def augment(z_hist: Array, a_hist: Array, action_history: int) -> Array:
    """Z_t from latents [..., H, Z] (newest first) and past actions [..., A] (newest first)."""
    parts = [z_hist.reshape(*z_hist.shape[:-2], -1)]
    if action_history:
        parts.append(jax.nn.one_hot(a_hist[..., :action_history], NUM_ACTIONS).reshape(
            *a_hist.shape[:-1], -1))
    return jnp.concatenate(parts, axis=-1)


def count_params(params: Params) -> int:
    return sum(int(x.size) for x in jax.tree_util.tree_leaves(params))
