"""The planner's paths from its cost-to-go (:mod:`lrcam.planner`, steps 3): steepest descent
pulled taut, corners dropped where their neighbours see each other, and corners placed where the
true shortest path wraps an obstacle (a wall end, a polygon vertex, a pillar). Every change is
kept only where each segment still keeps the clearance (``gap``: the exact segment clearance).
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp
from jax import Array, lax

from lrcam.obstacles import cross2d as _cross

# The exact clearance of segments a -> b [..., 2] (the planner's view of the obstacles).
Gap = Callable[[Array, Array], Array]


def pull(u: Array, level: Array, seed: Array, conn: Array, first: Array, start: Array, goal: Array,
          reachable: Array, gap: Gap, clearance: Array, moves: tuple, h: float,
          wmax: int) -> tuple[Array, Array, Array]:
    """Steepest descent of u from the entry cell ``conn`` [K, 2] to a seed, pulled taut: of the
    points start, entry, cells, goal, one is kept as a waypoint where the segment from the last
    waypoint to the point after it would not keep the clearance; a waypoint that sees not even
    the next point (an end inside the clearance) goes on to it by a forced leg.
    (waypoints [K, W, 2], count [K], found [K])."""
    hw, k, ww = u.shape
    kk = jnp.arange(k)
    step = jnp.asarray([m[:2] for m in moves])
    # Each cell's steepest move (its Dijkstra parent), a running argmin; -1 at the seeds.
    pads = ((2, 2), (0, 0), (2, 2))
    padded = jnp.pad(u, pads, constant_values=jnp.inf)
    knights = jnp.pad(jnp.where(level > 1, u, jnp.inf), pads, constant_values=jnp.inf)
    best, parent = jnp.full_like(u, jnp.inf), jnp.full(u.shape, -1, jnp.int32)
    for i, (dy, dx, cost) in enumerate(moves):
        knight = abs(dy) + abs(dx) == 3
        val = (knights if knight else padded)[2 + dy:2 + dy + hw, :, 2 + dx:2 + dx + ww] + cost * h
        val = jnp.where(level > 1, val, jnp.inf) if knight else val
        parent, best = jnp.where(val < best, i, parent), jnp.minimum(best, val)
    parent = jnp.where(seed, -1, parent)

    def body(st: tuple) -> tuple:
        anchor, prev, cur, phase, wp, count, ok, it = st  # phase 0: at start, 1: cells, 2: done
        move = parent[cur[:, 0], kk, cur[:, 1]]
        to_goal = (phase == 1) & (move < 0)
        nxt_cell = jnp.where((phase == 0)[:, None], conn, cur + step[jnp.maximum(move, 0)])
        cell_xy = ((first + nxt_cell)[:, ::-1] * h).astype(jnp.float32)
        nxt = jnp.where(to_goal[:, None], goal, cell_xy)
        clear = gap(anchor, nxt) >= clearance
        take = clear | jnp.all(prev == anchor, axis=-1)  # go on to nxt (forced if not clear)
        active = phase < 2
        push = active & (~clear | to_goal)  # the waypoint: prev, or nxt when taken
        pt = jnp.where(take[:, None], nxt, prev)
        room = push & ((count < wmax - 1) | (to_goal & take))  # the last slot is the goal's
        wp = jnp.where(((jnp.arange(wmax) == count[:, None]) & room[:, None])[..., None],
                       pt[:, None, :], wp)
        anchor = jnp.where((active & ~clear)[:, None], pt, anchor)
        adv = active & take
        prev, cur = jnp.where(adv[:, None], nxt, prev), jnp.where(adv[:, None], nxt_cell, cur)
        fail = push & ~room
        phase = jnp.where(fail | (adv & to_goal), 2, jnp.where(adv, 1, phase))
        return anchor, prev, cur, phase, wp, count + room, ok & ~fail, it + 1

    cap = hw * ww + 2 * wmax + 4
    init = (start, start, conn, jnp.where(reachable, 0, 2), jnp.zeros((k, wmax, 2), jnp.float32),
            jnp.zeros(k, jnp.int32), reachable, jnp.asarray(0))
    out = lax.while_loop(lambda st: jnp.any(st[3] < 2) & (st[7] < cap), body, init)
    return out[4], out[5], out[6] & (out[3] == 2)


def drop(wp: Array, count: Array, ok: Array, start: Array, gap: Gap,
          clearance: Array) -> tuple[Array, Array]:
    """The pulled path [K, W, 2] (``count`` [K] waypoints) without the corners whose neighbours
    see each other (the pull keeps the last point it saw, not the farthest): the even corners,
    then the odd ones, so that no two neighbours go at once. (waypoints, count)."""
    k, wmax, _ = wp.shape
    for parity in (0, 1):
        before = jnp.concatenate([start[:, None], wp[:, :-1]], axis=1)
        after = jnp.concatenate([wp[:, 1:], wp[:, -1:]], axis=1)
        slot = jnp.arange(wmax)
        drop = (ok[:, None] & (slot < (count - 1)[:, None]) & (slot % 2 == parity)
                & (gap(before, after) >= clearance))
        to = jnp.where(drop, wmax, jnp.cumsum(~drop, axis=1) - 1)  # wmax: nowhere
        wp = jnp.zeros_like(wp).at[jnp.arange(k)[:, None], to].set(wp, mode="drop")
        count = count - jnp.sum(drop, axis=1)
    return wp, count


def taut(wp: Array, corner: Array, start: Array, gap: Gap, pivots, clearance: Array,
          h: float) -> Array:
    """The taut path through the pulled one's pivots. Each corner (mask [K, W]) wraps its
    pivot (nearest wall end, polygon vertex or pillar: a disc of radius rho, the clearance or a
    pillar's radius + clearance) on the side it turns to; a run of corners round one disc is
    placed by :func:`_circumscribe`. Corners at segments that would not keep the clearance are
    pinned where they are (a disc of radius 0) and the rest placed again (4 rounds); the result
    is kept if every segment keeps the clearance and the path is shorter."""
    pts = jnp.concatenate([start[:, None], wp], axis=1)  # nodes [K, W + 1]: start, waypoints
    node = jnp.concatenate([jnp.zeros_like(corner[:, :1]), corner], axis=1)
    nxt = jnp.concatenate([pts[:, 1:], pts[:, -1:]], axis=1)
    prev = jnp.concatenate([pts[:, :1], pts[:, :-1]], axis=1)
    turn = jnp.sign(_cross(pts - prev, nxt - pts))
    piv, rho, has = pivots(pts)
    free = node & has & (turn != 0) & (jnp.linalg.norm(pts - piv, axis=-1) <= rho + 4 * h)

    def spread(bad: Array) -> Array:  # nodes at either end of a bad segment (j: node j -> j + 1)
        return jnp.pad(bad, ((0, 0), (0, 1))) | jnp.pad(bad, ((0, 0), (1, 0)))

    def again(_: Array, c: tuple[Array, Array, Array]) -> tuple[Array, Array, Array]:
        pinned = c[0] | spread(c[2])
        new, fine = _circumscribe(pts, jnp.where(pinned[..., None], pts, piv),
                                  jnp.where(pinned, 0.0, rho + 3e-3 * h), turn, pinned)
        moved = jnp.any(new != pts, axis=-1)
        seg_ok = gap(new[:, :-1], new[:, 1:]) >= clearance
        bad = (~seg_ok & (moved[:, :-1] | moved[:, 1:])) | ~(fine[:, :-1] & fine[:, 1:])
        return pinned, new, bad

    _, new, bad = lax.fori_loop(0, 4, again, (~free, pts, jnp.zeros_like(free[:, 1:])))
    keep = ~jnp.any(bad, axis=1) & (_polyline(new) < _polyline(pts))
    return jnp.where(keep[:, None, None], new[:, 1:], wp)


def _circumscribe(pts: Array, centre: Array, radius: Array, turn: Array,
                  pinned: Array) -> tuple[Array, Array]:
    """Nodes [K, M, 2] placed round their discs (centre, radius [K, M], turn +1 left / -1
    right; consecutive unpinned nodes on one disc form a run): a run on the polygon that
    circumscribes, in equal angles, the arc between the tangents joining its disc to the discs
    before and after it. Also whether each placement is sound (tangents exist, steps < 120 deg)."""
    k, m = radius.shape
    idx, kk = jnp.arange(m), jnp.arange(k)[:, None]
    d = jnp.where(turn == 0, 1.0, turn)
    same = (~pinned & jnp.roll(~pinned, 1, 1) & (idx > 0) & (radius == jnp.roll(radius, 1, 1))
            & jnp.all(centre == jnp.roll(centre, 1, 1), -1) & (d == jnp.roll(d, 1, 1)))
    ends = jnp.concatenate([~same[:, 1:], jnp.ones_like(same[:, :1])], axis=1)
    before = idx[None, :] <= idx[:, None]  # [node, j]: j <= node; each node's run's first, last
    first = jnp.max(jnp.where(before & ~same[:, None, :], idx, 0), axis=-1)
    last = jnp.min(jnp.where(before.T & ends[:, None, :], idx, m - 1), axis=-1)
    # Tangent from disc j to disc j + 1: travel direction u = their centre line turned by
    # -asin(sine), left normal n; a disc on the left (d = +1) is r n left of its tangent point.
    c1, c2, r1, r2, d1, d2 = (centre[:, :-1], centre[:, 1:], radius[:, :-1], radius[:, 1:],
                              d[:, :-1], d[:, 1:])
    dist = jnp.maximum(jnp.linalg.norm(c2 - c1, axis=-1), 1e-12)
    ux, uy = jnp.moveaxis((c2 - c1) / dist[..., None], -1, 0)
    sine = (d2 * r2 - d1 * r1) / dist
    cosine = jnp.sqrt(jnp.maximum(1.0 - sine * sine, 0.0))
    n = jnp.stack([ux * sine - uy * cosine, ux * cosine + uy * sine], -1)
    exit_pt, entry_pt = c1 - (d1 * r1)[..., None] * n, c2 - (d2 * r2)[..., None] * n
    tangent_ok = (jnp.abs(sine) < 1.0) | ((r1 == 0) & (r2 == 0))
    into, out_of = jnp.maximum(first - 1, 0), jnp.minimum(last, m - 2)
    e = jnp.where((first > 0)[..., None], entry_pt[kk, into], pts) - centre
    x = jnp.where((last < m - 1)[..., None], exit_pt[kk, out_of], pts) - centre
    arc = d * jnp.arctan2(_cross(e, x), jnp.sum(e * x, -1))
    step = jnp.where(arc < 0, arc + 2 * jnp.pi, arc) / (last - first + 1)
    th = d * (idx - first + 0.5) * step  # from the entry point, round the centre
    c, s = jnp.cos(th), jnp.sin(th)
    rot = jnp.stack([e[..., 0] * c - e[..., 1] * s, e[..., 0] * s + e[..., 1] * c], -1)
    scale = radius / jnp.maximum(jnp.linalg.norm(e, axis=-1), 1e-12) / jnp.cos(0.5 * step)
    sound = ((step < 2 * jnp.pi / 3) & (tangent_ok[kk, into] | (first == 0))
             & (tangent_ok[kk, out_of] | (last == m - 1)))
    pos = centre + scale[..., None] * rot
    return jnp.where((radius > 0)[..., None], pos, pts), sound | (radius == 0)


def _polyline(pts: Array) -> Array:
    return jnp.sum(jnp.linalg.norm(jnp.diff(pts, axis=1), axis=-1), axis=1)


def pivot_points(segments: Array, circles: Array, clearance: Array,
                  p: Array) -> tuple[Array, Array, Array]:
    """For points p [K, M, 2] of robots with features [K, S, 4], [K, C, 3]: the nearest thing a
    path can wrap (a segment's end, or a pillar by its surface), the radius to wrap it at (the
    clearance, or the pillar's radius + clearance), and whether there is any."""
    centre = jnp.concatenate([segments[..., :2], segments[..., 2:], circles[..., :2]], axis=1)
    radius = jnp.concatenate([jnp.zeros((segments.shape[0], 2 * segments.shape[1])),
                              circles[..., 2]], axis=1)
    if centre.shape[1] == 0:
        return p, jnp.zeros(p.shape[:2]), jnp.zeros(p.shape[:2], bool)
    dist = jnp.linalg.norm(p[:, :, None] - centre[:, None], axis=-1) - radius[:, None]
    best = jnp.argmin(dist, axis=2)  # [K, M]
    kk = jnp.arange(p.shape[0])[:, None]
    return centre[kk, best], radius[kk, best] + clearance, jnp.ones(p.shape[:2], bool)
