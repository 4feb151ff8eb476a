"""Avoidance controls from the value function, and the margin of the least-restrictive HJ filter.

Pure, jit-compiled and batched over any leading axes of relative states ``x [..., 3]`` (agent j
seen from agent i, :mod:`lrcam.dynamics`), so the baselines call them on all pairs at once.
The filter (hj-pairwise, the shield) passes the default command while V > eps, else applies
:func:`avoid_turn`: the turn rate in ``w_max * TURN_LEVELS`` with the best worst-case V one step
ahead, or the best of a rule's commands (:func:`command_worst_values`). eps is
:func:`max_one_step_drop` rounded up (0.087 for burger at 10 Hz), so that no step from V > eps
enters the tube. Why this discrete rule, these levels and this eps, with the measurements:
docs/hj.md, "Controls and the filter". ``profile`` is always agent i's (the table's evader, checked
against it); the opponent j moves with the table's pursuer limits (``meta.v_j``, ``meta.w_j``:
the same robot for a self-pair table).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam.config import DT_S, RobotProfile
from lrcam.dynamics import relative_state, unicycle_step
from lrcam.reachability.lookup import value_and_grad, values
from lrcam.reachability.table import TableMeta, ValueTable

# Candidate turn rates of agent i, as fractions of w_max, in tie-break order (straight first:
# the rule is deterministic). Why these five: docs/hj.md.
TURN_LEVELS: tuple[float, ...] = (0.0, 0.5, -0.5, 1.0, -1.0)
# The opponent's turn rates considered for the one-step worst case.
OPPONENT_LEVELS: tuple[float, ...] = (-1.0, 0.0, 1.0)
# Controls tried by max_one_step_drop: a finer set than the filter's, since the drop bound must
# hold for every command a default controller may send, not only the extremes.
DROP_LEVELS: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0)


def relative_step(x: Array, w_i: Array, w_j: Array, v: Array | float, dt: float,
                  v_i: Array | float | None = None) -> Array:
    """x_ij after one period with both robots at speed v (agent i at ``v_i`` if given) and turn
    rates (w_i, w_j), exact arcs.

    Agent i starts at the origin facing +x and agent j at pose x; both are advanced with
    :func:`lrcam.dynamics.unicycle_step` and the relative state is recomputed with
    :func:`lrcam.dynamics.relative_state`. Broadcasts x[..., 0] with w_i, w_j and v_i.
    """
    x = jnp.asarray(x)
    shape = jnp.broadcast_shapes(x.shape[:-1], jnp.shape(w_i), jnp.shape(w_j),
                                 () if v_i is None else jnp.shape(v_i))
    x = jnp.broadcast_to(x, (*shape, 3))
    speed = jnp.asarray(v, x.dtype)
    speed_i = speed if v_i is None else jnp.broadcast_to(jnp.asarray(v_i, x.dtype), shape)
    pose_i = unicycle_step(jnp.zeros_like(x), speed_i, jnp.broadcast_to(w_i, shape), dt)
    pose_j = unicycle_step(x, speed, jnp.broadcast_to(w_j, shape), dt)
    return relative_state(pose_i, pose_j)


@functools.partial(jax.jit, static_argnames=("w_max",))
def optimal_turn(table: ValueTable, x: Array, w_max: float) -> Array:
    """Continuous-time optimal evasion turn of agent i (bang-bang, from the gradient)."""
    _, g = value_and_grad(table, x)
    s = g[..., 0] * x[..., 1] - g[..., 1] * x[..., 0] - g[..., 2]
    return w_max * jnp.sign(s)  # sign 0 (indifferent to first order): go straight


@functools.partial(jax.jit, static_argnames=("w_max",))
def worst_case_turn(table: ValueTable, x: Array, w_max: float) -> Array:
    """Opponent j's worst-case (V-minimising) turn rate from the gradient: -w_max sign dV/dth."""
    _, g = value_and_grad(table, x)
    return -w_max * jnp.sign(g[..., 2])


