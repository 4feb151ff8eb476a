"""The shield with stationary neighbours as obstacles, not air3d players (``ShieldConfig``'s
``static_obstacles``): the air3d test covers the robots that move, and against the stationary
ones (parked, frozen, wrecks: :func:`lrcam.env.stationary`) the shield acts only when the
command would end the step within d + margin of one (:func:`static_bound`), would go into a
gap between two of them narrower than twice that (:func:`_wall_margin`), or would not keep
clear of the scene's obstacles (:mod:`lrcam.shield.scene`). No candidate it drives
ends there (where all would, it stops); among the others it drives, under the mover's guard,
the best against the mover, else the one closest to the command (:func:`_stop_away`) that keeps
the mover's test too (docs/lrcam.md, "The shield"). It needs a rule with stops.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import env, robots
from lrcam.compaction import compacted
from lrcam.config import SimConfig
from lrcam.dynamics import relative_state, unicycle_step
from lrcam.env import EnvState
from lrcam.scenarios.base import EpisodeSpec
from lrcam.shield.air3d import Commands
from lrcam.shield.frame import INF, most_critical
from lrcam.shield.scene import can_stop, candidates, nearest_side, scene_margins
from lrcam.shield.team import (
    Tables,
    critical_kinds,
    robot_scale,
    slot_values,
    worst_values,
)
from lrcam.shield.unseen import critical_margin, lowered

# Stationary neighbours as obstacles: the margin on the distance one step ahead, in standard
# deviations of the observed position's noise (SimConfig.pos_noise): 4 sigma leaves a chance of
# about 3e-5 per step at the boundary that the true distance is below d. Never less than one
# period's travel at v_max (noise-free poses, as the control-step API has: a pose one period
# old still clears d).
STATIC_MARGIN_SIGMAS = 4.0


def static_bound(sim: SimConfig) -> float:
    """The distance the static shield keeps from stationary robots [m]: d plus the margin (a
    team of mixed models: its largest d and v_max)."""
    return sim.danger_radius + max(STATIC_MARGIN_SIGMAS * sim.pos_noise,
                                   robots.largest(sim)[0] * sim.dt)


def shield_static(sim: SimConfig, spec: EpisodeSpec, state: EnvState, table: Tables,
                  eps: Array | float, command: Array, active: Array, commands: Commands,
                  holding: Array | None = None, unseen: Array | None = None
                  ) -> tuple[Array, Array]:
    """``(command [B, N, 2], guard [B, N])`` of the static shield (module docstring); robots
    ``holding`` [B, N] (the standoff tie-break's, :mod:`lrcam.shield.standoff`) are stationary
    too. In a fleet (beyond the all-pairs teams) the candidates are weighed only for the robots
    that can need the shield (:func:`_may_act`), the others keep their command: the same
    result. A team of mixed models (its :class:`~lrcam.shield.team.TeamTables`): each mover
    on its pair's table, each robot's candidates at its own limits, and the largest pair's d in
    the bound kept from stationary robots (conservative for the smaller pairs), and against the
    scene's obstacles each robot as a team of its own model (:mod:`lrcam.shield.scene`).
    ``unseen`` [B, N]: each robot's pairs as a mover taken that much lower
    (:mod:`lrcam.shield.unseen`)."""
    nb = env.neighbours(sim, spec, state)
    stationary = env.stationary(state.status, spec)
    if holding is not None:
        stationary = stationary | (holding & env.in_arena(state.status, spec))
    still = nb.gather(stationary) & nb.mask  # [B, N, M]
    v = jnp.where(nb.mask & ~still, slot_values(table, nb.x, nb.robot), INF)  # the movers'
    v, lower = lowered(v, nb, unseen)
    j, v_min, x_j = most_critical(nb.x, v)
    m_j = jnp.broadcast_to(critical_margin(lower, j), v_min.shape + (1,))  # [B, N, 1]
    kind_i, kind_j = critical_kinds(table, nb.robot, j)
    scale = robot_scale(sim, v.shape[1])
    bound = static_bound(sim)
    scene = scene_margins(sim, spec, state.pose, candidates(sim, commands, command),
                          circling=not can_stop(commands))
    wall = nearest_side(spec, state.pose)
    if nb.robot.shape[-1] == nb.robot.shape[-2]:  # every pair: every robot, as always
        x_s = _or_wall(sim, _nearest_still(nb, still), jnp.min(jnp.where(still, nb.dist, INF),
                                                                axis=-1), *wall)
        worst = worst_values(sim, table, x_j, kind_i, kind_j, commands) - m_j
        return _decide(sim, worst, eps, commands, bound, scale, v_min, nb.x, nb.dist, still,
                       x_s, command, active, scene)
    # A fleet: the robots that may need the shield, each against every stationary robot for
    # the tie-break (as with every pair), and against its slots for the rest.
    b, n = active.shape
    e, i = jnp.meshgrid(jnp.arange(b), jnp.arange(n), indexing="ij")
    seen = env.observe(sim, state)
    rows = (v_min, x_j, nb.x, nb.dist, still, command, active, e, i, scene, kind_i, kind_j,
            jnp.broadcast_to(scale, (b, n, 2)), m_j, *wall)

    def decide(r: tuple[Array, ...]) -> tuple[Array, Array]:
        vm, xj, x, dist, st, cmd, act, ee, ii, sc, ki, kj, scl, mj, w_d, w_left = r
        x_s = _or_wall(sim, *_nearest_still_of(state.pose[ee, ii], seen[ee], stationary[ee],
                                               ii), w_d, w_left)
        worst = worst_values(sim, table, xj, ki, kj, commands) - mj
        return _decide(sim, worst, eps, commands, bound, scl, vm, x, dist, st, x_s, cmd, act,
                       sc)

    need = _may_act(sim, eps, bound, v_min, nb.dist, still, active) | (scene[..., -1] < 0)
    flat = tuple(a.reshape(b * n, *a.shape[2:]) for a in rows)
    cmd, guard = compacted(decide, flat, need.reshape(b * n),
                           (command.reshape(b * n, 2), jnp.zeros(b * n, bool)))
    return cmd.reshape(command.shape), guard.reshape(active.shape)


def _may_act(sim: SimConfig, eps: Array | float, bound: float, v_min: Array, dist: Array,
             still: Array, active: Array) -> Array:
    """[B, N]: the robots whose guard can be set: the mover's test fails, or a stationary
    neighbour is near enough that a step's end (within v_max dt of the robot) can come within
    ``bound`` of it or of a wall from it (walls join stationary robots less than 2 ``bound``
    apart, so every point of one lies within ``bound`` of a robot of it)."""
    near = jnp.min(jnp.where(still, dist, INF), axis=-1) < (
        2 * bound + robots.largest(sim)[0] * sim.dt + 1e-3)
    return active & ((v_min <= eps) | near)


def _decide(sim: SimConfig, worst: Array, eps: Array | float, commands: Commands,
            bound: float, scale: Array, v_min: Array, x: Array, dist: Array, still: Array,
            x_s: Array, command: Array, active: Array, scene: Array) -> tuple[Array, Array]:
    """The shield's choice for robots [..., ] from their most critical mover (its V, and each
    candidate's one-step worst case against it ``worst`` [..., K]), their limits ``scale``
    (v_max, w_max) [..., 2] (or [2]), their slots (x, dist, which are stationary), the nearest
    stationary x_s, the command and the margins of the candidates and the command to the
    scene's obstacles ``scene`` [..., K + 1] (:func:`lrcam.shield.scene.scene_margins`)."""
    guard_m = v_min <= eps
    c = jnp.asarray(commands, jnp.float32)
    cand = c * scale[..., None, :]  # [..., K, 2] (or [K, 2]): each robot's own commands
    mover = jnp.where(jnp.isfinite(v_min)[..., None], worst - eps, INF)  # [..., K]
    # Where each candidate and ``command`` end the step [..., K + 1, 2], in the robot's frame;
    # their margin to the closest stationary neighbour, and to the walls between them.
    ends = jnp.concatenate([jnp.broadcast_to(_end(sim, cand[..., 0], cand[..., 1]),
                                             command.shape[:-1] + c.shape),
                            _end(sim, command[..., 0], command[..., 1])[..., None, :]], axis=-2)
    disc = jnp.hypot(x[..., None, :, 0] - ends[..., :, None, 0],
                     x[..., None, :, 1] - ends[..., :, None, 1])  # [..., K + 1, M]
    # A robot already within the bound of one (a neighbour that stopped beside it) may leave:
    # an end clears it when it gains half a step's travel on the distance now.
    own_v = scale[..., 0, None] if sim.mixed_models else sim.profile.v_max
    need = jnp.minimum(bound, dist + own_v * sim.dt / 2)[..., None, :]
    margin = jnp.minimum(jnp.min(jnp.where(still[..., None, :], disc - need, INF), axis=-1),
                         jnp.minimum(_wall_margin(x, dist, still, bound, ends), scene))
    obstacle, guard_s = margin[..., :-1], margin[..., -1] < 0
    # Hard: no candidate may end within d + margin of a stationary robot, or closer than now
    # where it is inside that already (where every one would, the stops: a stop never brings
    # one closer).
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
    detour = jnp.sum(jnp.abs(cand - command[..., None, :]) / scale[..., None, :], axis=-1) + (
        2.0 * stop + 2.0 * (stop & ~away))
    allowed = jnp.where(guard_m[..., None], best,
                        jnp.where(jnp.any(ok, axis=-1, keepdims=True), ok, clear))
    cost = jnp.where(guard_m[..., None], order, detour)
    pick = jnp.argmin(jnp.where(allowed, cost, INF), axis=-1)
    guard = (guard_m | guard_s) & active
    return jnp.where(guard[..., None], c[pick] * scale, command), guard


def _nearest_still(nb: env.Neighbours, still: Array) -> Array:
    """The relative state [B, N, 3] of each robot's nearest stationary neighbour, which the
    stops' tie-break turns away from, with every pair (slot j = robot j); where a robot has
    none, robot 0's (the argmin of nothing is slot 0)."""
    k = jnp.argmin(jnp.where(still, nb.dist, INF), axis=-1)
    return jnp.take_along_axis(nb.x, k[..., None, None], axis=-2)[..., 0, :]


def _nearest_still_of(pose: Array, seen: Array, stationary: Array, me: Array
                      ) -> tuple[Array, Array]:
    """:func:`_nearest_still` for rows of a fleet, against every robot: ``pose`` [C, 3] (the
    rows' own), ``seen`` [C, N, 3] and ``stationary`` [C, N] (their episodes'), ``me`` [C]
    (their robot), and its distance [C] (+inf: none). The same distances and ties as with every
    pair, wherever the nearest stationary robot is: one row against N robots, for the few rows
    that need it."""
    x = relative_state(pose[:, None, :], seen)
    diff = pose[:, None, :2] - seen[..., :2]
    dist = jnp.sqrt(jnp.sum(diff * diff, axis=-1))
    other = jnp.arange(seen.shape[1])[None, :] != me[:, None]
    dist = jnp.where(stationary & other, dist, INF)
    k = jnp.argmin(dist, axis=-1)
    return jnp.take_along_axis(x, k[:, None, None], axis=-2)[:, 0, :], jnp.min(dist, axis=-1)


def _or_wall(sim: SimConfig, x_s: Array, dist_s: Array, dist_o: Array, left_o: Array) -> Array:
    """``x_s`` [..., 3], the nearest stationary robot (at ``dist_s``) the stops turn away from,
    with its side replaced by the side of what presses on the robot: the nearer on the shield's
    terms of that robot and the nearest obstacle (``dist_o``, ``left_o``: its distance and
    lateral coordinate in the robot's frame; margins d + margin and d/2), and the other too
    where a step at v_max could reach its margin. Both: the side of the sum of the two unit
    directions, so a robot pinned between a wall and a stationary robot turns away from both,
    to the gap between them. Turning away from the nearer alone turned it to face the other
    while its default turned it back, for ever: a parked robot a metre off faced it to a wall;
    a wall on its right and a holding robot behind-left (both within a step) faced it to the
    wall (measured in the doorway)."""
    m_s, m_o = dist_s - static_bound(sim), dist_o - sim.obstacle_radius
    reach = robots.largest(sim)[0] * sim.dt
    wall = m_o < m_s
    unit_s = jnp.where(jnp.isfinite(dist_s), x_s[..., 1] / jnp.maximum(dist_s, 1e-6),
                       x_s[..., 1])  # none stationary: robot 0's side, as before (no walls)
    lateral = (jnp.where(~wall | (m_s < reach), unit_s, 0.0)
               + jnp.where(wall | (m_o < reach), left_o / jnp.maximum(dist_o, 1e-6), 0.0))
    return x_s.at[..., 1].set(lateral)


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


def _wall_margin(x: Array, dist: Array, still: Array, bound: float, ends: Array) -> Array:
    """Margin [..., E] of the end points ``ends`` [..., E, 2] to the walls: the segments
    between two of a robot's :data:`WALL_NEIGHBOURS` nearest stationary neighbours whose centres
    are less than 2 ``bound`` apart, a gap the disc test would never let it through. An end
    point clears a wall when it is at least ``bound`` from it, or no closer than the robot is
    now (a robot already inside, when the wall formed round it, may leave but not go in
    deeper); +inf without walls. Closing the gaps keeps robots out of the pockets between
    stationary robots, where the goal's pull and the disc test hold them for ever
    (docs/lrcam.md, "Stationary neighbours")."""
    m = min(WALL_NEIGHBOURS, dist.shape[-1] - 1)
    if m < 2:
        return jnp.full(ends.shape[:-1], INF)
    near, idx = jax.lax.top_k(-jnp.where(still, dist, INF), m)  # [..., m]
    p = jnp.take_along_axis(x[..., :2], idx[..., None], axis=-2)  # [..., m, 2]
    a, b = np.triu_indices(m, 1)
    start, stop = p[..., a, :], p[..., b, :]  # [..., W, 2]
    wall = (jnp.isfinite(near[..., a]) & jnp.isfinite(near[..., b])
            & (jnp.hypot(*jnp.moveaxis(stop - start, -1, 0)) < 2 * bound))
    now = _segment_distance(jnp.zeros(2), start, stop)  # [..., W]
    after = _segment_distance(ends[..., None, :], start[..., None, :, :], stop[..., None, :, :])
    clear = after - jnp.minimum(bound, now)[..., None, :] + 1e-6  # [..., E, W]
    return jnp.min(jnp.where(wall[..., None, :], clear, INF), axis=-1)


def _segment_distance(x: Array, start: Array, stop: Array) -> Array:
    """Distance of points x [..., 2] to the segments start-stop [..., 2]."""
    d = stop - start
    t = jnp.clip(jnp.sum((x - start) * d, axis=-1) / jnp.maximum(jnp.sum(d * d, axis=-1), 1e-12),
                 0.0, 1.0)
    r = x - start - t[..., None] * d
    return jnp.hypot(r[..., 0], r[..., 1])
