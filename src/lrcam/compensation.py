"""Delay compensation for a live team (:class:`lrcam.control.ControlStep`): each robot's pose
predicted at the time the command computed now starts to act, from its measured pose, that
pose's age and the commands the control step sent the robot since.

The drive is the simulator's (:mod:`lrcam.latency`), on the real time spans between commands: a
command sent at time s acts from s + ``cmd_delay`` until the next one acts; over such a span of
h seconds the robot drives one constant (v, w), the velocity it drove before moved towards the
command by at most (accel_max h, alpha_max h) (:func:`lrcam.latency.rate_limit`), along the exact
arc (:func:`lrcam.dynamics.unicycle_step`). With spans of one control period that is the
simulator's drive, period for period. A pose stamped inside a span is driven on from its stamp
with that span's velocity, then over every later span up to now + ``cmd_delay``.

A robot whose stamp the history does not reach (the first calls, a pose older than
:data:`HISTORY_S`) is predicted with the measured twist given with its pose (odometry's),
held over its age + ``cmd_delay``, or not moved without one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam.checks import number_in
from lrcam.config import MAX_DELAY_S, RobotProfile
from lrcam.dynamics import unicycle_step
from lrcam.latency import rate_limit
from lrcam.robots import Limits

# How far back the history reaches [s]: a pose older than this is predicted from its twist. The
# ROS nodes stop a robot whose odometry is older than odom_timeout, itself at most 2 s.
HISTORY_S = 2.0
# Segments (commands) kept at most: 6.4 s at 10 Hz, 1.3 s at 50 Hz. A fixed number, so that
# the prediction compiles once.
CAPACITY = 64


@dataclass(frozen=True)
class Stamps:
    """When the poses of one control step were measured.

    ``now`` is the caller's clock at this step [s] (any origin: ROS time, wall time), the time
    the commands returned are sent; ``age`` [N] is now minus each pose's stamp [s] (finite for
    active robots; a negative age, a stamp ahead of the clock, counts as 0); ``twist`` [N, 2],
    optional, the (v, w) measured with each pose (odometry's twist; NaN rows: unknown), used
    only for robots the history does not reach."""

    now: float
    age: Any
    twist: Any = None


class Plan(NamedTuple):
    """The prediction's inputs for one step, for :func:`predict` (float32, fixed shapes)."""

    lead_vel: Array  # [N, 2] the twist of robots the history does not reach (else 0)
    lead_t: Array  # [N] how long they drive it [s] (else 0)
    vel: Array  # [CAPACITY, N, 2] the velocity of each span, newest last (padding: 0)
    span: Array  # [CAPACITY, N] how long of each span each robot drives after its stamp [s]
    first: Array  # () int32: the first span any robot drives (CAPACITY: none)


def idle_plan(n: int) -> Plan:
    """The plan that moves nobody (poses used as measured)."""
    return Plan(jnp.zeros((n, 2), jnp.float32), jnp.zeros(n, jnp.float32),
                jnp.zeros((CAPACITY, n, 2), jnp.float32), jnp.zeros((CAPACITY, n), jnp.float32),
                jnp.asarray(CAPACITY, jnp.int32))


def predict(pose: Array, plan: Plan) -> Array:
    """Poses [N, 3] driven along ``plan``: first the held twist, then each span from
    ``plan.first`` on (jittable; a loop over the spans actually driven)."""
    held = unicycle_step(pose, plan.lead_vel[:, 0], plan.lead_vel[:, 1], plan.lead_t)
    pose = jnp.where(plan.lead_t[:, None] > 0, held, pose)  # the idle plan: poses untouched

    def drive(k: Array, p: Array) -> Array:
        return unicycle_step(p, plan.vel[k, :, 0], plan.vel[k, :, 1], plan.span[k])

    return jax.lax.fori_loop(plan.first, CAPACITY, drive, pose)


@dataclass
class _Segment:
    start: float  # when the command starts to act: sent + cmd_delay [s]
    cmd: np.ndarray  # [N, 2] the commands sent
    end: float = math.nan  # when the next one acts (NaN: still open)
    vel: np.ndarray | None = None  # [N, 2] what the robots drive meanwhile (None: still open)


class CommandHistory:
    """What a control step sent its robots and when, the last :data:`CAPACITY` commands within
    :data:`HISTORY_S`; all times on the caller's clock. Not thread-safe (one caller)."""

    def __init__(self, profile: RobotProfile | Limits, num_robots: int, cmd_delay: float = 0.0
                 ) -> None:
        self.profile, self.n = profile, num_robots
        self.cmd_delay = number_in(cmd_delay, "cmd_delay", 0.0, MAX_DELAY_S)
        self.segments: list[_Segment] = []
        self.before = np.zeros((num_robots, 2))  # what the robots drove before the first span

    def clear(self) -> None:
        """Forget every command (the team restarts)."""
        self.segments.clear()
        self.before = np.zeros((self.n, 2))

    def plan(self, stamps: Stamps, active: np.ndarray) -> Plan:
        """Close the last command's span at now + cmd_delay and plan each active robot's drive
        from its stamp to then; inactive robots are not moved. Raises ValueError for a
        non-finite clock or age of an active robot."""
        now = float(stamps.now)
        age = np.asarray(stamps.age, np.float64).reshape(self.n)
        if not math.isfinite(now) or not np.all(np.isfinite(age[active])):
            raise ValueError("the clock and the ages of active robots' poses must be finite")
        twist = np.zeros((self.n, 2)) if stamps.twist is None else np.asarray(
            stamps.twist, np.float64).reshape(self.n, 2)
        twist = np.where(np.isfinite(twist).all(axis=1, keepdims=True), twist, 0.0)
        self._close(now + self.cmd_delay, twist)
        self._prune(now)
        seen = now - np.maximum(np.where(active, age, 0.0), 0.0)
        segs = self.segments
        known = active & (seen >= segs[0].start) if segs else np.zeros(self.n, bool)
        lead = active & ~known
        span = np.zeros((CAPACITY, self.n))
        vel = np.zeros((CAPACITY, self.n, 2))
        if segs:
            starts = np.array([s.start for s in segs])[:, None]
            ends = np.array([s.end for s in segs])[:, None]
            used = np.clip(ends - np.maximum(starts, seen[None]), 0.0, None) * known[None]
            span[CAPACITY - len(segs):] = used
            vel[CAPACITY - len(segs):] = np.stack([s.vel for s in segs])  # type: ignore[misc]
        driven = np.flatnonzero(span.any(axis=1))
        first = int(driven[0]) if len(driven) else CAPACITY
        lead_t = np.where(lead, now - seen + self.cmd_delay, 0.0)
        return Plan(jnp.asarray(twist * lead[:, None], jnp.float32),
                    jnp.asarray(lead_t, jnp.float32), jnp.asarray(vel, jnp.float32),
                    jnp.asarray(span, jnp.float32), jnp.asarray(first, jnp.int32))

    def record(self, now: float, commands: np.ndarray) -> None:
        """The commands sent at ``now`` [N, 2]: they act from now + cmd_delay. A second record
        for the same ``now`` replaces the first (the caller changed what it sent)."""
        at = float(now) + self.cmd_delay
        cmd = np.array(commands, np.float64).reshape(self.n, 2)
        last = self.segments[-1] if self.segments else None
        if last is not None and last.vel is None and last.start == at:
            last.cmd = cmd
            return
        self._close(at)
        self.segments.append(_Segment(at, cmd))

    def _close(self, at: float, twist: np.ndarray | None = None) -> None:
        """End the open span at ``at``; a gap since the last closed one is a span of its
        command (the robots hold their last command). A clock that went back starts the
        history again; ``twist`` (when given) is what the robots drove before it starts."""
        segs = self.segments
        if segs and at < segs[-1].start:
            segs.clear()
        if segs and segs[-1].vel is None and at == segs[-1].start:
            segs.pop()  # superseded before it acted
        if not segs:
            if twist is not None:
                self.before = twist
            return
        last = segs[-1]
        if last.vel is not None:
            if at <= last.end:
                return
            last = _Segment(last.end, last.cmd)
            segs.append(last)
        prev = segs[-2].vel if len(segs) > 1 else self.before
        last.end = at
        f32 = jnp.float32
        last.vel = np.asarray(rate_limit(self.profile, jnp.asarray(prev, f32),
                                         jnp.asarray(last.cmd, f32), at - last.start),
                              np.float64)

    def _prune(self, now: float) -> None:
        """Drop the spans that ended before now - HISTORY_S and all but the last CAPACITY."""
        segs = self.segments
        while segs and (len(segs) > CAPACITY or segs[0].end <= now - HISTORY_S):
            vel = segs.pop(0).vel
            assert vel is not None
            self.before = vel
