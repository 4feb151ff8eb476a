"""What the HJ baselines share: pairwise values V_ij for the whole batch, the most critical
neighbour, and the one-step avoidance turn against it.

Conventions: V_ij = V(x_ij), x_ij = robot j as robot i sees it (its own true pose, j's noisy
observed pose; see :func:`lrcam.env.observe`). Pairs with robots that are not in the arena
(padding, robots that left after reaching their goal) and the diagonal get V = +inf. Stationary
robots (frozen, collided, arrived) are still treated as players of the game, which assumes they
move at v_max with the worst turn: conservative, and the only model the one table offers. LR-CAM's
shield can take them as obstacles instead (:func:`shield`, ``static``), and its gate skips parked
robots (:mod:`lrcam.policies.lrcam`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import env
from lrcam import reachability as hj
from lrcam.config import SimConfig
from lrcam.dynamics import unicycle_step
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


# Stationary neighbours as obstacles: the margin on the distance one step ahead, in standard
# deviations of the observed position's noise (SimConfig.pos_noise): 4 sigma leaves a chance of
# about 3e-5 per step at the boundary that the true distance is below d. Never less than one
# period's travel at v_max (noise-free poses, as the control-step API has: a pose one period
# old still clears d).
STATIC_MARGIN_SIGMAS = 4.0


def static_bound(sim: SimConfig) -> float:
    """The distance the static shield keeps from stationary robots [m]: d plus the margin."""
    p = sim.profile
    return sim.danger_radius + max(STATIC_MARGIN_SIGMAS * sim.pos_noise, p.v_max * sim.dt)


def shield(sim: SimConfig, spec: EpisodeSpec, state: EnvState, table: hj.ValueTable,
           eps: Array | float, command: Array, active: Array,
           commands: Commands = hj.STOP_COMMANDS, static: bool = False) -> tuple[Array, Array]:
    """The HJ shield behind a learned layer: ``(command [B, N, 2], guard [B, N])``. Wherever
    ``active`` and min_j V_ij <= eps it drives the candidate of ``commands`` (a rule of
    :data:`SHIELD_RULES`) with the best one-step worst-case V against the most critical
    neighbour (:func:`lrcam.reachability.command_worst_values`; ties: the earlier), else
    ``command`` unchanged. One home for ``lrcam-shield`` and shielded training (docs/lrcam.md,
    "Training behind the shield").

    ``static``: neighbours that will not move again (:func:`lrcam.env.stationary`) are obstacles,
    not players: the air3d test covers the others, and against the stationary ones the shield
    acts only when ``command`` would end the step within d + margin of one
    (:func:`static_bound`), or would go into a gap between two of them that is narrower than
    twice that (:func:`_wall_margin`). No candidate it drives ends there (where all would, it
    stops); among the others it drives, under the mover's guard, the best against the mover,
    else the one closest to ``command`` (:func:`_stop_away`) that keeps the mover's test too
    (docs/lrcam.md, "Stationary neighbours"). ``static`` needs a rule with stops."""
    if static:
        return _shield_static(sim, spec, state, table, eps, command, active, commands)
    x, v = pair_states(sim, spec, state, table)
    _, v_min, x_j = most_critical(x, v)
    guard = (v_min <= eps) & active
    worst = hj.command_worst_values(table, x_j, sim.profile, sim.dt, commands)  # [B, N, K]
    c = jnp.asarray(commands, jnp.float32)[jnp.argmax(worst, axis=-1)]
    safe = c * jnp.asarray([sim.profile.v_max, sim.profile.w_max], jnp.float32)
    return jnp.where(guard[..., None], safe, command), guard


def _shield_static(sim: SimConfig, spec: EpisodeSpec, state: EnvState, table: hj.ValueTable,
                   eps: Array | float, command: Array, active: Array, commands: Commands
                   ) -> tuple[Array, Array]:
    """:func:`shield` with ``static``."""
    nb = env.neighbours(sim, spec, state)
    still = env.stationary(state.status, spec)[:, None, :] & nb.mask  # [B, N, N]
    v = jnp.where(nb.mask & ~still, hj.values(table, nb.x), INF)  # the movers'
    _, v_min, x_j = most_critical(nb.x, v)
    guard_m = v_min <= eps
    worst = hj.command_worst_values(table, x_j, sim.profile, sim.dt, commands)  # [B, N, K]
    c = jnp.asarray(commands, jnp.float32)
    scale = jnp.asarray([sim.profile.v_max, sim.profile.w_max], jnp.float32)
    mover = jnp.where(jnp.isfinite(v_min)[..., None], worst - eps, INF)  # [B, N, K]
    k = jnp.argmin(jnp.where(still, nb.dist, INF), axis=-1)
    x_s = jnp.take_along_axis(nb.x, k[..., None, None], axis=-2)[..., 0, :]  # nearest [B, N, 3]
    bound = static_bound(sim)
    # Where each candidate and ``command`` end the step [B, N, K + 1, 2], in the robot's frame;
    # their margin to the closest stationary neighbour, and to the walls between them.
    ends = jnp.concatenate([jnp.broadcast_to(_end(sim, c[:, 0] * scale[0], c[:, 1] * scale[1]),
                                             command.shape[:-1] + c.shape),
                            _end(sim, command[..., 0], command[..., 1])[..., None, :]], axis=-2)
    disc = jnp.hypot(nb.x[..., None, :, 0] - ends[..., :, None, 0],
                     nb.x[..., None, :, 1] - ends[..., :, None, 1])  # [B, N, K + 1, N]
    margin = jnp.minimum(jnp.min(jnp.where(still[..., None, :], disc, INF), axis=-1) - bound,
                         _wall_margin(nb, still, bound, ends))
    obstacle, guard_s = margin[..., :-1], margin[..., -1] < 0
    # Hard: no candidate may end within d + margin of a stationary robot (where every one
    # would, inside it already or by the noise, the stops: a stop never brings one closer).
    # The mover's guard: the best worst case among those, ties as the rule lists them (a stop
    # that turns away from the obstacle first); else the least detour among those that also
    # keep the mover's test.
    clear = obstacle >= 0
    stop, away = _stop_away(c, x_s)
    clear = jnp.where(jnp.any(clear, axis=-1, keepdims=True), clear, stop)
    ok = clear & (mover >= 0)
    m = jnp.where(clear, mover, -INF)
    best = m >= jnp.max(m, axis=-1, keepdims=True) - 1e-6
    order = jnp.arange(len(commands)) + len(commands) * (stop & ~away)
    detour = jnp.sum(jnp.abs(c * scale - command[..., None, :]) / scale, axis=-1) + (
        2.0 * stop + 2.0 * (stop & ~away))
    allowed = jnp.where(guard_m[..., None], best,
                        jnp.where(jnp.any(ok, axis=-1, keepdims=True), ok, clear))
    cost = jnp.where(guard_m[..., None], order, detour)
    pick = jnp.argmin(jnp.where(allowed, cost, INF), axis=-1)
    guard = (guard_m | guard_s) & active
    return jnp.where(guard[..., None], c[pick] * scale, command), guard


def _stop_away(c: Array, x_s: Array) -> tuple[Array, Array]:
    """Which candidates [K] stop, and which turn away from the obstacle at x_s [B, N, 3]
    ([B, N, K]; straight ahead counts as on the left, so a robot facing it turns right). The
    detour adds 2 for a stop and 2 more for one that does not turn away: moving candidates
    first, so the robot slides along the obstacle, and a stop turns it towards the way round
    instead of waiting in front of it for ever."""
    side = jnp.where(x_s[..., 1] >= 0, 1.0, -1.0)[..., None]  # the obstacle's side: left > 0
    return c[:, 0] == 0, c[:, 1] * side < 0


# Walls: the gaps the static shield closes are looked for among this many of a robot's nearest
# stationary neighbours (their pairs: 6 segments).
WALL_NEIGHBOURS = 4


def _end(sim: SimConfig, v: Array, w: Array) -> Array:
    """Where a robot at the origin of its own frame ends one period of (v, w) [..., 2]."""
    return unicycle_step(jnp.zeros(jnp.shape(v) + (3,)), v, w, sim.dt)[..., :2]


def _wall_margin(nb: env.Neighbours, still: Array, bound: float, ends: Array) -> Array:
    """Margin [B, N, E] of the end points ``ends`` [B, N, E, 2] to the walls: the segments
    between two of a robot's :data:`WALL_NEIGHBOURS` nearest stationary neighbours whose centres
    are less than 2 ``bound`` apart, a gap the disc test would never let it through. An end
    point clears a wall when it is at least ``bound`` from it, or no closer than the robot is
    now (a robot already inside, when the wall formed round it, may leave but not go in
    deeper); +inf without walls. Closing the gaps keeps robots out of the pockets between
    stationary robots, where the goal's pull and the disc test hold them for ever
    (docs/lrcam.md, "Stationary neighbours")."""
    m = min(WALL_NEIGHBOURS, nb.dist.shape[-1] - 1)
    if m < 2:
        return jnp.full(ends.shape[:-1], INF)
    near, idx = jax.lax.top_k(-jnp.where(still, nb.dist, INF), m)  # [B, N, m]
    p = jnp.take_along_axis(nb.x[..., :2], idx[..., None], axis=-2)  # [B, N, m, 2]
    a, b = np.triu_indices(m, 1)
    start, stop = p[..., a, :], p[..., b, :]  # [B, N, W, 2]
    wall = (jnp.isfinite(near[..., a]) & jnp.isfinite(near[..., b])
            & (jnp.hypot(*jnp.moveaxis(stop - start, -1, 0)) < 2 * bound))
    now = _segment_distance(jnp.zeros(2), start, stop)  # [B, N, W]
    after = _segment_distance(ends[..., None, :], start[..., None, :, :], stop[..., None, :, :])
    clear = after - jnp.minimum(bound, now)[..., None, :] + 1e-6  # [B, N, E, W]
    return jnp.min(jnp.where(wall[..., None, :], clear, INF), axis=-1)


def _segment_distance(x: Array, start: Array, stop: Array) -> Array:
    """Distance of points x [..., 2] to the segments start-stop [..., 2]."""
    d = stop - start
    t = jnp.clip(jnp.sum((x - start) * d, axis=-1) / jnp.maximum(jnp.sum(d * d, axis=-1), 1e-12),
                 0.0, 1.0)
    r = x - start - t[..., None] * d
    return jnp.hypot(r[..., 0], r[..., 1])
