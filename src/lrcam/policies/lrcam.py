"""``lrcam``: the learned least-restrictive collision-avoidance module (the paper's LR-CAM) as a
policy, and ``lrcam-shield``: LR-CAM with the HJ filter as a last line of defence.

The acting core lives in :mod:`lrcam.learned.agent`; this adapter adds what deployment needs:
the gate (the network may override only while min_j V_ij < ``gate``,
:data:`~lrcam.learned.agent.DEFAULT_GATE`, over the neighbours that may still move: parked
robots do not open it unless ``gate_parked``, nor, with ``static_obstacles``, frozen robots),
the shield (its rule: :data:`~lrcam.policies.hj_common.SHIELD_RULES`, ``stop`` by
default; with ``static_obstacles``, the default behind the stop rule, robots that will not move
again are its obstacles, not air3d players), and checkpoint loading.
Partial adoption is the scenario's ``filtered`` flags (``--filtered K``): the robots outside it
follow their default, and their history records that.
Reasons and measurements: docs/lrcam.md.
"""

from __future__ import annotations

import functools
import math
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import env
from lrcam import reachability as hj
from lrcam.checks import boolean
from lrcam.config import SimConfig
from lrcam.env import TRAVELLING, PolicyInput
from lrcam.learned.agent import DEFAULT_GATE, Agent
from lrcam.learned.checkpoint import load_policy_checkpoint
from lrcam.learned.gated import GatedMemory, act_gated, init_gated_memory
from lrcam.learned.model import Params
from lrcam.learned.observation import frame_from_pairs
from lrcam.policies import Policy
from lrcam.policies.hj_common import SHIELD_RULES, Commands, pair_states
from lrcam.policies.hj_common import shield as hj_shield
from lrcam.scenarios.base import EpisodeSpec


class AgentParams(NamedTuple):
    net: Params
    table: hj.ValueTable
    eps: Array  # HJ filter margin, used by lrcam-shield
    gate: Array  # overrides only while min_j V_ij < gate (inf: never gated)
    gate_parked: Array  # bool: parked robots (lrcam.env.parked) open the gate too
    gate_frozen: Array  # bool: frozen robots open the gate (not with static_obstacles)
    circle_limit: Array  # the network's turning in one override streak that shuts the gate [rad]


# How long the gate stays shut for a robot whose network circled (``circle_limit``) [s]: the
# default drives it, behind the shield (docs/lrcam.md, "Circling").
CIRCLE_PAUSE_S = 2.0
DEFAULT_CIRCLE_TURNS = 2.0  # circle_limit = 2 full turns (4 pi rad) without a break


class Memory(NamedTuple):
    """Deployed LR-CAM's memory: the network's, and each robot's circling count [B, N]."""

    gated: GatedMemory
    turned: Array  # heading the network has turned the robot by in its current override [rad]
    shut: Array  # int32: control steps the robot's gate stays shut for


def _init(agent: Agent, params: AgentParams, sim: SimConfig, spec: EpisodeSpec) -> Memory:
    shape = (spec.num_envs, spec.num_agents)
    return Memory(init_gated_memory(agent, params.net, spec.num_envs, spec.num_agents,
                                    agent.obs.slots(spec.num_agents)),
                  jnp.zeros(shape, jnp.float32), jnp.zeros(shape, jnp.int32))


