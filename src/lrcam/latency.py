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

The layer's side: :func:`present` predicts the state at the time a command computed now will
act (step t + K_c) from the delayed view. For the robots it commands (``spec.filtered``) it
knows what they drove since the view (the commands it sent, through the rate limits: the
simulator records them as driven, :attr:`Timing.drove`) and the commands in flight; for the
others it assumes they keep the speed and turn rate they had when seen. For a team that runs the
layer on every robot the prediction is exact (noise aside), so the HJ guarantee holds as without
delay; docs/hj.md, "Delays", says what it does not cover.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from lrcam.config import RobotProfile, SimConfig
from lrcam.dynamics import unicycle_step

if TYPE_CHECKING:
    from lrcam.env import EnvState
    from lrcam.scenarios.base import EpisodeSpec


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


def clip_command(profile: RobotProfile, command: Array) -> Array:
    """A (v, w) command within the robot's limits: v in [0, v_max], w in [-w_max, w_max]."""
    return jnp.stack([jnp.clip(command[..., 0], 0.0, profile.v_max),
                      jnp.clip(command[..., 1], -profile.w_max, profile.w_max)], axis=-1)


def rate_limit(profile: RobotProfile, vel: Array, target: Array, dt: float) -> Array:
    """(v, w) one period after ``vel`` towards ``target``: each changed by at most
    (accel_max dt, alpha_max dt); ``target`` itself, bit for bit, without limits."""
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
    p = sim.profile
    sent = clip_command(p, command)
    acting = timing.queue[..., 0, :] if sim.cmd_steps else sent
    vel = jnp.where(travelling[..., None], rate_limit(p, timing.vel, acting, sim.dt), 0.0)
    moved = unicycle_step(pose, vel[..., 0], vel[..., 1], sim.dt)
    new_pose = jnp.where(travelling[..., None], moved, pose)
    return new_pose, Timing(vel=vel, past=_push(timing.past, pose),
                            drove=_push(timing.drove, vel), queue=_push(timing.queue, sent))


def view(sim: SimConfig, state: EnvState) -> EnvState:
    """The state as the safety layer is given it: the poses of ``obs_delay`` ago, and of its
    timing what it knows (what its robots drove since, the commands in flight), not the poses
    in between. Without a delay: ``state`` itself."""
    t = state.timing
    if t is None or not sim.obs_steps:
        return state
    return state._replace(pose=t.past[..., 0, :], timing=t._replace(past=t.past[..., :0, :]))


def seen_velocity(sim: SimConfig, timing: Timing) -> Array:
    """(v, w) [B, N, 2] each robot drove when the view was taken (its odometry's twist)."""
    return timing.drove[..., 0, :] if sim.obs_steps else timing.vel


def present(sim: SimConfig, spec: EpisodeSpec, seen: EnvState) -> EnvState:
    """The state at the step a command computed now acts (t + K_c), predicted from the view
    ``seen`` (:func:`view`): its own robots (``spec.filtered``) replay what they drove since the
    view, then the commands in flight through the rate limits; the others keep the (v, w) they
    drove when seen. Robots that do not travel now stand where they were seen. ``seen`` itself
    when the timing is ideal (:attr:`SimConfig.timed` off)."""
    t = seen.timing
    if t is None or not sim.timed:
        return seen
    p = sim.profile
    known = spec.filtered[..., None]
    moving = (seen.status == 0)[..., None]  # lrcam.env.TRAVELLING (env imports this module)
    keep = seen_velocity(sim, t)

    def drive(pose: Array, vel: Array) -> Array:
        return jnp.where(moving, unicycle_step(pose, vel[..., 0], vel[..., 1], sim.dt), pose)

    def replay(pose: Array, drove: Array) -> tuple[Array, None]:
        return drive(pose, jnp.where(known, drove, keep)), None

    def in_flight(c: tuple[Array, Array], command: Array) -> tuple[tuple[Array, Array], None]:
        pose, vel = c
        vel = jnp.where(known, rate_limit(p, vel, command, sim.dt), keep)
        return (drive(pose, vel), vel), None

    pose, _ = jax.lax.scan(replay, seen.pose, jnp.moveaxis(t.drove, -2, 0))
    (pose, vel), _ = jax.lax.scan(in_flight, (pose, jnp.where(known, t.vel, keep)),
                                  jnp.moveaxis(t.queue, -2, 0))
    return seen._replace(pose=pose, timing=t._replace(vel=vel))
