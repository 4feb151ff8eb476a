"""The policy protocol: what a policy sees on a step and what it returns, the one place where the
simulator applies a decision (mixed teams), and the ``none`` policy.

Every policy: ``act(params, inp, memory, key) -> (command [B, N, 2], overriding [B, N], memory)``
with ``inp`` a :class:`PolicyInput`. ``params`` is any pytree (an HJ table, network weights) and
is traced, not baked into the code; ``memory`` is what the policy keeps between steps (``()``
for a policy that keeps nothing), made by its ``init(params, sim, spec)``. Host policies
(HiGHS, ORCA) may return numpy arrays.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax.numpy as jnp
from jax import Array

from lrcam import env, prediction
from lrcam.config import SimConfig
from lrcam.env import EnvState
from lrcam.scenarios.base import EpisodeSpec


class PolicyInput(NamedTuple):
    """What a policy sees on a step (built inside traced code; ``sim`` is static)."""

    sim: SimConfig
    spec: EpisodeSpec
    state: EnvState
    default: Array  # (v, w) [B, N, 2] each robot's own controller wants


def observed_input(sim: SimConfig, spec: EpisodeSpec, state: EnvState, default: Array
                   ) -> PolicyInput:
    """What a policy is given on a step of the simulated ``state``: the state as the layer sees
    it (:func:`lrcam.prediction.view`: the poses of ``sim.obs_delay`` ago; the state itself
    without a delay) and the default commands, which the robots' own controllers computed from
    the present."""
    return PolicyInput(sim, spec, prediction.view(sim, state), default)


# Every policy: act(params, inp, memory, key) -> (command [B, N, 2], overriding [B, N], memory).
# ``params`` is any pytree (an HJ table, network weights) and is traced, not baked into the code;
# ``memory`` is what the policy keeps between steps (``()`` for a policy that keeps nothing),
# made by its init(params, sim, spec). Host policies (HiGHS, ORCA) may return numpy arrays.
PolicyFn = Callable[[Any, PolicyInput, Any, Array], tuple[Any, Any, Any]]
PolicyInit = Callable[[Any, SimConfig, EpisodeSpec], Any]


def no_memory(params: Any, sim: SimConfig, spec: EpisodeSpec) -> tuple[()]:
    """The memory of a policy that keeps nothing between steps."""
    return ()


def follow_default(params: Any, inp: PolicyInput, memory: Any, key: Array
                   ) -> tuple[Array, Array, Any]:
    """The `none` policy: every robot follows its default controller."""
    return inp.default, jnp.zeros(inp.default.shape[:-1], bool), memory


def team_commands(spec: EpisodeSpec, default: Array, command: Any, overriding: Any
                  ) -> tuple[Array, Array]:
    """Mixed teams, the one place for every policy: a robot outside ``spec.filtered`` gets its
    default command and does not count as overriding, whatever the policy said."""
    filtered = spec.filtered
    return (jnp.where(filtered[..., None], command, default),
            jnp.logical_and(overriding, filtered))


def policy_step(policy: PolicyFn, params: Any, inp: PolicyInput, memory: Any, key: Array
                ) -> tuple[Array, Array, Any]:
    """One decision of ``policy`` as the simulator applies it (:func:`team_commands`):
    (command [B, N, 2], overriding [B, N], memory). Jitted rollouts and the host loop of
    ``lrcam.evaluation`` both step through here."""
    with env.sharing_neighbours():  # the policy and its shield: one neighbour search
        command, overriding, memory = policy(params, inp, memory, key)
    command, overriding = team_commands(inp.spec, inp.default, command, overriding)
    return command, overriding, memory
