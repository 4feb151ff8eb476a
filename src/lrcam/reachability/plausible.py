"""Cheap checks that a value table read from a file is a safety value at all (a table planted at
the cache path, with V equal to the signed distance and a margin of 1 mm, passed every check
of its metadata and turned hj-pairwise into `none`).

:func:`lrcam.reachability.table.read_table` already holds V to at most the signed distance
(and below zero on the danger disc). Two more facts of any converged tube of the relative Dubins
game are checked here, in well under a second for a 101^3 table: a head-on pair one period's
travel beyond d is inside the tube (it closes 2 v dt in a period while a turn at w_max gains
almost nothing sideways), and no period drops V by more than the table's own margin eps, on a
fixed sample of states outside the tube (the margin the filter relies on; the table's
``max_drop`` was measured on its nodes and cell centres, the sample lies between them).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from lrcam.reachability.filter import DROP_LEVELS, drops
from lrcam.reachability.lookup import values
from lrcam.reachability.table import TableError, ValueTable

SAMPLE_STATES = 4096
SAMPLE_SEED = 20261224
# The head-on check holds while a period's turn is small (w_max dt < 1 rad: any real robot).
MAX_TURN_PER_STEP = 1.0


def implausible(table: ValueTable) -> str | None:
    """Why ``table`` cannot be a converged safety value, or None."""
    m = table.meta
    if max(m.w_max, m.w_j) * m.eps_dt < MAX_TURN_PER_STEP:
        gap = min(m.v_max, m.v_j) * m.eps_dt  # the pair closes v_i + v_j per second head-on
        head_on = jnp.asarray([[m.danger_radius + gap, 0.0, math.pi]], jnp.float32)
        v = float(values(table, head_on)[0])
        if not v < 0:
            return (f"a head-on pair {gap:g} m beyond d has V = {v:.3g}, not "
                    "inside the tube")
    rng = np.random.default_rng(SAMPLE_SEED)
    lo = np.asarray(m.lo)
    x = jnp.asarray(rng.uniform(lo, -lo, (SAMPLE_STATES, 3)), jnp.float32)
    v0, drop = drops(table, x, m.eps_dt, DROP_LEVELS)
    worst = float(jnp.max(jnp.where(v0 >= 0, drop, 0.0)))
    if worst > m.eps:
        return (f"V drops by {worst:.3g} in one {m.eps_dt:g} s period on sampled states, more "
                f"than its margin eps = {m.eps:g}")
    return None


def check_plausible(table: ValueTable, where: str) -> ValueTable:
    """``table``, or a TableError naming ``where`` and what is wrong (:func:`implausible`)."""
    why = implausible(table)
    if why is not None:
        raise TableError(f"value table {where} is not a safety value: {why}")
    return table
