"""Unicycle (Dubins car) kinematics and the pairwise relative state, as pure array functions.

Poses are ``(..., 3)`` arrays ``(x, y, theta)`` in a world frame that follows ROS REP-103: x
forward, y left, angles counter-clockwise positive. A positive turn rate therefore turns a robot
to its *left*.

Relative state convention (used everywhere in lrcam): agent j seen from agent i's body frame,

    x_ij = (R(-theta_i) (p_j - p_i),  wrap(theta_j - theta_i)),

so agent i sits at the origin facing +x, as in the air3d game whose relative dynamics the paper
writes (its eq. for the Dubins relative dynamics):

    px' = -v + v cos(th) + w_i py,   py' = v sin(th) - w_i px,   th' = w_j - w_i.

Note: the paper's own equation for the relative coordinates rotates ``p_i - p_j`` by ``theta_j``,
which contradicts those dynamics (with it, px' would not contain ``-v + v cos th``); we follow the
dynamics, which is what the HJ value function is computed for.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from lrcam.angles import wrap_angle


def unicycle_step(pose: Array, v: Array, w: Array, dt: float | Array) -> Array:
    """Integrate the unicycle exactly over one step with constant (v, w): an arc, not Euler.

    Uses the chord form ``dp = v dt sinc(w dt / 2) (cos, sin)(theta + w dt / 2)``, which equals
    the closed-form arc ``(v/w)(sin(th + w dt) - sin th, cos th - cos(th + w dt))`` and stays
    exact and finite as w -> 0 (jnp.sinc is the normalised sinc, hence the division by pi).
    """
    theta = pose[..., 2]
    half = 0.5 * w * dt
    chord = v * dt * jnp.sinc(half / jnp.pi)
    mid = theta + half
    x = pose[..., 0] + chord * jnp.cos(mid)
    y = pose[..., 1] + chord * jnp.sin(mid)
    return jnp.stack([x, y, wrap_angle(theta + w * dt)], axis=-1)


def relative_state(pose_i: Array, pose_j: Array) -> Array:
    """x_ij: pose j in the body frame of pose i. Broadcasts over leading axes."""
    dx = pose_j[..., 0] - pose_i[..., 0]
    dy = pose_j[..., 1] - pose_i[..., 1]
    c = jnp.cos(pose_i[..., 2])
    s = jnp.sin(pose_i[..., 2])
    px = c * dx + s * dy
    py = -s * dx + c * dy
    return jnp.stack([px, py, wrap_angle(pose_j[..., 2] - pose_i[..., 2])], axis=-1)


def reversed_relative_state(x: Array) -> Array:
    """x_ji from x_ij [..., 3]: pose i in the body frame of pose j, as :func:`relative_state`
    gives it for the same two poses."""
    c, s = jnp.cos(x[..., 2]), jnp.sin(x[..., 2])
    return jnp.stack([-(c * x[..., 0] + s * x[..., 1]), s * x[..., 0] - c * x[..., 1],
                      -x[..., 2]], axis=-1)


def pairwise_relative_states(observer_pose: Array, observed_pose: Array) -> Array:
    """All x_ij for a team: ``[..., N, 3] x [..., N, 3] -> [..., N, N, 3]`` (row i, column j).

    ``observer_pose`` is what each robot knows of itself, ``observed_pose`` what it sees of the
    others (possibly noisy). The diagonal is meaningless and left as computed.
    """
    return relative_state(observer_pose[..., :, None, :], observed_pose[..., None, :, :])
