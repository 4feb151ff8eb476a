"""The margin for robots the layer does not command, under delays (docs/hj.md, "Delays").

LR-CAM decides on the present it predicts (:func:`lrcam.prediction.present`): exact for its own
robots, which replay the commands it sent; a robot it does not command (outside
``spec.filtered``: another team's, one a person drives) is predicted at the (v, w) it drove when
seen. Over T = (K_o + K_c) dt such a robot j can end anywhere its limits allow: its true
position differs from the prediction by at most 2 v_j T (both paths start at the seen pose and
are at most v_j T long) and its heading by at most 2 w_j T. Robot i's own pose is exact, so the
relative state x_ij is off by as much (a rotation keeps lengths), and the true V_ij is at least
the predicted one less

    m_j = (2 L_p v_j + 2 L_theta w_j) T,

with L_p and L_theta the slopes of the value table (:func:`value_slopes`). The shield therefore
takes such a pair's V, and its candidates' worst cases against it, m_j lower: its one-step
argument then holds for the true V. Its own robots, stationary ones and every robot without a
delay get no margin.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import reachability as hj
from lrcam.config import SimConfig
from lrcam.env import TRAVELLING, EnvState, Neighbours
from lrcam.scenarios.base import EpisodeSpec
from lrcam.shield.team import TeamTables


@functools.lru_cache(maxsize=32)
def _slopes(meta: hj.TableMeta, values: bytes) -> tuple[float, float]:
    v = np.frombuffer(values, np.float32).reshape(meta.shape).astype(np.float64)
    h = 2.0 * meta.extent / (meta.shape[0] - 1)
    dx = np.abs(np.diff(v, axis=0)) / h  # [nx - 1, ny, nt]: the slopes of the x edges
    dy = np.abs(np.diff(v, axis=1)) / h  # [nx, ny - 1, nt]
    dth = np.abs(np.roll(v, -1, axis=2) - v) / (2.0 * np.pi / meta.shape[2])  # periodic
    # Inside a grid cell the interpolant's slope along x is a weighted mean of the slopes of
    # the cell's four x edges (the neighbouring y and theta nodes), so the largest of them
    # bounds it; likewise along y. Cells [nx - 1, ny - 1, nt], theta periodic.
    gx = np.maximum(dx[:, :-1], dx[:, 1:])
    gy = np.maximum(dy[:-1], dy[1:])
    gx, gy = (np.maximum(g, np.roll(g, -1, axis=2)) for g in (gx, gy))
    return float(np.max(np.hypot(gx, gy))), float(np.max(dth))


def value_slopes(table: hj.ValueTable) -> tuple[float, float]:
    """(L_p, L_theta): bounds on |grad_p V| [1] and |dV/dtheta| [m/rad] of the table's
    trilinear interpolant over its grid (cell by cell, from the edges' finite differences)."""
    return _slopes(table.meta, np.asarray(table.values, np.float32).tobytes())


def unseen_margins(sim: SimConfig, table: hj.ValueTable | TeamTables) -> Array | None:
    """m_j per model of the team (float32 [k], in ``TeamTables.models`` order; one model: [1])
    for the simulator's delays, on the steepest of the team's tables; None without a delay."""
    horizon = (sim.obs_steps + sim.cmd_steps) * sim.dt
    if horizon == 0:
        return None
    tables = table.tables if isinstance(table, TeamTables) else (table,)
    lp, lth = (max(s) for s in zip(*(value_slopes(t) for t in tables if t is not None),
                                   strict=True))
    models = table.models if isinstance(table, TeamTables) else (sim.profile,)
    return jnp.asarray([2.0 * (lp * p.v_max + lth * p.w_max) * horizon for p in models],
                       jnp.float32)


def robot_margins(margins: Array, table: hj.ValueTable | TeamTables, spec: EpisodeSpec,
                  state: EnvState) -> Array:
    """[B, N]: m_j of each robot as a neighbour (``margins``: :func:`unseen_margins`): its
    model's for a travelling robot outside ``spec.filtered``, 0 for the others."""
    n = spec.num_agents
    kinds = table.kind_of(n) if isinstance(table, TeamTables) else np.zeros(n, np.int32)
    unseen = ~spec.filtered & (state.status == TRAVELLING)
    return jnp.where(unseen, margins[jnp.asarray(kinds)], 0.0)



def lowered(v: Array, nb: Neighbours, unseen: Array | None) -> tuple[Array, Array | float]:
    """(V [B, N, M] of the slots, each less its robot's margin; the slots' margins [B, N, M]),
    for ``unseen`` [B, N] (:func:`robot_margins`); ``(v, 0.0)`` for None."""
    if unseen is None:
        return v, 0.0
    lower = nb.gather(unseen)
    return v - lower, lower


def critical_margin(lower: Array | float, j: Array) -> Array | float:
    """The margin of each robot's slot ``j`` [B, N] (of :func:`lowered`'s), [B, N, 1]: what its
    candidates' worst cases against that neighbour lose; 0.0 without margins."""
    if isinstance(lower, float):
        return lower
    return jnp.take_along_axis(lower, j[..., None], axis=-1)
