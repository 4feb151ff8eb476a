"""``lrcam``: the learned least-restrictive collision-avoidance module (the paper's LR-CAM) as a
policy, and ``lrcam-shield``: LR-CAM with the HJ shield as a last line of defence.

The acting core lives in :mod:`lrcam.learned`; this adapter adds what deployment needs, each
rule from its one home: the gate and the circling hand-back (:mod:`lrcam.shield.gate`), the
shield behind the network (:mod:`lrcam.shield.guard`), the options and their defaults
(:class:`lrcam.policy_options.LrcamOptions`), and checkpoint loading. Partial adoption is the
scenario's ``filtered`` flags (``--filtered K``): the robots outside it follow their default, and
their history records that. The manual: docs/lrcam.md.
"""

from __future__ import annotations

import dataclasses
import functools
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import jax.numpy as jnp
from jax import Array

from lrcam import env, prediction
from lrcam import reachability as hj
from lrcam.config import PROFILES, RobotProfile, SimConfig
from lrcam.env import TRAVELLING
from lrcam.learned.agent import Agent
from lrcam.learned.checkpoint import check_trained_for, load_policy_checkpoint
from lrcam.learned.gated import GatedMemory, act_gated, init_gated_memory
from lrcam.learned.model import Params
from lrcam.learned.observation import frame_from_pairs
from lrcam.policies import Policy
from lrcam.policy_options import LrcamOptions
from lrcam.protocol import PolicyInput
from lrcam.scenarios.base import EpisodeSpec
from lrcam.shield import guard
from lrcam.shield.config import ShieldConfig
from lrcam.shield.frame import INF, check_threshold, load_tables, pair_states
from lrcam.shield.gate import GateParams, circling, gate_params, gate_value, hidden
from lrcam.shield.standoff import (
    DEFAULT_HOLD_S,
    StandoffMemory,
    StandoffParams,
    hold_commands,
    holds,
    init_standoff,
    remember,
    standoff_params,
    within_gate,
)
from lrcam.shield.team import TeamTables
from lrcam.shield.unseen import robot_margins, unseen_margins


class AgentParams(NamedTuple):
    net: Params
    table: hj.ValueTable | TeamTables  # a team of mixed models: its pair tables
    eps: Array  # HJ filter margin, used behind the shield
    gate: GateParams
    standoff: StandoffParams
    unseen: Array | None  # per model: the margin of a neighbour it predicts blind (None: none)


class DeployedMemory(NamedTuple):
    """Deployed LR-CAM's memory: the network's, each robot's circling count [B, N] and the
    standoff tie-break's counts."""

    gated: GatedMemory
    turned: Array  # heading the network has turned the robot by in its current override [rad]
    shut: Array  # int32: control steps the robot's gate stays shut for
    standoff: StandoffMemory


def _init(agent: Agent, params: AgentParams, sim: SimConfig, spec: EpisodeSpec
          ) -> DeployedMemory:
    shape = (spec.num_envs, spec.num_agents)
    return DeployedMemory(init_gated_memory(agent, params.net, spec.num_envs, spec.num_agents,
                                            agent.obs.slots(env.visible(sim, spec.num_agents))),
                          jnp.zeros(shape, jnp.float32), jnp.zeros(shape, jnp.int32),
                          init_standoff(shape))


def _act(agent: Agent, shield: ShieldConfig | None, predict: bool, sight: bool,
         params: AgentParams, inp: PolicyInput, memory: DeployedMemory, key: Array
         ) -> tuple[Array, Array, DeployedMemory]:
    sim, spec, state, default = inp
    if predict:  # delays and rate limits: decide on the state the command will meet
        state = prediction.present(sim, spec, state)
    slots = agent.obs.slots(env.visible(sim, spec.num_agents))
    x, v, nb = pair_states(sim, spec, state, params.table)
    fr = frame_from_pairs(agent.obs, x, v, slots)  # what the network sees: every neighbour
    travelling = state.status == TRAVELLING
    # The network acts only behind an open gate, for the robots that run LR-CAM (mixed teams:
    # the others follow their default; the simulator enforces it for every policy,
    # protocol.team_commands) and only while travelling. Elsewhere the action, and the history,
    # read "followed".
    uses = spec.filtered
    g = params.gate
    # The standoff tie-break (lrcam.shield.standoff): a holding robot stops, its network and
    # shield rest, and the others take it as a parked robot (their gates, their shields).
    holding, partner = holds(params.standoff, memory.standoff, spec, state, params.table, v, nb,
                    uses)
    # The gate and the standoff's count of who holds a robot up: with gate_sight, neighbours in
    # sight only (lrcam.shield.gate.hidden). The tie-break's yields and releases see them all.
    v_open = jnp.where(hidden(spec.obstacles, jnp.broadcast_to(
        state.pose[:, :, None, :2], nb.mask.shape + (2,)), nb.gather(state.pose[..., :2])),
        INF, v) if sight and spec.obstacles.num_features else v
    gate_v = gate_value(v_open, nb.gather(state.status),
                        nb.gather(env.parked(state.status, spec) | holding), g.parked, g.frozen)
    open_ = (gate_v < g.gate) & uses & travelling & (memory.shut == 0) & ~holding
    action, gated = act_gated(agent, params.net, fr, memory.gated, open_)
    command, overriding = env.commands_from_actions(sim, default, action)
    turned, shut = circling(memory.turned, memory.shut, overriding, command[..., 1], sim.dt,
                            g.circle_limit)
    command = hold_commands(command, holding)
    if shield is not None:
        unseen = None if params.unseen is None else \
            robot_margins(params.unseen, params.table, spec, state)
        command, guarded = guard.apply(shield, sim, spec, state, params.table, params.eps,
                                       command, travelling & uses & ~holding,
                                       holding if shield.static_obstacles else None, unseen)
        overriding = overriding | guarded
    overriding = overriding | holding
    close = within_gate(params.standoff, v_open, nb, state.status, holding)
    standoff = remember(params.standoff, memory.standoff, holding, partner, overriding, close,
                        travelling)
    return command, overriding, DeployedMemory(gated, turned, shut, standoff)


