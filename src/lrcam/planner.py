"""Global paths round static obstacles: the shortest path that keeps a clearance, planned once.

A ``goal`` robot in a scene with obstacles follows the path Nav2's global planner would give
it: the shortest whose every point stays at least ``clearance`` from every obstacle surface
(:mod:`lrcam.obstacles`), as waypoints for the ``path`` controller. Robots are not obstacles
here: with no safety layer they meet each other, never the walls. A robot whose straight line
keeps the clearance gets exactly ``[goal]``; the others, per robot:

1. *Free cells* of a lattice of spacing h (``cell_size``) anchored at the origin (cell (i, j)
   is the point (j h, i h)) over its episode's *box*: the obstacles and blocked robots' ends
   grown by clearance + margin (a shortest path stays in the convex hull of its ends and the
   grown obstacles). A move joins two cells whose centres' clearance is at least clearance +
   half its length (+ 0.2 % h): clearance is 1-Lipschitz, so the move keeps the clearance. A
   cell is *free* (for moves of one cell, straight or diagonal) at delta = h / sqrt(2), and
   free for the knight moves of 16 connections too at sqrt(5) h / 2.
2. *Cost-to-go* from the goal: Dijkstra on the 16-connected lattice (moves (1, 0), (1, 1),
   (1, 2) and their symmetries, exact lengths; 8 optional), computed as Gauss-Seidel sweeps: a
   ``lax.scan`` down the rows takes every downward move from the rows already updated, then
   up, then the same along the columns, until a cycle changes nothing (``lax.while_loop``). A
   sweep settles every path monotone in its direction, so a few cycles do what a wavefront
   (Jacobi) iteration does in one step per cell of the path; the result is the lattice's exact
   shortest (float) path sum, whatever the order of updates.
3. *Path*: steepest descent from the start, pulled taut on the way (a point is kept while the
   segment to it from the last waypoint keeps the clearance, checked exactly: segment-segment
   and segment-disc distances), less the corners whose neighbours see each other. Then the
   corners go where the true shortest path has them: each wraps a *pivot* (a wall end,
   polygon vertex or pillar, grown by the clearance), and a run of corners round one pivot is
   placed on the polygon circumscribing the arc between the common tangents to its
   neighbours (:func:`_taut`), kept only if it keeps the clearance. So the lattice only
   chooses the way round the obstacles (its paths are at most 2.7 % longer than straight;
   8 connections: 8.2 %) and the length is the tangent polygon's, about 1 % above the
   shortest path with arcs (the fewer corners round an arc, the more).

An end inside the clearance (outside the obstacle) connects to the free cells within delta of
it (the same argument), or else by a straight leg to the nearest free cell: that leg (only) may
come closer than the clearance. ``found`` is False where no lattice path joins the ends or the
path needs more than ``max_waypoints``; the robot then gets ``[goal]``.

Cost: a first round plans each robot on a square *window* round its own ends (their box grown
by clearance + ``window``, a power of two of cells); a window's path is kept where no path that
leaves the window can be shorter (:func:`_exit_bound`), the others are planned again on their
episode's whole box. Robots go through in chunks of at most ``memory_cells`` cells, from a host
loop (one compiled program per window shape, whatever the number of robots). Windows and boxes
depend on each episode's own data, so an episode plans the same alone as in a batch.
:func:`plan_paths` is a host function (shapes come from the data), run once per batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax

from lrcam.checks import int_in, non_negative_float, positive_float, positive_int, positive_or_inf
from lrcam.obstacles import FAR_M, Obstacles, segment_gap
from lrcam.planner_path import drop, pivot_points, pull, taut

# The largest cost field of one robot [cells]: 16.7 M (200 m x 200 m at 5 cm, ~0.4 GB to solve).
MAX_FIELD_CELLS = 1 << 24
# Passes of the taut placement (each sees where the last one put the neighbours).
_TAUT_PASSES = 2


@dataclass(frozen=True)
class PlannerSettings:
    """Attributes:
    cell_size: lattice spacing h [m]; a passage narrower than 2 clearance + 1.4 h to 2.4 h (by
        how it lies on the lattice) is closed.
    max_waypoints: W, waypoints per path (the goal included); a path needing more is not found.
    margin: the lattice reaches this far beyond the obstacles and ends grown by the clearance [m].
    window: first-round window round a robot's start and goal, beyond the clearance [m]; inf:
        plan every robot on its episode's whole box at once.
    connectivity: lattice moves, 8 or 16.
    memory_cells: cost-field cells solved at once (about 35 bytes each at the peak).
    """

    cell_size: float = 0.05
    max_waypoints: int = 16
    margin: float = 0.1
    window: float = 1.0
    connectivity: int = 16
    memory_cells: int = 1 << 22

    def __post_init__(self) -> None:
        positive_float(self.cell_size, "cell_size")
        positive_int(self.max_waypoints, "max_waypoints")
        non_negative_float(self.margin, "margin")
        positive_or_inf(self.window, "window")
        if isinstance(self.connectivity, bool) or self.connectivity not in (8, 16):
            raise ValueError(f"connectivity must be 8 or 16, got {self.connectivity!r}")
        int_in(self.memory_cells, "memory_cells", 1)


class Plan(NamedTuple):
    """Planned paths, [B, N, ...].

    waypoints: [B, N, W, 2], the last real one the goal, padded by repeating it.
    length: [B, N] length of start -> waypoint 0 -> ... -> goal [m].
    found: [B, N] a path keeps the clearance (False: none does, or it needs more than W
        waypoints; the waypoints are then ``[goal]``, the straight line, and the caller decides).
    """

    waypoints: Array
    length: Array
    found: Array


def plan_paths(obs: Obstacles, start: Array, goal: Array, clearance: float,
               settings: PlannerSettings = PlannerSettings()) -> Plan:
    """Shortest paths from ``start`` [B, N, 2] to ``goal`` [B, N, 2] whose every point stays at
    least ``clearance`` [m] (> 0) from every obstacle (module docstring; ends inside the
    clearance excepted). A robot whose straight line keeps it, or whose start is its goal, gets
    exactly ``[goal]``. Host function: one-line ValueErrors for bad inputs."""
    s, g = _check_inputs(obs, start, goal, clearance)
    waypoints = np.repeat(g[:, :, None, :], settings.max_waypoints, axis=2)
    found = np.ones(s.shape[:2], bool)
    if obs.num_features:
        gap = np.asarray(_straight_gap(obs.segments, obs.circles, jnp.asarray(s), jnp.asarray(g)))
        e, n = np.nonzero((gap < clearance) & np.any(s != g, axis=-1))
        if len(e):
            wp, ok = _plan_blocked(obs, s[e, n], g[e, n], e, float(clearance), settings)
            waypoints[e, n] = np.where(ok[:, None, None], wp, waypoints[e, n])
            found[e, n] = ok
    return Plan(jnp.asarray(waypoints), jnp.asarray(_length(s, waypoints), jnp.float32),
                jnp.asarray(found))


def _straight_gap(segments: Array, circles: Array, start: Array, goal: Array) -> Array:
    return segment_gap(segments[:, None], circles[:, None], start, goal)


def _length(start: np.ndarray, waypoints: np.ndarray) -> np.ndarray:
    """Length [...] of start [..., 2] -> waypoints [..., W, 2]."""
    pts = np.concatenate([start[..., None, :], waypoints], axis=-2).astype(np.float64)
    return np.sum(np.linalg.norm(np.diff(pts, axis=-2), axis=-1), axis=-1)


def _check_inputs(obs: Obstacles, start: Array, goal: Array,
                  clearance: float) -> tuple[np.ndarray, np.ndarray]:
    s, g = np.asarray(start, np.float32), np.asarray(goal, np.float32)
    b = obs.segments.shape[0]
    if s.ndim != 3 or s.shape[-1] != 2 or s.shape[0] != b:
        raise ValueError(f"starts must be [B, N, 2] with B = {b} episodes, got {s.shape}")
    if g.shape != s.shape:
        raise ValueError(f"goals must have the starts' shape {s.shape}, got {g.shape}")
    if not (np.isfinite(s).all() and np.isfinite(g).all()):
        raise ValueError("starts and goals must be finite, got NaN or inf")
    positive_float(clearance, "clearance")
    return s, g


def _moves(connectivity: int) -> tuple[tuple[int, int, float], ...]:
    """Lattice moves (d_row, d_col, length in cells)."""
    steps = [(1, 0), (1, 1)] + ([(1, 2), (2, 1)] if connectivity == 16 else [])
    out = {(sy * a, sx * c) for a, c in steps for sy in (1, -1) for sx in (1, -1)}
    out |= {(c, a) for a, c in out}
    return tuple((dy, dx, math.hypot(dy, dx)) for dy, dx in sorted(out))


def _whole(n: np.ndarray) -> np.ndarray:
    """The shape of a window on a whole box of n cells: n rounded up to a multiple of 32."""
    return -(-np.asarray(n, np.int64) // 32) * 32


def _plan_blocked(obs: Obstacles, s: np.ndarray, g: np.ndarray, ep: np.ndarray,
                  clearance: float, st: PlannerSettings) -> tuple[np.ndarray, np.ndarray]:
    """Waypoints [R, W, 2] and found [R] for R robots (starts, goals [R, 2], episodes [R])."""
    h, moves = st.cell_size, _moves(st.connectivity)
    reach = 0.5 * math.sqrt(2.0) * h  # delta: half a diagonal move
    box = _boxes(obs, s, g, ep, clearance + st.margin, h)[ep]  # lattice rows/cols, inclusive
    lat0 = box[:, :2].min(axis=0)
    size = _whole(box[:, 2:].max(axis=0) - lat0 + 1)
    if obs.segments.shape[0] * int(np.prod(size)) > 64 * MAX_FIELD_CELLS:
        raise ValueError(f"the obstacles and ends span {size[0]} x {size[1]} cells of {h:g} m "
                         f"in {obs.segments.shape[0]} episodes: too many, raise cell_size")
    raster = _raster(obs, jnp.asarray(lat0, jnp.int32), clearance + reach + 2e-3 * h,
                     clearance + 0.5 * math.sqrt(5.0) * h + 2e-3 * h,
                     shape=(int(size[0]), int(size[1])), h=h)

    def run(idx: np.ndarray, first: np.ndarray, shape: np.ndarray):
        return _run(raster, lat0, obs, s[idx], g[idx], ep[idx], box[idx], first, shape,
                    clearance, moves, reach, st)

    every = np.arange(len(s))
    whole = (box[:, :2], _whole(box[:, 2:] - box[:, :2] + 1))
    if math.isinf(st.window):
        return run(every, *whole)[:2]
    first, shape = _windows(s, g, box, clearance + st.window, h)
    wp, ok, length = run(every, first, shape)
    again = np.flatnonzero(~(_exit_bound(s, g, first, shape, box, h)
                             >= np.where(ok, length, np.inf)))
    if len(again):
        wp[again], ok[again], _ = run(again, whole[0][again], whole[1][again])
    return wp, ok


def _boxes(obs: Obstacles, s: np.ndarray, g: np.ndarray, ep: np.ndarray, grow: float,
           h: float) -> np.ndarray:
    """Each episode's box [B, 4] (row0, col0, row1, col1 on the lattice): its real obstacles and
    its robots' ends (s, g [R, 2] of episodes ep [R]) grown by ``grow`` [m]."""
    seg, circ = np.asarray(obs.segments, np.float64), np.asarray(obs.circles, np.float64)
    lo_pts = np.concatenate([seg[..., :2], seg[..., 2:], circ[..., :2] - circ[..., 2:]], 1)
    hi_pts = np.concatenate([seg[..., :2], seg[..., 2:], circ[..., :2] + circ[..., 2:]], 1)
    real = np.concatenate([seg[..., 0], seg[..., 0], circ[..., 0]], 1)[..., None] > FAR_M / 2
    lo = np.min(np.where(real, lo_pts, np.inf), axis=1, initial=np.inf)
    hi = np.max(np.where(real, hi_pts, -np.inf), axis=1, initial=-np.inf)
    np.minimum.at(lo, np.concatenate([ep, ep]), np.concatenate([s, g]))
    np.maximum.at(hi, np.concatenate([ep, ep]), np.concatenate([s, g]))
    lo_i = np.floor((np.where(np.isfinite(lo), lo, 0.0) - grow) / h).astype(np.int64)
    hi_i = np.ceil((np.where(np.isfinite(hi), hi, 0.0) + grow) / h).astype(np.int64)
    return np.concatenate([lo_i[:, ::-1], hi_i[:, ::-1]], axis=1)


