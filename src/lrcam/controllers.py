"""Default controllers: what each robot does when lrcam lets it (action 0).

Every controller is a batched pure function ``fn(inp: ControllerInput) -> [B, N, 2]`` returning
(v, w) for every robot slot. Each robot of an episode names its controller by id
(``EpisodeSpec.controller``); the simulator evaluates every registered controller on the whole
batch and selects per robot, which keeps the step free of Python branching (a handful of cheap
controllers costs less than a gather-by-id).

A user's own controller: write a function of :class:`ControllerInput` and call
``register_controller("mine", fn)`` before building scenarios; scenario files (TOML) can then say
``controller = "mine"``. It must be JAX-traceable (jnp operations on the arrays it gets).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import robots
from lrcam.config import SimConfig


class ControllerInput(NamedTuple):
    """What a default controller may look at (true state of its own robot).

    pose [B, N, 3]; goal [B, N, 2] (a wanderer's: the current point of its ring); target
    [B, N, 2]: the pure-pursuit look-ahead point on the robot's path (see
    :func:`lookahead_point`; for a batch whose paths are single waypoints it is the goal
    itself); t [B] time since the start [s]; sim: the static simulator settings.
    """

    pose: Array
    goal: Array
    target: Array
    t: Array
    sim: SimConfig


ControllerFn = Callable[[ControllerInput], Array]


def _goal_geometry(pose: Array, point: Array) -> tuple[Array, Array, Array]:
    """The target in the robot's body frame: (ahead, left, squared distance).

    ahead = dist cos(alpha), left = dist sin(alpha) for the bearing error alpha. The steering
    laws below are written in these terms, with no atan2 (the costliest operation of the step).
    """
    dx = point[..., 0] - pose[..., 0]
    dy = point[..., 1] - pose[..., 1]
    c, s = jnp.cos(pose[..., 2]), jnp.sin(pose[..., 2])
    return c * dx + s * dy, c * dy - s * dx, dx * dx + dy * dy


def _full_turn_towards(left: Array, dist2: Array, sim: SimConfig) -> Array:
    """The full turn towards a target behind: to its side; straight behind (left = 0) turns
    left rather than not at all. With a command delay of K periods the robot would chatter
    about "straight behind" (each command acts after the heading has swung past it, and the
    robot drifts away from its target for ever), so within (K + 1) w_max dt of straight behind
    it always turns left: from there, left leads out of the band the way it turns. Each robot
    at its own w_max (:func:`lrcam.robots.limits`)."""
    w_max = robots.limits(sim, left.shape[-1]).w_max
    to_left = left >= 0
    if sim.cmd_steps:
        if sim.mixed_models:
            band = np.sin(np.minimum((sim.cmd_steps + 1) * w_max * sim.dt, math.pi / 2))
        else:
            band = math.sin(min((sim.cmd_steps + 1) * w_max * sim.dt, math.pi / 2))
        to_left = to_left | (left * left < band * band * dist2)
    return jnp.where(to_left, w_max, -w_max)


def _speed(sim: SimConfig, w: Array, v_max: Any) -> Array:
    """(v_max, w) [B, N, 2]: every robot at its own v_max (a float, or one per robot [N])."""
    v = jnp.full_like(w, v_max) if not sim.mixed_models else \
        jnp.broadcast_to(jnp.asarray(v_max, w.dtype), w.shape)
    return jnp.stack([v, w], axis=-1)


def goal_reaching(inp: ControllerInput) -> Array:
    """Drive at v_max and turn towards the goal: w = k sin(alpha) for the bearing error alpha
    (= k alpha near the heading, saturating at w_max), full turn when the goal is behind.
    Each robot at its own model's limits (:func:`lrcam.robots.limits`), as every controller
    here. A robot whose turning circle holds the goal farther than ``goal_tolerance`` inside
    it would circle the goal for ever at v_max; it slows onto the arc to the goal instead
    (:func:`_onto_the_arc`)."""
    p = robots.limits(inp.sim, inp.pose.shape[-2])
    ahead, left, dist2 = _goal_geometry(inp.pose, inp.goal)
    sin_alpha = left * jax.lax.rsqrt(jnp.maximum(dist2, 1e-12))
    w = jnp.clip(inp.sim.goal_gain * sin_alpha, -p.w_max, p.w_max)
    w = jnp.where(ahead < 0, _full_turn_towards(left, dist2, inp.sim), w)
    command = _speed(inp.sim, w, p.v_max)
    return _onto_the_arc(inp.sim, p, ahead, left, dist2, command)


def _onto_the_arc(sim: SimConfig, p: robots.Limits, ahead: Array, left: Array, dist2: Array,
                  command: Array) -> Array:
    """``command`` [B, N, 2], except where the goal lies inside the robot's turning circle (of
    radius rho = v_max / w_max, on the goal's side) more than ``goal_tolerance`` from it: at
    v_max and w_max the robot would circle round the goal without ever coming within the
    tolerance (a waffle_pi, rho = 0.143 m, can; a burger, rho = 0.077 m below the 0.1 m
    tolerance, cannot). There it drives the arc that runs from its pose, along its heading,
    through the goal (radius R = dist^2 / (2 |left|) < rho) at w_max and v = w_max R, as a
    regulated pure pursuit slows for a tight curve. A team whose every robot turns tighter
    than the tolerance keeps ``command`` as it is, bit for bit."""
    rho = np.asarray(p.v_max, np.float32) / np.asarray(p.w_max, np.float32)
    reach = rho - sim.goal_tolerance  # [N] or a float: the circle's reach past the tolerance
    if not np.any(reach > 0):
        return command
    side = jnp.abs(left)
    inside = (reach > 0) & (ahead * ahead + jnp.square(side - rho) < jnp.square(reach))
    radius = dist2 / jnp.maximum(2.0 * side, 1e-9)
    w_max = jnp.broadcast_to(jnp.asarray(p.w_max, command.dtype), side.shape)
    arc = jnp.stack([w_max * radius, jnp.where(left >= 0, w_max, -w_max)], axis=-1)
    return jnp.where(inside[..., None], arc, command)


def pure_pursuit(inp: ControllerInput) -> Array:
    """Follow waypoints by pure pursuit: drive at v_max on the arc through the look-ahead point.

    The arc from the robot to a point at distance L and bearing error alpha has curvature
    2 sin(alpha) / L = 2 left / L^2; w = v * curvature, clipped; full turn if it is behind.
    """
    p = robots.limits(inp.sim, inp.pose.shape[-2])
    ahead, left, dist2 = _goal_geometry(inp.pose, inp.target)
    w = jnp.clip(2.0 * p.v_max * left / jnp.maximum(dist2, 1e-12), -p.w_max, p.w_max)
    w = jnp.where(ahead < 0, _full_turn_towards(left, dist2, inp.sim), w)
    return _speed(inp.sim, w, p.v_max)


def planned(inp: ControllerInput) -> Array:
    """Follow a planned path by line of sight: steer as :func:`goal_reaching` does, for the
    farthest waypoint of the path that the robot sees (``target``: :func:`lrcam.env`'s
    :func:`~lrcam.env.controller_input` picks it), so a robot pushed off its path by a safety
    layer heads for the point of the path it can reach straight, never through a wall."""
    return goal_reaching(inp._replace(goal=inp.target))


def stationary(inp: ControllerInput) -> Array:
    """Stand still (a parked robot, or a human who lets go of the joystick)."""
    return jnp.zeros(inp.pose.shape[:-1] + (2,), inp.pose.dtype)


# Registry: id = position in this list. Order of the built-ins is part of the file formats.
# "wanderer" steers like "goal"; the simulator makes its goal a ring of waypoints
# (lrcam.env: it heads for the current one, takes the next on arrival, and never arrives).
_REGISTRY: list[tuple[str, ControllerFn]] = [
    ("goal", goal_reaching),
    ("path", pure_pursuit),
    ("stationary", stationary),
    ("wanderer", goal_reaching),
    ("planned", planned),
]
WANDERER = 3  # the wanderer's id (the simulator treats it apart)
PLANNED = 4  # a planned path, followed by line of sight (the simulator picks its target)


def controller_names() -> list[str]:
    return [name for name, _ in _REGISTRY]


def controller_id(name: str) -> int:
    names = controller_names()
    if name not in names:
        raise ValueError(f"unknown controller {name!r} (known: {', '.join(names)})")
    return names.index(name)


def register_controller(name: str, fn: ControllerFn) -> int:
    """Add a user's batched controller; returns its id. Re-registering a name replaces it.

    Register before the first jit-compiled step: compiled functions do not see later changes.
    """
    if not name or not isinstance(name, str):
        raise ValueError(f"controller name must be a non-empty string, got {name!r}")
    for i, (existing, _) in enumerate(_REGISTRY):
        if existing == name:
            _REGISTRY[i] = (name, fn)
            return i
    _REGISTRY.append((name, fn))
    return len(_REGISTRY) - 1


def current_waypoint(waypoints: Array, index: Array) -> Array:
    """Waypoint ``index`` of each robot's path [B, N, 2]."""
    return jnp.take_along_axis(waypoints, index[..., None, None], axis=-2)[..., 0, :]