@functools.partial(jax.jit, static_argnames=("profile", "dt", "levels", "opponent_levels"))
def one_step_worst_values(
    table: ValueTable,
    x: Array,
    profile: RobotProfile,
    dt: float = DT_S,
    levels: tuple[float, ...] = TURN_LEVELS,
    opponent_levels: tuple[float, ...] = OPPONENT_LEVELS,
) -> Array:
    """``[..., K]``: for each candidate turn ``w_max * levels[k]`` of agent i, the smallest V one
    step ahead over the opponent's turns ``w_j * opponent_levels`` (both at v_max, exact arcs).

    This is the per-pair score the multi-agent baselines combine (e.g. maximise the minimum over
    neighbours).
    """
    return command_worst_values(table, x, profile, dt, tuple((1.0, w) for w in levels),
                                opponent_levels)


@functools.partial(jax.jit, static_argnames=("profile", "dt", "commands", "opponent_levels"))
def command_worst_values(
    table: ValueTable,
    x: Array,
    profile: RobotProfile,
    dt: float,
    commands: tuple[tuple[float, float], ...],
    opponent_levels: tuple[float, ...] = OPPONENT_LEVELS,
) -> Array:
    """``[..., K]``: for each candidate command ``(v_max * s, w_max * w) = commands[k]`` of agent
    i, the smallest V one step ahead over the opponent's turns ``w_j * opponent_levels`` (the
    opponent at its v_max, the table's ``meta.v_j``; exact arcs). V one step ahead is a
    certificate whatever i's speed was on the step: the table's game starts there with both
    robots at v_max."""
    _check_profile(table, profile)
    m = table.meta
    c = jnp.asarray(commands, jnp.float32)
    v_i = c[:, 0, None] * profile.v_max
    w_i = c[:, 1, None] * profile.w_max
    w_j = jnp.asarray(opponent_levels, jnp.float32)[None, :] * m.w_j
    nxt = relative_step(jnp.asarray(x)[..., None, None, :], w_i, w_j, m.v_j, dt, v_i)
    return jnp.min(values(table, nxt), axis=-1)


@functools.partial(jax.jit, static_argnames=("pursuer", "dt", "commands", "evader_levels"))
def pursuer_command_worst_values(
    table: ValueTable,
    x: Array,
    pursuer: RobotProfile,
    dt: float,
    commands: tuple[tuple[float, float], ...],
    evader_levels: tuple[float, ...] = OPPONENT_LEVELS,
) -> Array:
    """``[..., K]``, the pursuer's side of :func:`command_worst_values`: for each candidate
    command ``(v_max * s, w_max * w) = commands[k]`` of robot j, the table's pursuer (at
    relative state ``x`` = x_ij in the evader i's frame), the smallest V one step ahead over
    the evader's turns ``w_max * evader_levels`` at its v_max (exact arcs): the command of j
    that keeps the pair safest whatever i does. A slower robot drives it to help the faster
    one keep their pair apart (:mod:`lrcam.shield.team`)."""
    m = table.meta
    if not (math.isclose(pursuer.v_max, m.v_j, rel_tol=1e-9)
            and math.isclose(pursuer.w_max, m.w_j, rel_tol=1e-9)):
        raise ValueError(f"profile {pursuer.name!r} (v_max={pursuer.v_max}, w_max="
                         f"{pursuer.w_max}) is not the value table's pursuer (v_max={m.v_j}, "
                         f"w_max={m.w_j})")
    c = jnp.asarray(commands, jnp.float32)
    v_j = c[:, 0, None] * pursuer.v_max
    w_j = c[:, 1, None] * pursuer.w_max
    w_i = jnp.asarray(evader_levels, jnp.float32)[None, :] * m.w_max
    nxt = relative_step(jnp.asarray(x)[..., None, None, :], w_i, w_j, v_j, dt, m.v_max)
    return jnp.min(values(table, nxt), axis=-1)


