"""Plain-numpy geometry for the ROS layer: quaternion <-> yaw, the unicycle arc, frame changes and
the goal-reaching steering law. No ROS and no JAX here, so a ROS 2 node can reuse all of it."""

from __future__ import annotations

import math

import numpy as np

from lrcam.angles import wrap_angle

# A quaternion whose norm is below this is not a rotation (all zeros is a common "unset" value).
MIN_QUATERNION_NORM = 1e-3


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """The yaw (rotation about z, REP-103) of the rotation given by a quaternion.

    The quaternion need not be normalised. For a rotation that is not purely about z (a robot on
    a slope), this is the heading of the body x axis projected on the ground plane, which is what
    a planar model needs. Raises ValueError for a non-finite or (near) zero quaternion.
    """
    q = (float(x), float(y), float(z), float(w))
    if not all(math.isfinite(c) for c in q):
        raise ValueError(f"quaternion is not finite: {q}")
    norm = math.sqrt(sum(c * c for c in q))
    if norm < MIN_QUATERNION_NORM:
        raise ValueError(f"quaternion has (near) zero norm {norm:.3g}: not a rotation")
    x, y, z, w = (c / norm for c in q)
    # The first column of the rotation matrix is the body x axis in the world frame; its ground
    # projection (r00, r10) gives the heading. This is atan2 of the ZYX-Euler yaw formula.
    r00 = 1.0 - 2.0 * (y * y + z * z)
    r10 = 2.0 * (x * y + w * z)
    if abs(r00) < 1e-12 and abs(r10) < 1e-12:
        raise ValueError("body x axis is vertical: yaw is undefined")
    return math.atan2(r10, r00)


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``yaw`` about z."""
    half = 0.5 * float(yaw)
    return 0.0, 0.0, math.sin(half), math.cos(half)


def arc_step(pose: np.ndarray, v: np.ndarray, w: np.ndarray, dt: np.ndarray | float) -> np.ndarray:
    """Poses ``[..., 3]`` moved exactly along the unicycle arc with constant (v, w) for dt.

    The chord form ``v dt sinc(w dt / 2)`` along ``theta + w dt / 2`` is the closed-form arc and
    stays exact as w -> 0 (the same model as :func:`lrcam.dynamics.unicycle_step`).
    """
    pose = np.asarray(pose, np.float64)
    v, w, dt = np.asarray(v, np.float64), np.asarray(w, np.float64), np.asarray(dt, np.float64)
    theta = pose[..., 2]
    half = 0.5 * w * dt
    chord = v * dt * np.sinc(half / np.pi)
    mid = theta + half
    out = np.empty(np.broadcast_shapes(pose.shape, np.shape(chord) + (3,)))
    out[..., 0] = pose[..., 0] + chord * np.cos(mid)
    out[..., 1] = pose[..., 1] + chord * np.sin(mid)
    out[..., 2] = wrap_angle(theta + w * dt)
    return out


def compose(origin: tuple[float, float, float], pose: tuple[float, float, float]
            ) -> tuple[float, float, float]:
    """``pose`` given in a frame whose own pose in the world is ``origin``, in world coordinates.

    Used for robots whose odometry frame starts where they were switched on (TurtleBot3 wheel
    odometry): origin is where that was, in the shared frame.
    """
    ox, oy, oth = origin
    x, y, th = pose
    c, s = math.cos(oth), math.sin(oth)
    return ox + c * x - s * y, oy + s * x + c * y, wrap_angle(oth + th)


def relative(origin: tuple[float, float, float], pose: tuple[float, float, float]
             ) -> tuple[float, float, float]:
    """The inverse of :func:`compose`: a world ``pose`` in the frame whose pose is ``origin``."""
    ox, oy, oth = origin
    x, y, th = pose
    c, s = math.cos(oth), math.sin(oth)
    dx, dy = x - ox, y - oy
    return c * dx + s * dy, c * dy - s * dx, wrap_angle(th - oth)


def goal_command(pose: tuple[float, float, float], goal: tuple[float, float], v_max: float,
                 w_max: float, gain: float, tolerance: float) -> tuple[float, float, bool]:
    """The goal-reaching default controller of the simulator, for one robot: drive at v_max and
    turn by ``w = gain * sin(bearing error)`` (saturated at w_max), a full turn when the goal is
    behind, onto the arc through the goal at w_max where the turning circle holds the goal
    more than ``tolerance`` inside it (the simulator's ``_onto_the_arc``: at v_max the robot
    would circle the goal for ever); stop within ``tolerance`` of the goal. Returns (v, w,
    reached)."""
    x, y, th = pose
    dx, dy = goal[0] - x, goal[1] - y
    dist = math.hypot(dx, dy)
    if dist < tolerance:
        return 0.0, 0.0, True
    c, s = math.cos(th), math.sin(th)
    ahead, left = c * dx + s * dy, c * dy - s * dx
    if ahead < 0.0:
        w = w_max if left >= 0.0 else -w_max
    else:
        w = min(max(gain * left / dist, -w_max), w_max)
    rho = v_max / w_max
    if rho > tolerance and math.hypot(ahead, abs(left) - rho) < rho - tolerance:
        return w_max * dist * dist / (2.0 * abs(left)), math.copysign(w_max, left), False
    return v_max, w, False