def last_waypoint(waypoints: Array) -> Array:
    """Index of each path's last waypoint before its padding [...] (a path is padded by
    repeating its last waypoint, so the first of the trailing copies)."""
    w = waypoints.shape[-2]
    moves = jnp.any(waypoints[..., 1:, :] != waypoints[..., :-1, :], axis=-1)  # [..., W-1]
    return jnp.max(jnp.where(moves, jnp.arange(1, w), 0), axis=-1)


def advance_waypoints(pose: Array, waypoints: Array, index: Array, lookahead: float,
                      ring: Array | None = None, arrival: float = 0.0) -> Array:
    """Move each robot's waypoint index on once it is within ``lookahead`` (never past the last
    one before the padding, so padding a path by repeating its last waypoint changes nothing).

    Robots in ``ring`` [B, N] (wanderers) cycle instead: on coming within ``arrival`` of their
    current waypoint they take the next one, and the first again after the last."""
    last = waypoints.shape[-2] - 1
    if last == 0:  # a single waypoint (the goal): nothing to advance, skip the gather
        return index
    dist = jnp.linalg.norm(current_waypoint(waypoints, index) - pose[..., :2], axis=-1)
    near = dist < lookahead
    along = jnp.where(near & (index < last_waypoint(waypoints)), index + 1, index)
    if ring is None:
        return along
    cycled = jnp.where(dist <= arrival, (index + 1) % (last + 1), index)
    return jnp.where(ring, cycled, along)


