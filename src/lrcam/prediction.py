"""The safety layer's side of real timing (:mod:`lrcam.latency`): what it is given on a step
(:func:`view`) and the present it predicts from that (:func:`present`).

:func:`present` predicts the state at the time a command computed now will act (step t + K_c)
from the delayed view. For the robots the layer commands (``spec.filtered``) it knows what they
drove since the view (the commands it sent, through the rate limits: the simulator records them
as driven, :attr:`lrcam.latency.Timing.drove`) and the commands in flight; for the others it
assumes they keep the speed and turn rate they had when seen. For a team that runs the layer on
every robot the prediction is exact (noise aside), so the HJ guarantee holds as without delay;
docs/hj.md, "Delays", says what it does not cover.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from lrcam import robots
from lrcam.config import SimConfig
from lrcam.dynamics import unicycle_step
from lrcam.env import TRAVELLING, EnvState
from lrcam.latency import Timing, rate_limit
from lrcam.scenarios.base import EpisodeSpec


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
    p = robots.limits(sim, seen.pose.shape[-2])
    known = spec.filtered[..., None]
    moving = (seen.status == TRAVELLING)[..., None]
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
