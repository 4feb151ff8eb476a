"""Batched, jit-compiled lookup of V and its gradient by trilinear interpolation.

Inside the grid box (|px|, |py| <= extent) the value is the trilinear interpolant of the grid
nodes, theta periodic (any real theta is accepted and wrapped), and the gradient is the exact
gradient of that interpolant (piecewise, computed from the same eight corner values, so value and
gradient cost one gather). This is the same interpolant as hj-reachability's
``Grid.interpolate``, written out for a batch: one flat gather of the eight corners per state
instead of a vmapped per-state gather, which is what makes it several times faster.

Everywhere the value is capped by the signed distance ``l(x) = sqrt(px^2 + py^2) - d``: V <= l
holds for the exact value and at every node, but the interpolant overshoots it between nodes (by
up to 4 mm near the origin); the cap restores it, so V <= 0 on the whole danger disc. Outside the
box the value *is* l, with gradient ``(px, py, 0) / r``. That is exact wherever the pursuer cannot
close the distance (straight behind and heading the same way, side by side and parallel, ...);
towards an approaching robot the true V is lower than l by the distance lost while turning away
(up to 0.235 m for burger, head-on), so the value jumps by that much at the box edge there. The
filter does not feel it (V is about 1 at the edge, far above eps); a reward or ordering that looks
at robots 1.5 m away does.

NaN handling: the jitted functions propagate NaN (a state with a NaN coordinate gives a NaN value
and gradient; the gather index is clipped, so nothing reads out of bounds). :func:`lookup` is the
checked host-side entry for untrusted input (:func:`check_states`): it raises ``ValueError`` on
non-finite states and on positions farther than :data:`MAX_RELATIVE_M` (no pair of robots is
1000 km apart; in single precision such a distance would overflow to an infinite value), wraps
theta in double precision, and so returns a finite value for every state it accepts. A state
outside the grid box is outside the tube (a solve whose tube reaches the box edge is refused),
so it is safe, and its value is the signed distance l(x) (above).
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam.dynamics import pairwise_relative_states
from lrcam.reachability.table import ValueTable


def _corners(table: ValueTable, x: Array) -> tuple[Array, ...]:
    """Flat indices of the 8 corners and the fractional weights, for states ``x [..., 3]``."""
    meta = table.meta
    nx, ny, nt = meta.shape
    hx, hy, ht = meta.spacing
    e = meta.extent
    x = jnp.asarray(x, dtype=table.values.dtype)
    fx = (x[..., 0] + e) * (1.0 / hx)
    fy = (x[..., 1] + e) * (1.0 / hy)
    ft = jnp.mod((x[..., 2] + math.pi) * (1.0 / ht), nt)
    # Clip so that the upper corner stays on the grid (a state on the last node uses weight 1).
    ix = jnp.clip(jnp.floor(fx), 0, nx - 2)
    iy = jnp.clip(jnp.floor(fy), 0, ny - 2)
    it = jnp.clip(jnp.floor(ft), 0, nt - 1)
    wx, wy, wt = fx - ix, fy - iy, ft - it
    ix, iy, it = ix.astype(jnp.int32), iy.astype(jnp.int32), it.astype(jnp.int32)
    it1 = jnp.where(it == nt - 1, 0, it + 1)  # theta wraps: the node after the last is node 0
    base = (ix * ny + iy) * nt
    return base, it, it1, wx, wy, wt


def _interp(
    table: ValueTable, x: Array, with_grad: bool, bound: bool
) -> tuple[Array, Array | None]:
    meta = table.meta
    _, ny, nt = meta.shape
    hx, hy, ht = meta.spacing
    flat = table.values.reshape(-1)
    base, it, it1, wx, wy, wt = _corners(table, x)

    def g(offset: int, t: Array) -> Array:
        return flat.at[base + offset + t].get(mode="promise_in_bounds")

    sy, sx = nt, ny * nt
    # Along theta, for the four (x, y) corners: value and theta-difference.
    v00a, v00b = g(0, it), g(0, it1)
    v01a, v01b = g(sy, it), g(sy, it1)
    v10a, v10b = g(sx, it), g(sx, it1)
    v11a, v11b = g(sx + sy, it), g(sx + sy, it1)
    d00, d01, d10, d11 = v00b - v00a, v01b - v01a, v10b - v10a, v11b - v11a
    c00, c01, c10, c11 = v00a + wt * d00, v01a + wt * d01, v10a + wt * d10, v11a + wt * d11
    # Along y, then x.
    c0, c1 = c00 + wy * (c01 - c00), c10 + wy * (c11 - c10)
    value = c0 + wx * (c1 - c0)
    if with_grad:
        dvx = (c1 - c0) * (1.0 / hx)
        e0, e1 = c01 - c00, c11 - c10
        dvy = (e0 + wx * (e1 - e0)) * (1.0 / hy)
        t0, t1 = d00 + wy * (d01 - d00), d10 + wy * (d11 - d10)
        dvt = (t0 + wx * (t1 - t0)) * (1.0 / ht)
        grad = jnp.stack([dvx, dvy, dvt], axis=-1)
    if not bound:
        return value, grad if with_grad else None

    # V <= l(x) = r - d holds for the exact tube value and at every node, but the trilinear
    # interpolant of the convex l overshoots it between nodes (by up to ~4 mm next to the
    # origin, and by ~0.2 mm on the disc edge). Taking the minimum restores V <= l exactly, so
    # V <= 0 on the whole danger disc; outside the box l is the value.
    px, py = jnp.asarray(x[..., 0], value.dtype), jnp.asarray(x[..., 1], value.dtype)
    r = jnp.sqrt(px * px + py * py)
    sd = r - meta.danger_radius
    inside = (jnp.abs(px) <= meta.extent) & (jnp.abs(py) <= meta.extent)
    use_l = ~inside | (sd < value)
    value = jnp.where(use_l, sd, value)
    if not with_grad:
        return value, None
    rs = jnp.maximum(r, 1e-12)  # r = 0 only inside the disc, where the interpolant is lower
    grad_l = jnp.stack([px / rs, py / rs, jnp.zeros_like(px)], axis=-1)
    return value, jnp.where(use_l[..., None], grad_l, grad)


@jax.jit
def values(table: ValueTable, x: Array) -> Array:
    """V at relative states ``x [..., 3]`` -> ``[...]``. NaN in, NaN out."""
    return _interp(table, x, with_grad=False, bound=True)[0]


@jax.jit
def value_and_grad(table: ValueTable, x: Array) -> tuple[Array, Array]:
    """V and dV/d(px, py, theta) at ``x [..., 3]`` -> ``([...], [..., 3])``. NaN in, NaN out."""
    value, grad = _interp(table, x, with_grad=True, bound=True)
    assert grad is not None
    return value, grad


@jax.jit
def interpolate(table: ValueTable, x: Array) -> tuple[Array, Array]:
    """The bare trilinear interpolant of the nodes and its gradient (what hj-reachability's
    ``Grid.interpolate`` computes), without the V <= l bound and without the outside-the-box
    rule (outside, the edge cells are extrapolated). For checks; use :func:`value_and_grad`."""
    value, grad = _interp(table, x, with_grad=True, bound=False)
    assert grad is not None
    return value, grad


@jax.jit
def pairwise_values(
    table: ValueTable, pose: Array, observed: Array | None = None
) -> tuple[Array, Array]:
    """V and its gradient for every ordered pair of a team: ``pose [..., N, 3]`` (each robot's own
    pose) and ``observed [..., N, 3]`` (the poses it sees of the others; default: ``pose``) ->
    ``V [..., N, N]``, ``grad [..., N, N, 3]``, row i = agent i, column j = agent j, i.e. of
    x_ij = :func:`lrcam.dynamics.pairwise_relative_states`. The diagonal is V = +inf, grad = 0,
    so a minimum over j never picks a robot itself."""
    x = pairwise_relative_states(pose, pose if observed is None else observed)
    value, grad = value_and_grad(table, x)
    n = x.shape[-2]
    eye = jnp.eye(n, dtype=bool)
    value = jnp.where(eye, jnp.inf, value)
    grad = jnp.where(eye[..., None], 0.0, grad)
    return value, grad


def signed_distance(x: Array, danger_radius: float) -> Array:
    """sqrt(px^2 + py^2) - d: the target function l(x), an upper bound on V."""
    x = jnp.asarray(x)
    return jnp.hypot(x[..., 0], x[..., 1]) - danger_radius


# Relative positions farther than this are refused by check_states [m].
MAX_RELATIVE_M = 1.0e6


def check_states(states: Any, what: str = "states") -> np.ndarray:
    """Validate untrusted relative states: a real ``[..., 3]`` array with finite entries and
    |px|, |py| <= MAX_RELATIVE_M; returned as float32 with theta wrapped to [-pi, pi) (in
    double precision, so any finite theta is accepted without overflow)."""
    arr = np.asarray(states)
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{what} must be a real numeric array, got dtype {arr.dtype}")
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise ValueError(f"{what} must have shape (..., 3) (px, py, theta), got {arr.shape}")
    arr = arr.astype(np.float64)
    finite = np.isfinite(arr).all(axis=-1)
    if not finite.all():
        bad = np.argwhere(~finite)
        raise ValueError(
            f"{what} contain NaN or infinity ({len(bad)} states, first at index "
            f"{tuple(int(i) for i in bad[0])})"
        )
    far = (np.abs(arr[..., :2]) > MAX_RELATIVE_M).any(axis=-1)
    if far.any():
        bad = np.argwhere(far)
        first = tuple(int(i) for i in bad[0])
        raise ValueError(
            f"{what} must have |px|, |py| <= {MAX_RELATIVE_M:g} m (two robots' relative "
            f"position), got ({arr[first][0]:g}, {arr[first][1]:g}) at index {first} "
            f"({len(bad)} states)"
        )
    arr[..., 2] = np.mod(arr[..., 2] + math.pi, 2 * math.pi) - math.pi
    return arr.astype(np.float32)


def outside_grid(table: ValueTable, states: np.ndarray) -> np.ndarray:
    """Which states ``[..., 3]`` lie outside the table's grid box (|px| or |py| > extent):
    outside the tube, so safe, with V = l(x) there."""
    e = table.meta.extent
    return (np.abs(states[..., 0]) > e) | (np.abs(states[..., 1]) > e)


def lookup(table: ValueTable, states: Any) -> tuple[np.ndarray, np.ndarray]:
    """Checked host entry: validate ``states [..., 3]`` then return numpy (value, grad)."""
    arr = check_states(states)
    value, grad = value_and_grad(table, jnp.asarray(arr))
    return np.asarray(value), np.asarray(grad)