def lookahead_point(
    pose: Array, start: Array, waypoints: Array, index: Array, lookahead: float
) -> Array:
    """Pure pursuit's target [B, N, 2]: where the circle of radius ``lookahead`` around the robot
    leaves the current segment (previous waypoint, or the start, to waypoint ``index``); the
    segment's end if the robot is off the path by more than that or the end is inside the circle.
    """
    end = current_waypoint(waypoints, index)
    prev = jnp.take_along_axis(waypoints, jnp.maximum(index - 1, 0)[..., None, None], axis=-2)
    seg_start = jnp.where((index > 0)[..., None], prev[..., 0, :], start[..., :2])
    d = end - seg_start
    f = seg_start - pose[..., :2]
    a = jnp.maximum(jnp.sum(d * d, -1), 1e-12)
    b = jnp.sum(f * d, -1)
    c = jnp.sum(f * f, -1) - lookahead * lookahead
    disc = b * b - a * c
    s = (-b + jnp.sqrt(jnp.maximum(disc, 0.0))) / a  # the far intersection along the segment
    on_path = (disc >= 0) & (s >= 0) & (s <= 1)
    return jnp.where(on_path[..., None], seg_start + s[..., None] * d, end)


def visible_waypoint(waypoints: Array, gap: Array, fallback: Array) -> Array:
    """The farthest waypoint [B, N, 2] of each path whose straight segment from the robot is
    clear (``gap`` [B, N, W] the segments' clearance, already tested: True = clear), else
    ``fallback`` [B, N, 2]."""
    w = waypoints.shape[-2]
    k = jnp.max(jnp.where(gap, jnp.arange(w), -1), axis=-1)
    far = current_waypoint(waypoints, jnp.maximum(k, 0))
    return jnp.where((k >= 0)[..., None], far, fallback)


def default_command(inp: ControllerInput, controller: Array) -> Array:
    """(v, w) [B, N, 2] of each robot's own controller (selected by id, unknown ids stand still)."""
    out = jnp.zeros(inp.pose.shape[:-1] + (2,), jnp.float32)
    for i, (_, fn) in enumerate(_REGISTRY):
        out = jnp.where((controller == i)[..., None], fn(inp), out)
    return out