def _act(agent: Agent, shield: Commands | None, static: bool, params: AgentParams,
         inp: PolicyInput, memory: Memory, key: Array
         ) -> tuple[Array, Array, Memory]:
    sim, spec, state, default = inp
    slots = agent.obs.slots(spec.num_agents)
    x, v = pair_states(sim, spec, state, params.table)
    fr = frame_from_pairs(agent.obs, x, v, slots)  # what the network sees: every neighbour
    travelling = state.status == TRAVELLING
    # The network acts only behind an open gate, for the robots that run LR-CAM (mixed teams:
    # the others follow their default; the simulator enforces it for every policy,
    # env.team_commands) and only while travelling. Elsewhere the action, and the history,
    # read "followed". A parked neighbour does not open the gate (unless gate_parked): it will
    # not move again, and the shield still guards against it (docs/lrcam.md, "Parked robots").
    uses = spec.filtered
    skip = (env.parked(state.status, spec) & ~params.gate_parked) | (
        (state.status == env.FROZEN) & ~params.gate_frozen)  # wrecks always open it
    gate_v = jnp.min(jnp.where(skip[:, None, :], jnp.inf, v), axis=-1)
    open_ = (gate_v < params.gate) & uses & travelling & (memory.shut == 0)
    action, gated = act_gated(agent, params.net, fr, memory.gated, open_)
    command, overriding = env.commands_from_actions(sim, default, action)
    # Circling: a network that has turned its robot by circle_limit in one override without a
    # break hands it to its default (behind the shield) for CIRCLE_PAUSE_S.
    turned = jnp.where(overriding, memory.turned + jnp.abs(command[..., 1]) * sim.dt, 0.0)
    circling = turned >= params.circle_limit
    pause = round(CIRCLE_PAUSE_S / sim.dt)
    memory = Memory(gated, jnp.where(circling, 0.0, turned),
                    jnp.where(circling, pause, jnp.maximum(memory.shut - 1, 0)))
    if shield is not None:
        command, guard = hj_shield(sim, spec, state, params.table, params.eps, command,
                                   travelling & uses, shield, static=static)
        overriding = overriding | guard
    return command, overriding, memory


def make_policy(
    agent: Agent,
    net_params: Params,
    sim: SimConfig,
    shield: bool = False,
    name: str | None = None,
    gate: float = DEFAULT_GATE,
    shield_rule: str = "stop",
    gate_parked: bool = False,
    static_obstacles: bool = False,
    circle_turns: float = math.inf,
) -> Policy:
    """A Policy from trained parameters. ``gate``: overrides only while min_j V_ij < gate
    (``math.inf`` = the bare network); ``shield_rule``: a name of
    :data:`~lrcam.policies.hj_common.SHIELD_RULES`, used when ``shield``; ``gate_parked``:
    parked robots (:func:`lrcam.env.parked`) open the gate too, as in training;
    ``static_obstacles``: the shield takes robots that will not move again as obstacles
    (:func:`lrcam.policies.hj_common.shield`), and frozen robots do not open the gate;
    ``circle_turns``: a robot whose network has turned it this many full turns in one override
    without a break is driven by its default, behind the shield, for :data:`CIRCLE_PAUSE_S`
    (inf: never)."""
    if not gate > 0:  # also catches NaN
        raise ValueError(f"gate must be a positive safety value (or inf), got {gate!r}")
    boolean(gate_parked, "gate_parked")
    boolean(static_obstacles, "static_obstacles")
    if shield_rule not in SHIELD_RULES:
        raise ValueError(f"shield_rule must be one of {', '.join(SHIELD_RULES)}, "
                         f"got {shield_rule!r}")
    if not (isinstance(circle_turns, (int, float)) and circle_turns > 0):
        raise ValueError(f"circle_turns must be a positive number of turns (or inf), "
                         f"got {circle_turns!r}")
    if math.isfinite(circle_turns) and not shield:
        raise ValueError("circle_turns hands a circling robot to its default behind the "
                         "shield: it needs the shield (shield = true)")
    if static_obstacles and not shield:
        raise ValueError("static_obstacles is the shield's: it needs the shield (shield = true)")
    if static_obstacles and not any(v == 0 for v, _ in SHIELD_RULES[shield_rule]):
        raise ValueError(f"static_obstacles needs the shield rule stop (it stops where no "
                         f"move keeps clear), not {shield_rule!r}")
    table = hj.load_table(sim.profile, sim.danger_radius)
    eps = hj.filter_eps(table, sim.profile, sim.dt)
    params = AgentParams(net=net_params, table=table, eps=jnp.float32(eps),
                         gate=jnp.float32(gate), gate_parked=jnp.bool_(gate_parked),
                         gate_frozen=jnp.bool_(not static_obstacles),
                         circle_limit=jnp.float32(2 * np.pi * circle_turns))
    return Policy(
        name or ("lrcam-shield" if shield else "lrcam"),
        _act_fn(agent, SHIELD_RULES[shield_rule] if shield else None, static_obstacles),
        params,
        init=_init_fn(agent),
    )