@functools.partial(jax.jit, static_argnames=("profile", "dt", "levels"))
def avoid_turn(
    table: ValueTable,
    x: Array,
    profile: RobotProfile,
    dt: float = DT_S,
    levels: tuple[float, ...] = TURN_LEVELS,
) -> Array:
    """Agent i's avoidance turn rate ``[...]``: the candidate with the best one-step worst case."""
    worst = one_step_worst_values(table, x, profile, dt, levels)
    best = jnp.argmax(worst, axis=-1)  # first maximum: ties go to the earlier level
    return jnp.asarray(levels, jnp.float32)[best] * profile.w_max


@functools.partial(jax.jit, static_argnames=("dt", "levels"))
def drops(
    table: ValueTable, x: Array, dt: float, levels: tuple[float, ...]
) -> tuple[Array, Array]:
    """(V(x), its largest drop over one period of dt) for states x [S, 3], each robot's turn
    rates over ``levels`` times its own w_max (the table's evader and pursuer), at its v_max."""
    m = table.meta
    w_i = jnp.asarray(levels, jnp.float32) * m.w_max
    w_j = jnp.asarray(levels, jnp.float32) * m.w_j
    nxt = relative_step(x[..., None, None, :], w_i[:, None], w_j[None, :], m.v_j, dt, m.v_max)
    v0 = values(table, x)
    return v0, jnp.max(v0[..., None, None] - values(table, nxt), axis=(-1, -2))


def max_one_step_drop(
    table: ValueTable,
    profile: RobotProfile,
    dt: float = DT_S,
    levels: tuple[float, ...] = DROP_LEVELS,
) -> float:
    """Largest V(x) - V(x') over one period, measured over the grid.

    States: every grid node and every cell centre (the interpolant's gradient is largest between
    nodes) with V(x) >= 0 (inside the tube a drop no longer matters). Controls: both robots' turn
    rates over ``levels`` times their own w_max, at their v_max, exact arcs (``profile`` is
    agent i's, the table's evader; j's limits are the table's). One theta slice per call, so
    memory stays small and the shapes stay fixed (one compile). About 2 s for a 101^3 table.
    """
    _check_profile(table, profile)
    meta = table.meta
    cx, cy, ct = meta.coordinate_vectors()
    hx, hy, ht = meta.spacing
    worst = 0.0
    for offset in (0.0, 0.5):
        gx = cx[:-1] + offset * hx if offset else cx
        gy = cy[:-1] + offset * hy if offset else cy
        xs = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
        for th in ct + offset * ht:
            x = jnp.asarray(np.concatenate([xs, np.full((len(xs), 1), th)], axis=1), jnp.float32)
            v0, drop = drops(table, x, dt, levels)
            worst = max(worst, float(jnp.max(jnp.where(v0 >= 0, drop, 0.0))))
    return worst


_EPS_CACHE: dict[tuple[TableMeta, float], float] = {}


def filter_eps(table: ValueTable, profile: RobotProfile, dt: float = DT_S) -> float:
    """eps for control period dt: the stored ``table.eps`` at ``table.meta.eps_dt``, else measured
    with :func:`max_one_step_drop` (and remembered per table and dt)."""
    if math.isclose(dt, table.meta.eps_dt, rel_tol=1e-9):
        return table.meta.eps
    key = (table.meta, float(dt))
    if key not in _EPS_CACHE:
        _EPS_CACHE[key] = eps_from_drop(max_one_step_drop(table, profile, dt))
    return _EPS_CACHE[key]


def _check_profile(table: ValueTable, profile: RobotProfile) -> None:
    meta = table.meta
    if not (
        math.isclose(profile.v_max, meta.v_max, rel_tol=1e-9)
        and math.isclose(profile.w_max, meta.w_max, rel_tol=1e-9)
    ):
        raise ValueError(
            f"profile {profile.name!r} (v_max={profile.v_max}, w_max={profile.w_max}) does not "
            f"match the value table (v_max={meta.v_max}, w_max={meta.w_max})"
        )


def eps_from_drop(max_drop: float) -> float:
    """The filter margin for a measured largest one-step drop: the drop rounded up to 1 mm.

    The rounding only makes eps a readable number; the argument for the margin (docs/hj.md)
    needs eps >= max_drop and nothing more.
    """
    return math.ceil(max_drop * 1000.0 - 1e-9) / 1000.0
