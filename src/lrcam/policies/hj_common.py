"""What the HJ baselines share beyond the HJ frame (:mod:`lrcam.shield.frame`): their run-time
parameters and the one-step avoidance command against the most critical neighbour."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from lrcam import reachability as hj
from lrcam.config import SimConfig
from lrcam.policy_options import HJOptions
from lrcam.shield.frame import check_threshold, load_hj


def filter_margin(sim: SimConfig, opts: HJOptions) -> tuple[hj.ValueTable, float]:
    """(table, eps) of hj-pairwise and hj-mip: ``opts.eps``, default the table's one-step
    margin for the control period, and never below it."""
    table, eps0 = load_hj(sim)
    if opts.eps is None:
        return table, eps0
    return table, check_threshold("eps", opts.eps, eps0, "a pair can enter the tube before "
                                  "the filter acts")


class HJParams(NamedTuple):
    """What an HJ baseline needs at run time, as a pytree (the threshold is traced too, so a
    sweep over it compiles once)."""

    table: hj.ValueTable
    eps: float


def avoid_command(sim: SimConfig, table: hj.ValueTable, x_j: Array) -> Array:
    """(v_max, w) [..., 2] that avoids the robot at relative state x_j: the turn whose one-step
    worst-case V is largest (:func:`lrcam.reachability.avoid_turn`)."""
    p = sim.profile
    w = hj.avoid_turn(table, x_j, p, sim.dt)
    return jnp.stack([jnp.full_like(w, p.v_max), w], axis=-1)
