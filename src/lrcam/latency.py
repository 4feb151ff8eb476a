"""Real timing between the safety layer and the motors: delays and rate limits.

Three departures from the paper's ideal loop, each one field (:class:`lrcam.config.SimConfig`
``obs_delay`` and ``cmd_delay``, :class:`lrcam.config.RobotProfile` ``accel_max`` and
``alpha_max``); all off by default, and then nothing here costs a thing (the buffers have
length zero):

- **Observation delay** (K_o periods): the layer decides on the poses of K_o steps ago, as
  odometry reaches a ROS node late. :func:`view` is what a policy is given; the robots' own
  default controllers see the present (their latency is their own).
- **Command delay** (K_c periods): a command computed now acts K_c steps later. Every robot's
  commands wait in flight (:attr:`Timing.queue`), default ones too; at the start the queue
  holds stops, so a robot waits K_c steps before it first moves.
- **Rate limits**: each period a robot's (v, w) changes by at most (accel_max dt,
  alpha_max dt) towards the command acting on it (:func:`rate_limit`), as a velocity smoother
  (nav2's, the motor firmware's) does; a robot that stops (arrives, collides) stops dead.
  In a team of mixed models each robot has its own limits (:func:`lrcam.robots.limits`).

The layer's side, what it is given and how it predicts the present, is :mod:`lrcam.prediction`
(above :mod:`lrcam.env`; this module is below it).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import robots
from lrcam.config import RobotProfile, SimConfig
from lrcam.dynamics import unicycle_step
from lrcam.robots import Limits


class Timing(NamedTuple):
    """What the simulator keeps for delays and rate limits (K_o = ``sim.obs_steps``, K_c =
    ``sim.cmd_steps``; oldest first along the K axis)."""

    vel: Array  # (v, w) each robot drove on the last step [B, N, 2]
    past: Array  # its true poses at the last K_o steps [B, N, K_o, 3]; the oldest is the view
    drove: Array  # (v, w) it drove on each of those steps [B, N, K_o, 2]
    queue: Array  # commands sent and not yet acting [B, N, K_c, 2]


def init(sim: SimConfig, pose: Array) -> Timing:
    """Fresh episodes: every robot at rest at its start, as it was for the last K_o steps, and
    K_c stops in flight."""
    b, n = pose.shape[:2]
    k_o, k_c = sim.obs_steps, sim.cmd_steps
    return Timing(vel=jnp.zeros((b, n, 2), jnp.float32),
                  past=jnp.broadcast_to(pose[..., None, :], (b, n, k_o, 3)),
                  drove=jnp.zeros((b, n, k_o, 2), jnp.float32),
                  queue=jnp.zeros((b, n, k_c, 2), jnp.float32))


def clip_command(profile: RobotProfile | Limits, command: Array) -> Array:
    """A (v, w) command within the robot's limits: v in [0, v_max], w in [-w_max, w_max]
    (``profile``: one model, or each robot's :class:`lrcam.robots.Limits` [N])."""
    return jnp.stack([jnp.clip(command[..., 0], 0.0, profile.v_max),
                      jnp.clip(command[..., 1], -profile.w_max, profile.w_max)], axis=-1)


def rate_limit(profile: RobotProfile | Limits, vel: Array, target: Array, dt: float) -> Array:
    """(v, w) one period after ``vel`` towards ``target``: each changed by at most
    (accel_max dt, alpha_max dt); ``target`` itself, bit for bit, without limits. With each
    robot's :class:`lrcam.robots.Limits` of a mixed team, a robot's unlimited component is
    its target too."""
    if isinstance(profile, Limits) and isinstance(profile.v_max, np.ndarray):
        if not profile.rate_limited:
            return target
        per_robot = np.stack([profile.accel_max * dt, profile.alpha_max * dt], axis=-1)
        limited = vel + jnp.clip(target - vel, -per_robot, per_robot)
        return jnp.where(np.isfinite(per_robot), limited, target)
    if not (math.isfinite(profile.accel_max) or math.isfinite(profile.alpha_max)):
        return target
    bound = jnp.asarray([profile.accel_max * dt, profile.alpha_max * dt], vel.dtype)
    return vel + jnp.clip(target - vel, -bound, bound)


def _push(buffer: Array, item: Array) -> Array:
    """``buffer`` [..., K, D] with its oldest entry dropped and ``item`` [..., D] appended."""
    if buffer.shape[-2] == 0:
        return buffer
    return jnp.concatenate([buffer[..., 1:, :], item[..., None, :]], axis=-2)


def advance(sim: SimConfig, timing: Timing, pose: Array, command: Array, travelling: Array
            ) -> tuple[Array, Timing]:
    """One period of the robots' drive: ``command`` [B, N, 2] joins the queue, the command due
    now acts through the rate limits, travelling robots move along the exact arc of what they
    drive (others stand). Returns (pose [B, N, 3], the timing of the next step)."""
    p = robots.limits(sim, pose.shape[-2])
    sent = clip_command(p, command)
    acting = timing.queue[..., 0, :] if sim.cmd_steps else sent
    vel = jnp.where(travelling[..., None], rate_limit(p, timing.vel, acting, sim.dt), 0.0)
    moved = unicycle_step(pose, vel[..., 0], vel[..., 1], sim.dt)
    new_pose = jnp.where(travelling[..., None], moved, pose)
    return new_pose, Timing(vel=vel, past=_push(timing.past, pose),
                            drove=_push(timing.drove, vel), queue=_push(timing.queue, sent))
