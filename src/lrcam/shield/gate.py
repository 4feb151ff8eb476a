"""LR-CAM's gate and its circling hand-back: the one home of who may let the network act.

The gate: a robot's network may override only while min_j V_ij < ``gate`` over the neighbours
that *open* it. Every neighbour that may still move opens it, and so do wrecks. A parked robot
(at its goal, staying) opens it only with ``gate_parked``: it will not move again, and the shield
still guards against it. A frozen robot does not open it when the shield takes stationary robots
as obstacles (``gate_frozen`` is off then). With ``gate_sight`` (off by default), a neighbour
behind an obstacle of the scene (:func:`hidden`) does not open it either: two robots on either
side of a wall are not in each other's way now, however close their centres (the air3d game
knows no walls), though they may meet at a door soon. The shield still guards every pair,
walls or not, so the guarantee does not change.

Circling: a network that has turned its robot by ``circle_limit`` in one override without a
break hands it to its default, behind the shield, for :data:`CIRCLE_PAUSE_S` (docs/lrcam.md,
"The gate").

The functions take jax or numpy arrays (``lrcam.failures`` asks them of recorded trajectories).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
from jax import Array

from lrcam import obstacles
from lrcam.env import FROZEN

# Deployed, the network may override only while min_j V_ij < DEFAULT_GATE. Chosen on the
# validation seeds (10007), never on the evaluation seeds: docs/results/lrcam-history.md.
DEFAULT_GATE = 0.3
# How long the gate stays shut for a robot whose network circled (``circle_limit``) [s].
CIRCLE_PAUSE_S = 2.0
DEFAULT_CIRCLE_TURNS = 2.0  # circle_limit = 2 full turns (4 pi rad) without a break


class GateParams(NamedTuple):
    """The gate's settings as traced values (a sweep over them compiles once)."""

    gate: Array  # overrides only while min_j V_ij < gate (inf: never gated)
    parked: Array  # bool: parked robots open the gate too
    frozen: Array  # bool: frozen robots open the gate (not with static obstacles)
    circle_limit: Array  # the network's turning in one override streak that shuts it [rad]


def gate_params(gate: float, gate_parked: bool, gate_frozen: bool, circle_turns: float
                ) -> GateParams:
    return GateParams(gate=jnp.float32(gate), parked=jnp.bool_(gate_parked),
                      frozen=jnp.bool_(gate_frozen),
                      circle_limit=jnp.float32(2 * jnp.pi * circle_turns))


def gate_value(v: Any, status: Any, parked: Any, gate_parked: Any, gate_frozen: Any) -> Array:
    """min_j V_ij [..., N] over the neighbours that open the gate, from V [..., N, M] and, per
    slot [..., N, M], the neighbour's status and whether it is parked."""
    skip = (parked & ~jnp.asarray(gate_parked)) | (
        (jnp.asarray(status) == FROZEN) & ~jnp.asarray(gate_frozen))
    return jnp.min(jnp.where(skip, jnp.inf, v), axis=-1)


def hidden(obs: obstacles.Obstacles, a: Any, b: Any) -> Array:
    """[B, ...]: the robot at ``a`` [B, ..., 2] cannot see the one at ``b``: the segment
    between their centres crosses a wall or a polygon's edge, or enters a pillar, of the batch's
    obstacles ``obs`` (:func:`lrcam.obstacles.segment_gap` at most 0). All False on open
    floor."""
    return obstacles.segment_clearance(obs, jnp.asarray(a), jnp.asarray(b)) <= 0


def circling(turned: Array, shut: Array, overriding: Array, w: Array, dt: float,
             circle_limit: Array) -> tuple[Array, Array]:
    """The circling count after a step: (heading turned in the current override [rad], control
    steps the gate stays shut for), each [B, N]. A robot's gate opens only while ``shut`` is 0."""
    turned = jnp.where(overriding, turned + jnp.abs(w) * dt, 0.0)
    circled = turned >= circle_limit
    pause = round(CIRCLE_PAUSE_S / dt)
    return (jnp.where(circled, 0.0, turned),
            jnp.where(circled, pause, jnp.maximum(shut - 1, 0)))