def _windows(s: np.ndarray, g: np.ndarray, box: np.ndarray, grow: float,
             h: float) -> tuple[np.ndarray, np.ndarray]:
    """First-round windows (first cell [R, 2], shape [R, 2]; rows, cols): a square of a power
    of two cells (few shapes, few compilations) centred on the box of each robot's ends grown
    by ``grow`` [m]; the episode's whole box along an axis where that is no larger."""
    lo = np.floor((np.minimum(s, g)[:, ::-1] - grow) / h).astype(np.int64)
    hi = np.ceil((np.maximum(s, g)[:, ::-1] + grow) / h).astype(np.int64)
    need = hi - lo + 1
    side = 2 ** np.ceil(np.log2(np.maximum(need.max(axis=1), 16))).astype(np.int64)
    whole = _whole(box[:, 2:] - box[:, :2] + 1)
    cut = whole <= side[:, None]
    return (np.where(cut, box[:, :2], lo - (side[:, None] - need) // 2),
            np.where(cut, whole, side[:, None]))


def _exit_bound(s: np.ndarray, g: np.ndarray, first: np.ndarray, size: np.ndarray,
                box: np.ndarray, h: float) -> np.ndarray:
    """[R] A lower bound on the length of any path from s to g that leaves its window (within
    the episode box): through a side line, at least |s - g mirrored in that line|; +inf where
    the window holds the whole box."""
    last = first + size - 1
    bound = np.full(len(s), np.inf)
    for axis, coord in ((0, 1), (1, 0)):  # rows are y, columns are x
        for edge, open_ in ((first[:, axis], first[:, axis] > box[:, axis]),
                            (last[:, axis], last[:, axis] < box[:, axis + 2])):
            mirror = g.astype(np.float64)
            mirror[:, coord] = 2.0 * edge * h - mirror[:, coord]
            bound = np.where(open_, np.minimum(bound, np.linalg.norm(s - mirror, axis=-1)), bound)
    return bound


def _run(raster: Array, lat0: np.ndarray, obs: Obstacles, s: np.ndarray, g: np.ndarray,
         ep: np.ndarray, box: np.ndarray, first: np.ndarray, size: np.ndarray,
         clearance: float, moves: tuple, reach: float,
         st: PlannerSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plan R robots, each on its window (first cell, shape [R, 2]): waypoints [R, W, 2], found
    [R], length [R]. Robots are grouped by window shape and solved in chunks of K (a power of
    two, K x window <= memory_cells; the last chunk padded)."""
    wp, ok = np.zeros((len(s), st.max_waypoints, 2), np.float32), np.zeros(len(s), bool)
    for shape in sorted({(int(a), int(b)) for a, b in size}):
        cells = shape[0] * shape[1]
        if cells > MAX_FIELD_CELLS:
            raise ValueError(f"a planning window of {shape[0]} x {shape[1]} cells of "
                             f"{st.cell_size:g} m is too large, raise cell_size")
        idx = np.flatnonzero(np.all(size == shape, axis=1))
        k = 1 << max(0, min((st.memory_cells // cells).bit_length() - 1,
                            (len(idx) - 1).bit_length()))
        for c0 in range(0, len(idx), k):
            part = idx[c0:c0 + k]
            pad = np.concatenate([part, np.full(k - len(part), part[0])])
            e, f0 = jnp.asarray(ep[pad]), jnp.asarray(first[pad])
            level = _window_free(raster, jnp.asarray(lat0, jnp.int32), e, f0,
                                 jnp.asarray(box[pad]), shape=shape)
            out = _plan_chunk(level, obs.segments[e], obs.circles[e], f0, jnp.asarray(s[pad]),
                              jnp.asarray(g[pad]), jnp.float32(clearance), moves=moves,
                              reach=reach, h=st.cell_size, wmax=st.max_waypoints)
            wp[part], ok[part] = np.asarray(out[0])[:len(part)], np.asarray(out[1])[:len(part)]
    return wp, ok, _length(s, wp)


@partial(jax.jit, static_argnames=("shape", "h"))
def _raster(obs: Obstacles, lat0: Array, near: float, far: float, *, shape: tuple[int, int],
            h: float) -> Array:
    """Levels [B, H, W] int8 of the lattice from cell ``lat0`` (row, col): 0 where a centre's
    clearance (as :func:`lrcam.obstacles.clearance`) is under ``near``, 1 under ``far``, else 2;
    tested feature by feature (lax.fori_loop, every cell of every episode at once) on squared
    distances."""
    x = ((lat0[1] + jnp.arange(shape[1])) * h).astype(jnp.float32)[None, None, :]
    y = ((lat0[0] + jnp.arange(shape[0])) * h).astype(jnp.float32)[None, :, None]
    seg, circ = obs.segments, obs.circles

    def segment(i: Array, least: Array) -> Array:  # least squared distance to a segment
        x0, y0, x1, y1 = (seg[:, i, j][:, None, None] for j in range(4))
        dx, dy = x1 - x0, y1 - y0
        t = jnp.clip(((x - x0) * dx + (y - y0) * dy) / jnp.maximum(dx * dx + dy * dy, 1e-12),
                     0.0, 1.0)
        return jnp.minimum(least, jnp.square(x - x0 - t * dx) + jnp.square(y - y0 - t * dy))

    def circle(i: Array, level: Array) -> Array:
        cx, cy, r = (circ[:, i, j][:, None, None] for j in range(3))
        d2 = jnp.square(x - cx) + jnp.square(y - cy)
        return jnp.minimum(level, ((d2 >= jnp.square(jnp.maximum(r + near, 0.0))).astype(jnp.int8)
                                   + (d2 >= jnp.square(jnp.maximum(r + far, 0.0)))))

    least = jnp.full((seg.shape[0],) + shape, jnp.inf)
    if seg.shape[1]:
        least = lax.fori_loop(0, seg.shape[1], segment, least)
    level = (least >= near * near).astype(jnp.int8) + (least >= far * far)
    return lax.fori_loop(0, circ.shape[1], circle, level) if circ.shape[1] else level


@partial(jax.jit, static_argnames=("shape",))
def _window_free(raster: Array, lat0: Array, ep: Array, first: Array, box: Array, *,
                 shape: tuple[int, int]) -> Array:
    """The cell levels [H, K, W] of K windows of ``shape`` (first cell ``first`` [K, 2], rows
    and cols, on the lattice), cut from the raster (its first cell ``lat0``) of episodes ``ep``;
    a cell outside its episode's box [K, 4] is not free (0)."""
    rows = first[:, :1] + jnp.arange(shape[0])  # [K, H] lattice rows
    cols = first[:, 1:] + jnp.arange(shape[1])  # [K, W]
    inside = (((rows >= box[:, :1]) & (rows <= box[:, 2:3]))[:, :, None]
              & ((cols >= box[:, 1:2]) & (cols <= box[:, 3:]))[:, None, :])
    rr = jnp.clip(rows - lat0[0], 0, raster.shape[1] - 1)
    cc = jnp.clip(cols - lat0[1], 0, raster.shape[2] - 1)
    level = raster[ep[:, None, None], rr[:, :, None], cc[:, None, :]]
    return jnp.transpose(jnp.where(inside, level, 0), (1, 0, 2)).astype(jnp.int8)


@partial(jax.jit, static_argnames=("moves", "reach", "h", "wmax"))
def _plan_chunk(level: Array, segs: Array, circs: Array, first: Array, start: Array,
                goal: Array, clearance: Array, *, moves: tuple, reach: float, h: float,
                wmax: int) -> tuple[Array, Array]:
    """K robots on windows with cell levels ``level`` [H, K, W] (:func:`_raster`; layout for a
    row sweep's scan; first cell ``first`` [K, 2]) and obstacle features ``segs`` [K, S, 4],
    ``circs`` [K, C, 3]: waypoints [K, W, 2] padded with the goal, found [K]."""
    hw, ww = level.shape[0], level.shape[2]
    free = level > 0
    x = (first[:, 1:] + jnp.arange(ww)).astype(jnp.float32) * h  # [K, W] cell centres
    y = (first[:, :1] + jnp.arange(hw)).astype(jnp.float32) * h  # [K, H]
    d_goal, seed = _ends(free, x, y, goal, reach)
    u = _field(jnp.where(seed, d_goal, jnp.inf), level,
               tuple((dy, dx, c * h) for dy, dx, c in moves))
    d_start, entry = _ends(free, x, y, start, reach)
    flat = jnp.transpose(jnp.where(entry, d_start + u, jnp.inf), (1, 0, 2)).reshape(
        start.shape[0], -1)
    conn = jnp.argmin(flat, axis=1)

    def gap(a: Array, b: Array) -> Array:  # less a float margin: kept segments keep clearance
        extra = (1,) * (a.ndim - 2)  # points [K, ..., 2]
        return segment_gap(segs.reshape(segs.shape[:1] + extra + segs.shape[1:]),
                                 circs.reshape(circs.shape[:1] + extra + circs.shape[1:]),
                                 a, b) - 1e-3 * h

    wp, count, ok = pull(u, level, seed, jnp.stack([conn // ww, conn % ww], -1), first, start,
                          goal, jnp.min(flat, axis=1) < jnp.inf, gap, clearance, moves, h, wmax)
    wp, count = drop(wp, count, ok, start, gap, clearance)
    corner = (jnp.arange(wmax)[None, :] < (count - 1)[:, None]) & ok[:, None]
    pivots = partial(pivot_points, segs, circs, clearance)
    wp = lax.fori_loop(0, _TAUT_PASSES,
                       lambda _, w: taut(w, corner, start, gap, pivots, clearance, h), wp)
    return jnp.where((jnp.arange(wmax) < count[:, None])[..., None], wp, goal[:, None, :]), ok


def _ends(free: Array, x: Array, y: Array, p: Array, reach: float) -> tuple[Array, Array]:
    """Where points p [K, 2] join the lattice: every cell's distance [H, K, W] from p, and the
    free cells within ``reach`` of p, or else the nearest free cell."""
    d = jnp.hypot(x[None] - p[None, :, :1], y.T[:, :, None] - p[None, :, 1:])
    near = free & (d <= reach)
    flat = jnp.transpose(jnp.where(free, d, jnp.inf), (1, 0, 2)).reshape(p.shape[0], -1)
    onehot = (jnp.arange(flat.shape[1]) == jnp.argmin(flat, axis=1)[:, None]) & (
        jnp.min(flat, axis=1, keepdims=True) < jnp.inf)
    nearest = jnp.transpose(onehot.reshape(p.shape[0], d.shape[0], d.shape[2]), (1, 0, 2))
    return d, jnp.where(jnp.any(near, axis=(0, 2))[None, :, None], near, nearest)


def _sweep(u: Array, level: Array, fwd: tuple, reverse: bool) -> Array:
    """One Gauss-Seidel sweep along axis 0 of u, level [L, K, M]: each line takes the moves
    ``fwd`` (d_line 1 or 2, d_col in [-2, 2], cost [m]) from the lines before it (after it when
    ``reverse``), already updated; knight moves only between cells of level 2."""
    m = u.shape[-1]

    def shifted(line: Array, dx: int) -> Array:  # the value at column j from column j - dx
        return jnp.pad(line, ((0, 0), (2, 2)), constant_values=jnp.inf)[:, 2 - dx:2 - dx + m]

    def step(carry: tuple, x: tuple[Array, Array]) -> tuple[tuple, Array]:
        p1, p2, k1, k2 = carry  # the two lines before; k: where knight moves may start
        best, lv = x
        knight = jnp.full_like(best, jnp.inf)
        for dy, dx, cost in fwd:
            if abs(dy) + abs(dx) == 3:
                knight = jnp.minimum(knight, shifted(k1 if dy == 1 else k2, dx) + cost)
            else:
                best = jnp.minimum(best, shifted(p1, dx) + cost)
        best = jnp.where(lv > 0, jnp.minimum(best, jnp.where(lv > 1, knight, jnp.inf)), jnp.inf)
        return (best, p1, jnp.where(lv > 1, best, jnp.inf), k1), best

    inf_line = jnp.full(u.shape[1:], jnp.inf, u.dtype)
    return lax.scan(step, (inf_line,) * 4, (u, level), reverse=reverse)[1]


def _field(u0: Array, level: Array, moves: tuple) -> Array:
    """Cost-to-go [H, K, W] from the seeds u0 (inf elsewhere) over the free cells: sweeps down,
    up, right and left until a whole cycle changes nothing."""
    fwd = tuple(m for m in moves if m[0] > 0)
    level_t = jnp.transpose(level, (2, 1, 0))

    def body(c: tuple[Array, Array, Array]) -> tuple[Array, Array, Array]:
        u, _, it = c
        nu = _sweep(_sweep(u, level, fwd, False), level, fwd, True)
        nu_t = jnp.transpose(nu, (2, 1, 0))
        nu_t = _sweep(_sweep(nu_t, level_t, fwd, False), level_t, fwd, True)
        nu = jnp.transpose(nu_t, (2, 1, 0))
        return nu, jnp.any(nu < u), it + 1

    cap = level.shape[0] * level.shape[2]
    init = (u0, jnp.asarray(True), jnp.asarray(0))
    return lax.while_loop(lambda c: c[1] & (c[2] < cap), body, init)[0]
