"""``lrcam``: the learned least-restrictive collision-avoidance module (the paper's LR-CAM), and
``lrcam-shield``: LR-CAM with the HJ filter as a last line of defence.

Per robot and step: build the frame (neighbours sorted by V, most critical last), encode it to z,
keep the last ``history`` latents and ``action_history`` actions (the policy's memory), form Z,
and pick 0 (follow the default controller), 1 (turn left) or 2 (turn right) from the actor.
The same :func:`act_step` drives training rollouts (sampling) and deployment (greedy).

Deployed, the network may override the default controller only while some neighbour is close
to the tube: min_j V_ij < ``gate`` (:data:`DEFAULT_GATE`). The paper's reward already charges
an override when every R_ij >= 1; the gate makes "least restrictive" hold by construction and,
measured on the validation seeds (docs/lrcam.md), it removes the learned policy's habit of
circling early in crowds: fewer overrides and fewer jams at N >= 8.
"""

from __future__ import annotations

import functools
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import env
from lrcam import reachability as hj
from lrcam.config import SimConfig
from lrcam.env import TRAVELLING, EnvState
from lrcam.model import Networks, Params, augment
from lrcam.observation import Frame, ObservationConfig, frame
from lrcam.policies import Policy
from lrcam.policies.hj_common import avoid_command, most_critical, pair_states
from lrcam.scenarios.base import EpisodeSpec


class Memory(NamedTuple):
    """What LR-CAM remembers between steps, per robot."""

    z: Array  # latents of the last frames [B, N, H, Z], newest first
    actions: Array  # last actions [B, N, A] (at least 1 slot), newest first


class Agent(NamedTuple):
    """Static description of an LR-CAM policy (hashable: a jit static argument)."""

    nets: Networks
    obs: ObservationConfig


# Chosen on the validation seeds (10007), never on the evaluation seeds: see docs/lrcam.md.
DEFAULT_GATE = 0.3


class AgentParams(NamedTuple):
    net: Params
    table: hj.ValueTable
    eps: Array  # HJ filter margin, used by lrcam-shield
    gate: Array  # overrides only while min_j V_ij < gate (inf: never gated)
    users: Array  # only robots 0..users-1 use LR-CAM (0: all); traced, so no recompilation


def max_team_size(agent: Agent) -> int:
    """The largest team the policy claims: one whose every neighbour has a slot of its own, as
    in training (``slots`` = the largest training team - 1). Larger teams run with the nearest
    neighbours only (``top_k``); tests hold every size from 2 to this one to the same bar."""
    return agent.nets.slots + 1


def empty_latent(agent: Agent, params: Params, shape: tuple[int, ...]) -> Array:
    """z of an empty frame (no neighbour yet): what the history holds before the first step."""
    slots = agent.nets.slots
    mu, _ = agent.nets.encode(
        params,
        jnp.zeros((1, slots, 5)),
        jnp.zeros((1, slots), bool),
    )
    return jnp.broadcast_to(mu[0], (*shape, mu.shape[-1]))


def init_memory(agent: Agent, params: Params, b: int, n: int) -> Memory:
    h = agent.obs.history
    z0 = empty_latent(agent, params, (b, n, h))
    return Memory(z=z0, actions=jnp.zeros((b, n, max(agent.obs.action_history, 1)), jnp.int32))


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
        noise = jax.random.normal(k_z, mu.shape, mu.dtype)
    z = mu + jnp.exp(0.5 * logvar) * noise
    z_hist = jnp.concatenate([z[..., None, :], memory.z[..., :-1, :]], axis=-2)
    z_aug = augment(z_hist, memory.actions, agent.obs.action_history)
    logits = nets.logits(params, z_aug)
    if greedy:
        action = jnp.argmax(logits, axis=-1)
    else:
        action = jax.random.categorical(k_a, logits)
    action = action.astype(jnp.int32)
    actions = jnp.concatenate([action[..., None], memory.actions[..., :-1]], axis=-1)
    extras = {"noise": noise, "logits": logits, "z_aug": z_aug, "prev_actions": memory.actions}
    return action, Memory(z=z_hist, actions=actions), extras


def _init(agent: Agent, params: AgentParams, sim: SimConfig, spec: EpisodeSpec) -> Memory:
    return init_memory(agent, params.net, spec.num_envs, spec.num_agents)


