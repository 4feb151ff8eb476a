"""What the HJ baselines share: pairwise values V_ij for the whole batch, the most critical
neighbour, and the one-step avoidance turn against it.

Conventions: V_ij = V(x_ij), x_ij = robot j as robot i sees it (its own true pose, j's noisy
observed pose; see :func:`lrcam.env.observe`). Pairs with robots that are not in the arena
(padding, robots that left after reaching their goal) and the diagonal get V = +inf. Stationary
robots (frozen, collided, arrived) are still treated as players of the game, which assumes they
move at v_max with the worst turn: conservative, and the only model the one table offers (LR-CAM's
gate alone skips parked robots: :mod:`lrcam.policies.lrcam`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from lrcam import env
from lrcam import reachability as hj
from lrcam.config import SimConfig
from lrcam.env import EnvState
from lrcam.scenarios.base import EpisodeSpec

INF = jnp.float32(jnp.inf)


class HJParams(NamedTuple):
    """What an HJ baseline needs at run time, as a pytree (the threshold is traced too, so a
    sweep over it compiles once)."""

    table: hj.ValueTable
    eps: float


def load_hj(sim: SimConfig) -> tuple[hj.ValueTable, float]:
    """The value table of the simulator's profile and danger radius, and the filter margin for
    its control period."""
    table = hj.load_table(sim.profile, sim.danger_radius)
    return table, hj.filter_eps(table, sim.profile, sim.dt)


def pair_states(sim: SimConfig, spec: EpisodeSpec, state: EnvState, table: hj.ValueTable
                ) -> tuple[Array, Array]:
    """(x [B, N, N, 3], V [B, N, N]) with V = +inf where j is not a neighbour of i
    (:func:`lrcam.env.neighbours`)."""
    nb = env.neighbours(sim, spec, state)
    return nb.x, jnp.where(nb.mask, hj.values(table, nb.x), INF)


def most_critical(x: Array, v: Array) -> tuple[Array, Array, Array]:
    """Per robot: (index of the neighbour with the smallest V [B, N], that V [B, N], its
    relative state [B, N, 3])."""
    j = jnp.argmin(v, axis=-1)
    v_min = jnp.take_along_axis(v, j[..., None], axis=-1)[..., 0]
    x_j = jnp.take_along_axis(x, j[..., None, None], axis=-2)[..., 0, :]
    return j, v_min, x_j


def avoid_command(sim: SimConfig, table: hj.ValueTable, x_j: Array, bang_bang: bool = False
                  ) -> Array:
    """(v_max, w) [..., 2] that avoids the robot at relative state x_j.

    Default: the turn whose one-step worst-case V is largest (:func:`hj.avoid_turn`). With
    ``bang_bang`` the textbook continuous-time law w = w_max sign(...) instead, which chatters
    at 10 Hz (kept to show why it is not the default).
    """
    p = sim.profile
    if bang_bang:
        w = hj.optimal_turn(table, x_j, p.w_max)
    else:
        w = hj.avoid_turn(table, x_j, p, sim.dt)
    return jnp.stack([jnp.full_like(w, p.v_max), w], axis=-1)


# The shield's rules: the commands it chooses from, as fractions (of v_max, of w_max), in tie-break
# order. "turn", the rule through issue 14's v3 training: the HJ filter's five turns at full speed
# (as hj-pairwise avoids). "stop", the deployed default since: the same turns, or stopped while
# turning in place (docs/hj.md, "The shield's stop"; measured in docs/lrcam.md).
Commands = tuple[tuple[float, float], ...]
SHIELD_RULES: dict[str, Commands] = {
    "stop": hj.STOP_COMMANDS,
    "turn": hj.TURN_COMMANDS,
}


def shield(sim: SimConfig, spec: EpisodeSpec, state: EnvState, table: hj.ValueTable,
           eps: Array | float, command: Array, active: Array,
           commands: Commands = hj.STOP_COMMANDS) -> tuple[Array, Array]:
    """The HJ shield behind a learned layer: ``(command [B, N, 2], guard [B, N])``. Wherever
    ``active`` and min_j V_ij <= eps it drives the candidate of ``commands`` (a rule of
    :data:`SHIELD_RULES`) with the best one-step worst-case V against the most critical
    neighbour (:func:`lrcam.reachability.command_worst_values`; ties: the earlier), else
    ``command`` unchanged. One home for ``lrcam-shield`` and shielded training (docs/lrcam.md,
    "Training behind the shield")."""
    x, v = pair_states(sim, spec, state, table)
    _, v_min, x_j = most_critical(x, v)
    guard = (v_min <= eps) & active
    worst = hj.command_worst_values(table, x_j, sim.profile, sim.dt, commands)  # [B, N, K]
    c = jnp.asarray(commands, jnp.float32)[jnp.argmax(worst, axis=-1)]
    safe = c * jnp.asarray([sim.profile.v_max, sim.profile.w_max], jnp.float32)
    return jnp.where(guard[..., None], safe, command), guard
