"""The shield on one step: :func:`apply`, for deployment (``lrcam``, ``lrcam-shield``) and
shielded training alike."""

from __future__ import annotations

from jax import Array

from lrcam import reachability as hj
from lrcam.config import SimConfig
from lrcam.env import EnvState
from lrcam.scenarios.base import EpisodeSpec
from lrcam.shield.air3d import Commands, shield_air3d
from lrcam.shield.config import RULE_SPEEDS, ShieldConfig
from lrcam.shield.static import shield_static
from lrcam.shield.team import Tables


def rule_commands(rule: str) -> Commands:
    """The commands of a rule, as fractions (of v_max, of w_max), in tie-break order: each
    speed of the rule with every turn level of the HJ filter."""
    return tuple((s, w) for s in RULE_SPEEDS[rule] for w in hj.TURN_LEVELS)


def apply(cfg: ShieldConfig, sim: SimConfig, spec: EpisodeSpec, state: EnvState,
          table: Tables, eps: Array | float, command: Array, active: Array,
          holding: Array | None = None, unseen: Array | None = None) -> tuple[Array, Array]:
    """The shield of ``cfg`` behind a learned layer: ``(command [B, N, 2], guard [B, N])``.
    Where ``active`` and the shield must act (``guard``) it drives one of its rule's commands,
    elsewhere ``command`` passes unchanged (:mod:`lrcam.shield.air3d`,
    :mod:`lrcam.shield.static`). ``holding`` [B, N]: robots the standoff tie-break holds
    (:mod:`lrcam.shield.standoff`), stationary for the others; it needs static obstacles.
    ``unseen`` [B, N]: how much lower each robot's pairs with the others are taken, as a
    neighbour whose present was predicted without its commands
    (:func:`lrcam.shield.unseen.robot_margins`); None: nothing."""
    commands = rule_commands(cfg.rule)
    if cfg.static_obstacles:
        return shield_static(sim, spec, state, table, eps, command, active, commands, holding,
                             unseen)
    if holding is not None:
        raise ValueError("the standoff tie-break needs the shield's static obstacles")
    return shield_air3d(sim, spec, state, table, eps, command, active, commands, unseen)
