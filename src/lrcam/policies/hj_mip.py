"""``hj-mip``: Chen, Shih and Tomlin's higher-level logic over pairwise HJ avoidance
("Multi-vehicle collision avoidance via Hamilton-Jacobi reachability and mixed integer
programming", 2016, arXiv 1603.05200), the paper's classical baseline.

Each step and episode: directed conflicts p_ij = [V_ij <= eps]; binary b_ij ("i avoids j") with
at most one per robot; maximise the weighted number of covered conflicts (c_ij <= b_ij + b_ji),
most critical first, with HiGHS. Assigned robots take the one-step-optimal avoidance turn
against their assigned robot, conflicted but unassigned ones the pairwise rule, the others
their default. The weights, the solver skip, and where this differs from the paper:
docs/baselines.md.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator
from contextlib import contextmanager
from functools import partial
from typing import Any

import highspy
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import reachability as hj
from lrcam import robots
from lrcam.config import SimConfig
from lrcam.env import TRAVELLING, EnvState
from lrcam.policies import Policy
from lrcam.policies.hj_common import HJParams, clear_of_obstacles, filter_margin
from lrcam.policy_options import HJOptions
from lrcam.protocol import PolicyInput
from lrcam.scenarios.base import EpisodeSpec
from lrcam.shield.frame import pair_states
from lrcam.shield.scene import has_obstacles
from lrcam.shield.team import TeamTables, team_avoid_command

NO_ASSIGNMENT = -1


@contextmanager
def _quiet_stdout() -> Iterator[None]:
    """HiGHS prints a banner from C++ when constructed; keep it off our stdout (JSON output)."""
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _new_highs() -> highspy.Highs:
    with _quiet_stdout():
        h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    return h


def conflict_weights(v: np.ndarray, conflict: np.ndarray) -> dict[tuple[int, int], float]:
    """Weights of the unordered conflicts {i < j}: 1 + rank / (P + 1), rank P for the most
    critical (smallest min(V_ij, V_ji)) down to 1 for the least."""
    n = v.shape[0]
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n) if conflict[i, j] or conflict[j, i]]
    crit = [min(v[i, j], v[j, i]) for i, j in pairs]
    order = np.argsort(-np.asarray(crit), kind="stable")  # least critical first
    p = len(pairs)
    return {pairs[k]: 1.0 + (rank + 1) / (p + 1) for rank, k in enumerate(order)}


def coverage(assign: np.ndarray, weights: dict[tuple[int, int], float]) -> float:
    """Objective value of an assignment (assign[i] = j, or NO_ASSIGNMENT)."""
    return sum(w for (i, j), w in weights.items() if assign[i] == j or assign[j] == i)


def solve_assignment(
    v: np.ndarray, conflict: np.ndarray, highs: highspy.Highs | None = None
) -> np.ndarray:
    """The MIP for one episode: v, conflict [N, N] -> assign [N] (robot index or -1)."""
    n = v.shape[0]
    weights = conflict_weights(v, conflict)
    assign = np.full(n, NO_ASSIGNMENT)
    if not weights:
        return assign
    b_vars = [(i, j) for i in range(n) for j in range(n) if conflict[i, j]]
    col = {ij: k for k, ij in enumerate(b_vars)}
    pairs = list(weights)
    nb, nc = len(b_vars), len(pairs)
    cost = np.concatenate([np.zeros(nb), np.array([weights[p] for p in pairs])])
    starts, index, value = [0], [], []
    lower, upper = [], []
    for i in range(n):  # sum_j b_ij <= 1
        cols = [col[(i, j)] for j in range(n) if (i, j) in col]
        if len(cols) > 1:
            index += cols
            value += [1.0] * len(cols)
            starts.append(len(index))
            lower.append(-highspy.kHighsInf)
            upper.append(1.0)
    for k, (i, j) in enumerate(pairs):  # c_ij - b_ij - b_ji <= 0
        cols = [nb + k] + [col[ij] for ij in ((i, j), (j, i)) if ij in col]
        index += cols
        value += [1.0] + [-1.0] * (len(cols) - 1)
        starts.append(len(index))
        lower.append(-highspy.kHighsInf)
        upper.append(0.0)
    lp = highspy.HighsLp()
    lp.num_col_ = nb + nc
    lp.num_row_ = len(lower)
    lp.col_cost_ = cost
    lp.col_lower_ = np.zeros(nb + nc)
    lp.col_upper_ = np.ones(nb + nc)
    lp.row_lower_ = np.array(lower)
    lp.row_upper_ = np.array(upper)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
    lp.a_matrix_.start_ = np.array(starts, np.int32)
    lp.a_matrix_.index_ = np.array(index, np.int32)
    lp.a_matrix_.value_ = np.array(value)
    lp.integrality_ = [highspy.HighsVarType.kInteger] * (nb + nc)
    lp.sense_ = highspy.ObjSense.kMaximize
    h = highs or _new_highs()
    h.clearModel()
    h.passModel(lp)
    h.run()
    if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
        raise RuntimeError(f"HiGHS did not solve the assignment MIP: {h.getModelStatus()}")
    x = np.asarray(h.getSolution().col_value)[:nb]
    for k, (i, j) in enumerate(b_vars):
        if x[k] > 0.5:
            assign[i] = j
    return assign


def brute_force_assignment(v: np.ndarray, conflict: np.ndarray) -> tuple[np.ndarray, float]:
    """Every assignment enumerated (for tests): the best one and its objective."""
    n = v.shape[0]
    weights = conflict_weights(v, conflict)
    choices = [[NO_ASSIGNMENT] + [j for j in range(n) if conflict[i, j]] for i in range(n)]
    best, best_val = np.full(n, NO_ASSIGNMENT), 0.0
    for combo in itertools.product(*choices):
        a = np.asarray(combo)
        val = coverage(a, weights)
        if val > best_val + 1e-12:
            best, best_val = a, val
    return best, best_val


@partial(jax.jit, static_argnums=(1,))
def _pair_values(params: HJParams, sim: SimConfig, spec: EpisodeSpec, state: EnvState
                 ) -> tuple[Array, Array]:
    """V [B, N, N] and the relative states x [B, N, N, 3] (kept on the device). The assignment
    is over every pair of a team, so beyond the neighbour capacity the grid's slots are put back
    in the N x N layout (V = +inf for a pair out of reach)."""
    x, v, nb = pair_states(sim, spec, state, params.table)
    b, n = v.shape[:2]
    if v.shape[-1] == n:
        return v, x
    e, i = jnp.arange(b)[:, None, None], jnp.arange(n)[None, :, None]
    # Empty slots hold the robot itself: they write +inf onto the diagonal, which it is anyway.
    dense_v = jnp.full((b, n, n), jnp.inf, v.dtype).at[e, i, nb.robot].set(v)
    dense_x = jnp.zeros((b, n, n, 3), x.dtype).at[e, i, nb.robot].set(x)
    return dense_v, dense_x


@partial(jax.jit, static_argnums=(1,))
def _turns_against(params: HJParams, sim: SimConfig, x: Array, target: Array) -> Array:
    """The one-step-optimal avoidance turn of each robot i against robot ``target[b, i]``
    [B, N]: only the assigned pairs, not all N^2 (at N = 64 that is 64 times fewer)."""
    x_j = jnp.take_along_axis(x, target[..., None, None], axis=-2)[..., 0, :]
    if isinstance(params.table, TeamTables):  # a team of mixed models: the pair's own table
        return team_avoid_command(sim, params.table, x_j, target)[..., 1]
    return hj.avoid_turn(params.table, x_j, sim.profile, sim.dt)


@partial(jax.jit, static_argnums=(1,))
def _keep_clear(params: HJParams, sim: SimConfig, spec: EpisodeSpec, state: EnvState, x: Array,
                target: Array, command: Array, overriding: Array) -> tuple[Array, Array]:
    x_j = jnp.take_along_axis(x, target[..., None, None], axis=-2)[..., 0, :]
    return clear_of_obstacles(sim, spec, state, params.table, x_j, target, command, overriding)


class MipPolicy:
    """The host side of ``hj-mip``: one HiGHS instance reused for every solve."""

    def __init__(self) -> None:
        self.highs = _new_highs()
        self.solves = 0

    def act(self, params: HJParams, inp: PolicyInput, memory: Any, key: Array
            ) -> tuple[np.ndarray, np.ndarray, Any]:
        sim, state, default = inp.sim, inp.state, inp.default
        v_j, x = _pair_values(params, sim, inp.spec, state)
        v = np.asarray(v_j)
        # Only robots that run the filter (mixed teams: spec.filtered) are players of the
        # assignment: the others cannot be asked to avoid anyone.
        acting = (np.asarray(state.status) == TRAVELLING) & np.asarray(inp.spec.filtered)
        conflict = (v <= params.eps) & acting[:, :, None]
        command = np.array(default, copy=True)
        overriding = conflict.any(axis=-1)
        nearest = np.argmin(v, axis=-1)
        if not overriding.any():
            return (*self._clear(params, inp, x, nearest, command, overriding), memory)
        target = np.full(overriding.shape, NO_ASSIGNMENT)
        for e in np.flatnonzero(overriding.any(axis=1)):
            target[e] = self._assign(v[e], conflict[e], nearest[e])
        assigned = target >= 0
        w = np.asarray(_turns_against(params, sim, x, jnp.asarray(np.maximum(target, 0))))
        command[assigned, 0] = np.broadcast_to(robots.limits(sim, w.shape[1]).v_max,
                                               w.shape)[assigned]
        command[assigned, 1] = w[assigned]
        return (*self._clear(params, inp, x, np.where(assigned, target, nearest), command,
                             overriding), memory)

    @staticmethod
    def _clear(params: HJParams, inp: PolicyInput, x: Array, target: np.ndarray,
               command: np.ndarray, overriding: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The commands kept clear of the scene's obstacles (open floor: as they are), the
        worst case weighed against each robot's assigned (else most critical) neighbour."""
        if not has_obstacles(inp.spec):
            return command, overriding
        c, o = _keep_clear(params, inp.sim, inp.spec, inp.state, x, jnp.asarray(target),
                           jnp.asarray(command), jnp.asarray(overriding))
        return np.asarray(c), np.asarray(o)

    def _assign(self, v: np.ndarray, c: np.ndarray, nearest: np.ndarray) -> np.ndarray:
        """One episode's assignment [N] (robot index or NO_ASSIGNMENT) from V [N, N], its
        conflicts [N, N] and each robot's most critical neighbour [N]."""
        pairwise = np.where(c.any(axis=1), nearest, NO_ASSIGNMENT)
        undirected = c | c.T
        covered = np.zeros_like(c)
        has = pairwise >= 0
        covered[np.flatnonzero(has), pairwise[has]] = True
        if np.all(~undirected | covered | covered.T):
            return pairwise  # already covers every conflict: optimal, no solve needed
        assign = solve_assignment(v, c, self.highs)
        self.solves += 1
        # Conflicted but unassigned: fall back to the pairwise rule.
        return np.where((assign < 0) & c.any(axis=1), nearest, assign)


def make(sim: SimConfig, opts: HJOptions) -> Policy:
    """``opts.eps``: default, the table's one-step margin for sim.dt."""
    host = MipPolicy()
    params = HJParams(*filter_margin(sim, opts))
    return Policy("hj-mip", host.act, params, jittable=False)