def _act(
    agent: Agent,
    shield: bool,
    params: AgentParams,
    sim: SimConfig,
    spec: EpisodeSpec,
    state: EnvState,
    default: Array,
    key: Array,
    memory: Memory,
) -> tuple[Array, Array, Memory]:
    slots = agent.obs.slots(spec.num_agents)
    fr = frame(agent.obs, sim, spec, state, params.table, slots)
    action, memory, _ = act_step(agent, params.net, fr, memory, key, greedy=True)
    action = jnp.where(fr.min_value < params.gate, action, env.FOLLOW)
    # The history holds what the robot did, so a gated step reads as "followed".
    memory = memory._replace(actions=memory.actions.at[..., 0].set(action))
    # Only the first `users` robots use LR-CAM (all when 0); the others follow their default.
    uses = (params.users == 0) | (jnp.arange(spec.num_agents) < params.users)
    action = jnp.where(uses, action, env.FOLLOW)
    travelling = state.status == TRAVELLING
    action = jnp.where(travelling, action, env.FOLLOW)
    command, overriding = env.commands_from_actions(sim, default, action)
    if shield:
        x, v = pair_states(sim, spec, state, params.table)
        _, v_min, x_j = most_critical(x, v)
        guard = (v_min <= params.eps) & travelling & uses
        command = jnp.where(guard[..., None], avoid_command(sim, params.table, x_j), command)
        overriding = overriding | guard
    return command, overriding, memory


def make_policy(
    agent: Agent,
    net_params: Params,
    sim: SimConfig,
    shield: bool = False,
    lrcam_agents: int = 0,
    name: str | None = None,
    gate: float = DEFAULT_GATE,
) -> Policy:
    """A Policy from trained parameters. ``lrcam_agents`` > 0: only robots 0..K-1 use LR-CAM;
    ``gate``: overrides only while min_j V_ij < gate (``math.inf`` = the bare network)."""
    if not gate > 0:  # also catches NaN
        raise ValueError(f"gate must be a positive safety value (or inf), got {gate!r}")
    table = hj.load_table(sim.profile, sim.danger_radius)
    eps = hj.filter_eps(table, sim.profile, sim.dt)
    params = AgentParams(net=net_params, table=table, eps=jnp.float32(eps),
                         gate=jnp.float32(gate), users=jnp.int32(lrcam_agents))
    return Policy(
        name or ("lrcam-shield" if shield else "lrcam"),
        _act_fn(agent, shield),
        params,
        init=_init_fn(agent),
    )


@functools.lru_cache(maxsize=64)
def _act_fn(agent: Agent, shield: bool) -> Any:
    """One function object per configuration, so jit reuses its compilation across parameters."""
    return partial(_act, agent, shield)


@functools.lru_cache(maxsize=64)
def _init_fn(agent: Agent) -> Any:
    return partial(_init, agent)


def shipped_checkpoint() -> Path:
    return Path(__file__).resolve().parent.parent / "data" / "lrcam_burger.msgpack"


def make(
    sim: SimConfig,
    checkpoint: str | None = None,
    shield: bool = False,
    lrcam_agents: int = 0,
    top_k: int | None = None,
    gate: float = DEFAULT_GATE,
    **_: Any,
) -> Policy:
    """Options: ``checkpoint`` (default: the policy shipped in the package), ``lrcam_agents``,
    ``top_k`` (override the checkpoint's neighbour count, e.g. 6 for the paper's Table I),
    ``gate`` (see :data:`DEFAULT_GATE`; ``math.inf`` turns it off)."""
    from lrcam.training.checkpoint import load_policy_checkpoint

    path = Path(checkpoint) if checkpoint else shipped_checkpoint()
    agent, net_params, meta = load_policy_checkpoint(path)
    if top_k is not None:
        agent = Agent(agent.nets, agent.obs.__class__(**{**agent.obs.__dict__, "top_k": top_k}))
    profile = meta.get("profile")
    if profile and (
        not np.isclose(profile["v_max"], sim.profile.v_max)
        or not np.isclose(profile["w_max"], sim.profile.w_max)
    ):
        raise ValueError(
            f"checkpoint {str(path)!r} was trained for v_max={profile['v_max']}, "
            f"w_max={profile['w_max']}, not {sim.profile.v_max}, {sim.profile.w_max}"
        )
    if lrcam_agents < 0:
        raise ValueError(f"lrcam_agents must be >= 0, got {lrcam_agents}")
    return make_policy(agent, net_params, sim, shield, lrcam_agents, gate=gate)


def make_shield(sim: SimConfig, **options: Any) -> Policy:
    return make(sim, shield=True, **options)