def from_network(agent: Agent, net_params: Params, sim: SimConfig, opts: LrcamOptions,
                 name: str | None = None) -> Policy:
    """A Policy from a network and resolved options (:meth:`LrcamOptions.resolve`; their
    ``top_k`` and ``horizon`` are the agent's business, see :func:`make`). ``name``: default
    ``lrcam-shield`` behind the shield, else ``lrcam``."""
    shield = opts.shield_config()
    assert opts.circle_turns is not None
    table, eps = load_tables(sim)
    check_threshold("gate", opts.gate, eps, "the network acts only where the shield already "
                    "must, or, without the shield, too late")
    check_threshold("horizon", agent.obs.horizon, eps, "the network sees a neighbour only "
                    "within one step of the tube", zero="every neighbour")
    assert opts.standoff_s is not None
    params = AgentParams(net=net_params, table=table, eps=jnp.float32(eps),
                         gate=gate_params(opts.gate, opts.gate_parked, opts.gate_frozen(),
                                          opts.circle_turns),
                         standoff=standoff_params(sim, opts.standoff_s, DEFAULT_HOLD_S,
                                                  opts.gate, eps),
                         # The margin covers a predicted present: none without prediction.
                         unseen=unseen_margins(sim, table)
                         if opts.unseen_margin and opts.predict else None)
    return Policy(name or ("lrcam-shield" if shield else "lrcam"),
                  _act_fn(agent, shield, opts.predict, opts.gate_sight), params,
                  init=_init_fn(agent),
                  options=opts)


@functools.lru_cache(maxsize=64)
def _act_fn(agent: Agent, shield: ShieldConfig | None, predict: bool, sight: bool) -> Any:
    """One function object per configuration, so jit reuses its compilation across parameters."""
    return partial(_act, agent, shield, predict, sight)


@functools.lru_cache(maxsize=64)
def _init_fn(agent: Agent) -> Any:
    return partial(_init, agent)


# The policy the package ships for each built-in robot (docs/lrcam.md, "Another robot model").
SHIPPED_POLICIES = {"burger": "lrcam_burger.msgpack", "waffle_pi": "lrcam_waffle_pi.msgpack"}


def shipped_checkpoint(profile: RobotProfile | None = None) -> Path:
    """The shipped policy for ``profile``: the one trained for the built-in robot with its
    v_max and w_max, else (and without a profile) burger's, which refuses another robot with
    the command that trains one (:func:`lrcam.learned.checkpoint.check_trained_for`)."""
    from lrcam.io import data_path

    for name, file in SHIPPED_POLICIES.items():
        own = PROFILES[name]
        if profile is not None and (profile.v_max, profile.w_max) == (own.v_max, own.w_max):
            return data_path(file)
    return data_path(SHIPPED_POLICIES["burger"])


def make(sim: SimConfig, opts: LrcamOptions) -> Policy:
    """``lrcam``: the checkpoint of ``opts`` (default: the policy shipped for the robot,
    :func:`shipped_checkpoint`) with every option not given derived from its metadata
    (:meth:`LrcamOptions.resolve`); ``top_k`` and ``horizon`` override the checkpoint's
    observation (``ObservationConfig``)."""
    path = Path(opts.checkpoint) if opts.checkpoint else shipped_checkpoint(sim.profile)
    agent, net_params, meta = load_policy_checkpoint(path)
    changed: dict[str, Any] = {k: v for k, v in (("top_k", opts.top_k),
                                                 ("horizon", opts.horizon)) if v is not None}
    if changed:
        agent = Agent(agent.nets, dataclasses.replace(agent.obs, **changed))
    check_trained_for(path, meta["profile"], sim.profile)  # one line naming what to run
    # As trained, the policy keeps the name "lrcam" whether or not that means the shield.
    name = "lrcam" if opts.shield is None else None
    return from_network(agent, net_params, sim, opts.resolve(meta), name=name)


def make_shield(sim: SimConfig, opts: LrcamOptions) -> Policy:
    """``lrcam-shield``: :func:`make` with the shield on."""
    if opts.shield is False:
        raise ValueError("lrcam-shield runs behind the shield: shield = false is --policy lrcam")
    return make(sim, dataclasses.replace(opts, shield=True))