@functools.lru_cache(maxsize=64)
def _act_fn(agent: Agent, shield: Commands | None, static: bool) -> Any:
    """One function object per configuration, so jit reuses its compilation across parameters."""
    return partial(_act, agent, shield, static)


@functools.lru_cache(maxsize=64)
def _init_fn(agent: Agent) -> Any:
    return partial(_init, agent)


def shipped_checkpoint() -> Path:
    from lrcam.io import data_path

    return data_path("lrcam_burger.msgpack")


def trained_behind_shield(meta: dict[str, Any]) -> bool:
    """Whether a checkpoint's network was trained behind the HJ shield (``shield = true``):
    such a network is deployed behind it too, since it learned to leave the last moment to it."""
    info = meta.get("info") or {}
    flag = info.get("shield", False) if isinstance(info, dict) else False
    if not isinstance(flag, bool):
        raise ValueError(f"checkpoint: its info says shield = {flag!r}, not true or false")
    return flag


def make(
    sim: SimConfig,
    checkpoint: str | None = None,
    shield: bool | None = None,
    top_k: int | None = None,
    gate: float = DEFAULT_GATE,
    horizon: float | None = None,
    shield_rule: str = "stop",
    gate_parked: bool = False,
    static_obstacles: bool | None = None,
    circle_turns: float | None = None,
    **options: Any,
) -> Policy:
    """Options: ``checkpoint`` (default: the policy shipped in the package), ``shield``
    (the HJ filter behind the network; default: as the checkpoint was trained,
    :func:`trained_behind_shield`), ``top_k``
    (override the checkpoint's neighbour count, e.g. 6 for the paper's Table I), ``gate`` (see
    :data:`DEFAULT_GATE`; ``math.inf`` turns it off), ``horizon`` (override the checkpoint's
    observation horizon, see ``ObservationConfig``; 0 = every neighbour), ``shield_rule``
    (``stop``, the default, or ``turn``: :data:`~lrcam.policies.hj_common.SHIELD_RULES`),
    ``gate_parked`` (parked robots open the gate too, as in training; default: they do not),
    ``static_obstacles`` (robots that will not move again are the shield's obstacles, not
    air3d players, and frozen robots do not open the gate; default: on behind the stop rule,
    docs/lrcam.md, "Stationary neighbours"), ``circle_turns`` (see :func:`make_policy`;
    default: :data:`DEFAULT_CIRCLE_TURNS` behind the shield, else never).
    Partial adoption, once the option ``lrcam_agents``, is the scenario's ``num_filtered``
    (``--filtered K``) for every policy."""
    if "lrcam_agents" in options:
        raise ValueError("lrcam_agents is now the scenario option num_filtered "
                         "(--filtered K), for every policy")
    path = Path(checkpoint) if checkpoint else shipped_checkpoint()
    agent, net_params, meta = load_policy_checkpoint(path)
    changed = {k: v for k, v in (("top_k", top_k), ("horizon", horizon)) if v is not None}
    if changed:
        agent = Agent(agent.nets, agent.obs.__class__(**{**agent.obs.__dict__, **changed}))
    profile = meta.get("profile")
    if profile and (
        not np.isclose(profile["v_max"], sim.profile.v_max)
        or not np.isclose(profile["w_max"], sim.profile.w_max)
    ):
        raise ValueError(
            f"checkpoint {str(path)!r} was trained for v_max={profile['v_max']}, "
            f"w_max={profile['w_max']}, not {sim.profile.v_max}, {sim.profile.w_max}"
        )
    # As trained, the policy keeps the name "lrcam" whether or not that means the shield.
    name = "lrcam" if shield is None else None
    if shield is None:
        shield = trained_behind_shield(meta)
    boolean(shield, "shield")
    if static_obstacles is None:
        static_obstacles = shield and shield_rule == "stop"
    if circle_turns is None:
        circle_turns = DEFAULT_CIRCLE_TURNS if shield else math.inf
    return make_policy(agent, net_params, sim, shield, name=name, gate=gate,
                       shield_rule=shield_rule, gate_parked=gate_parked,
                       static_obstacles=static_obstacles, circle_turns=circle_turns)


def make_shield(sim: SimConfig, **options: Any) -> Policy:
    return make(sim, shield=True, **options)
