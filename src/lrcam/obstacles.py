"""Static obstacles of a scene: walls, the edges of polygons, and pillars, as batched arrays.

A scene's obstacles (``[[obstacle]]`` in a scene file: ``circle``, ``polygon``, ``wall``) reach
the simulator as two kinds of *features*:

- segments [B, S, 4] (x0, y0, x1, y1): each wall piece and each edge of a polygon;
- circles [B, C, 3] (x, y, r): pillars.

Episodes with fewer features are padded with degenerate ones far away (:data:`FAR_M`), so no
mask is needed: a padding feature is never near anything. A scene without obstacles has S = C =
0 and every consumer skips the obstacle code statically (the open-floor programs are unchanged).

A robot has hit an obstacle when its centre comes closer than the obstacle radius
(``SimConfig.obstacle_radius``, d/2) to a feature. The inside of a polygon is not tested in the
simulator: a robot starts outside (the scene loader refuses a start or goal inside one) and
moves less than d/2 per step (:func:`check_step`), so it cannot enter without first coming
within d/2 of an edge.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

# Where padding features sit [m]: far from every scene (coordinates are at most 1e4 m).
FAR_M = -1.0e5


class Obstacles(NamedTuple):
    """A batch's static obstacles (module docstring); every array float32."""

    segments: Array  # [B, S, 4]: x0, y0, x1, y1 [m]
    circles: Array  # [B, C, 3]: x, y, radius [m]

    @property
    def num_features(self) -> int:
        """Features per episode, padding included (S + C): 0 for open floor."""
        return int(self.segments.shape[1] + self.circles.shape[1])


def empty(num_envs: int) -> Obstacles:
    """No obstacles in any of ``num_envs`` episodes."""
    return Obstacles(jnp.zeros((num_envs, 0, 4), jnp.float32),
                     jnp.zeros((num_envs, 0, 3), jnp.float32))


def pad(obs: Obstacles, num_segments: int, num_circles: int) -> Obstacles:
    """``obs`` with every episode padded to the given numbers of features."""
    b, s, c = obs.segments.shape[0], obs.segments.shape[1], obs.circles.shape[1]
    if num_segments < s or num_circles < c:
        raise ValueError(f"cannot pad {s} segments and {c} circles into {num_segments} and "
                         f"{num_circles}")
    seg = jnp.concatenate([obs.segments, jnp.full((b, num_segments - s, 4), FAR_M)], axis=1)
    far = jnp.asarray([FAR_M, FAR_M, 0.0], jnp.float32)
    circ = jnp.concatenate([obs.circles, jnp.broadcast_to(far, (b, num_circles - c, 3))], axis=1)
    return Obstacles(seg.astype(jnp.float32), circ.astype(jnp.float32))


def stack(per_episode: Sequence[tuple[np.ndarray, np.ndarray]]) -> Obstacles:
    """One batch from each episode's (segments [S_b, 4], circles [C_b, 3]), padded."""
    s = max((len(seg) for seg, _ in per_episode), default=0)
    c = max((len(circ) for _, circ in per_episode), default=0)
    seg = np.full((len(per_episode), s, 4), FAR_M, np.float32)
    circ = np.tile(np.asarray([FAR_M, FAR_M, 0.0], np.float32), (len(per_episode), c, 1))
    for b, (sg, cc) in enumerate(per_episode):
        seg[b, :len(sg)] = np.asarray(sg, np.float32).reshape(-1, 4)
        circ[b, :len(cc)] = np.asarray(cc, np.float32).reshape(-1, 3)
    return Obstacles(jnp.asarray(seg), jnp.asarray(circ))


def real(obs: Obstacles, episode: int) -> tuple[np.ndarray, np.ndarray]:
    """One episode's features without the padding: (segments [S, 4], circles [C, 3])."""
    seg = np.asarray(obs.segments[episode])
    circ = np.asarray(obs.circles[episode])
    return seg[~_far(seg[:, 0])], circ[~_far(circ[:, 0])]


def _far(x: np.ndarray) -> np.ndarray:
    return x <= FAR_M / 2


def polygon_segments(vertices: np.ndarray) -> np.ndarray:
    """The closed edges [V, 4] of a polygon with vertices [V, 2]."""
    v = np.asarray(vertices, np.float64)
    return np.concatenate([v, np.roll(v, -1, axis=0)], axis=1)


def polyline_segments(points: np.ndarray) -> np.ndarray:
    """The pieces [P - 1, 4] of a polyline through points [P, 2]."""
    p = np.asarray(points, np.float64)
    return np.concatenate([p[:-1], p[1:]], axis=1)


def inside_polygon(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """[P] bool: which points [P, 2] lie inside the polygon [V, 2] (even-odd rule, so a
    polygon need not be convex; host numpy, for the loader's checks)."""
    p = np.asarray(points, np.float64)[:, None, :]
    a = np.asarray(vertices, np.float64)[None]
    b = np.roll(a, -1, axis=1)
    crosses = (a[..., 1] > p[..., 1]) != (b[..., 1] > p[..., 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = (a[..., 0] + (p[..., 1] - a[..., 1]) * (b[..., 0] - a[..., 0])
                / (b[..., 1] - a[..., 1]))
    return np.sum(crosses & (p[..., 0] < x_at), axis=1) % 2 == 1


def nearest_points(obs: Obstacles, xy: Array) -> tuple[Array, Array]:
    """Each point's distance to each feature's surface and the nearest point on it:
    ``xy`` [B, N, 2] -> (dist [B, N, F], nearest [B, N, F, 2]), F = S + C (segments first).
    A point inside a pillar has a negative distance."""
    seg = obs.segments[:, None, :, :]  # [B, 1, S, 4]
    a, b = seg[..., :2], seg[..., 2:]
    p = xy[..., None, :]  # [B, N, 1, 2]
    ab = b - a
    t = jnp.clip(jnp.sum((p - a) * ab, axis=-1) / jnp.maximum(jnp.sum(ab * ab, axis=-1), 1e-12),
                 0.0, 1.0)
    on_seg = a + t[..., None] * ab  # [B, N, S, 2]
    d_seg = jnp.linalg.norm(p - on_seg, axis=-1)
    c = obs.circles[:, None, :, :]  # [B, 1, C, 3]
    to_c = c[..., :2] - p
    r_c = jnp.linalg.norm(to_c, axis=-1)
    unit = to_c / jnp.maximum(r_c, 1e-9)[..., None]
    on_circ = p + unit * (r_c - c[..., 2])[..., None]
    return (jnp.concatenate([d_seg, r_c - c[..., 2]], axis=-1),
            jnp.concatenate([on_seg, jnp.broadcast_to(on_circ, unit.shape)], axis=-2))


def nearest_point(obs: Obstacles, xy: Array) -> tuple[Array, Array]:
    """Each point's distance to the nearest feature surface and the nearest point on it:
    ``xy`` [B, N, 2] -> (dist [B, N], nearest [B, N, 2]) (:func:`nearest_points`' closest)."""
    dist, near = nearest_points(obs, xy)
    k = jnp.argmin(dist, axis=-1)
    return (jnp.min(dist, axis=-1),
            jnp.take_along_axis(near, k[..., None, None], axis=-2)[..., 0, :])


def cross2d(u: Array, v: Array) -> Array:
    """The z of u x v for vectors [..., 2]."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _to_segment(p: Array, a: Array, b: Array) -> Array:
    """Distance of points p to the segments a-b (broadcast) [...]."""
    ab = b - a
    t = jnp.clip(jnp.sum((p - a) * ab, axis=-1) / jnp.maximum(jnp.sum(ab * ab, axis=-1), 1e-12),
                 0.0, 1.0)
    return jnp.linalg.norm(p - a - t[..., None] * ab, axis=-1)


def segment_gap(segments: Array, circles: Array, a: Array, b: Array) -> Array:
    """Exact distance [...] from each segment ``a`` -> ``b`` [..., 2] to the nearest feature
    surface (+inf without any; 0 where it crosses a wall or an edge, negative into a pillar),
    for features ``segments`` [..., S, 4] and ``circles`` [..., C, 3] that broadcast against
    the points' leading axes. Two segments that do not cross are nearest at an end of one."""
    p0, p1 = a[..., None, :], b[..., None, :]
    q0, q1 = segments[..., :2], segments[..., 2:]
    crossing = ((cross2d(p1 - p0, q0 - p0) * cross2d(p1 - p0, q1 - p0) < 0)
                & (cross2d(q1 - q0, p0 - q0) * cross2d(q1 - q0, p1 - q0) < 0))
    ends = jnp.minimum(jnp.minimum(_to_segment(p0, q0, q1), _to_segment(p1, q0, q1)),
                       jnp.minimum(_to_segment(q0, p0, p1), _to_segment(q1, p0, p1)))
    d_seg = jnp.where(crossing, 0.0, ends)
    d_circ = _to_segment(circles[..., :2], p0, p1) - circles[..., 2]
    return jnp.minimum(jnp.min(d_seg, axis=-1, initial=jnp.inf),
                       jnp.min(d_circ, axis=-1, initial=jnp.inf))


def segment_clearance(obs: Obstacles, a: Array, b: Array) -> Array:
    """:func:`segment_gap` of a batch's obstacles for segments ``a`` -> ``b`` [B, ..., 2]."""
    if obs.num_features == 0:
        return jnp.full(a.shape[:-1], jnp.inf)
    extra = (1,) * (a.ndim - 2)
    seg = obs.segments.reshape(obs.segments.shape[:1] + extra + obs.segments.shape[1:])
    circ = obs.circles.reshape(obs.circles.shape[:1] + extra + obs.circles.shape[1:])
    return segment_gap(seg, circ, a, b)


def capsules(obs: Obstacles) -> Array:
    """Every feature as a capsule [B, F, 5]: a segment (x0, y0, x1, y1) and a radius, 0 for a
    wall piece, r for a pillar (a segment of no length); segments first, as
    :func:`nearest_points` orders them."""
    seg = jnp.concatenate([obs.segments, jnp.zeros(obs.segments.shape[:-1] + (1,))], axis=-1)
    c = obs.circles
    circ = jnp.concatenate([c[..., :2], c[..., :2], c[..., 2:]], axis=-1)
    return jnp.concatenate([seg, circ], axis=-2)


def capsule_points(caps: Array, xy: Array) -> tuple[Array, Array]:
    """Distance [..., F] from points ``xy`` [..., 2] to the capsules ``caps`` [..., F, 5]
    (broadcast against the points' leading axes) and the nearest point on each [..., F, 2]."""
    a, b, r = caps[..., :2], caps[..., 2:4], caps[..., 4]
    p = xy[..., None, :]
    ab = b - a
    t = jnp.clip(jnp.sum((p - a) * ab, axis=-1) / jnp.maximum(jnp.sum(ab * ab, axis=-1), 1e-12),
                 0.0, 1.0)
    axis = a + t[..., None] * ab
    off = p - axis
    length = jnp.linalg.norm(off, axis=-1)
    unit = off / jnp.maximum(length, 1e-9)[..., None]
    return length - r, axis + unit * r[..., None]


def nearest_capsules(caps: Array, xy: Array, k: int) -> tuple[Array, Array]:
    """Each point's ``k`` nearest capsules [B, N, k, 5] of ``caps`` [B, F, 5] (points ``xy``
    [B, N, 2]), and the distance of its k-th nearest [B, N] (+inf when F <= k: all taken)."""
    f = caps.shape[1]
    if f <= k:
        return jnp.broadcast_to(caps[:, None], xy.shape[:2] + caps.shape[1:]), jnp.full(
            xy.shape[:2], jnp.inf)
    dist, _ = capsule_points(caps[:, None], xy)  # [B, N, F]
    neg, idx = jax.lax.top_k(-dist, k)
    picked = jnp.take_along_axis(caps[:, None], idx[..., None], axis=-2)
    return picked, -neg[..., -1]


def clearance(obs: Obstacles, xy: Array) -> Array:
    """Distance [B, N] from each point ``xy`` [B, N, 2] to the nearest obstacle surface [m]
    (+inf without obstacles)."""
    if obs.num_features == 0:
        return jnp.full(xy.shape[:-1], jnp.inf)
    return jnp.min(nearest_points(obs, xy)[0], axis=-1)


def check_step(step_m: float, radius_m: float) -> None:
    """A robot must move less than the obstacle radius per step (it could otherwise pass
    through a wall between two checks): a one-line ValueError naming both."""
    if not step_m < radius_m:
        raise ValueError(f"a robot moves {step_m:.3g} m per control period, not less than the "
                         f"obstacle radius {radius_m:.3g} m: it could pass through a wall "
                         f"(take a shorter control period, SimConfig.dt)")
