"""The control-step API: filter one team's commands, one control period at a time.

This is what a robot integration (the ROS node, or your own loop) calls::

    from lrcam.control import ControlStep
    step = ControlStep(SimConfig(), policy="lrcam", num_robots=4)
    commands, overriding, safety = step(poses, default_commands)

``poses`` [N, 3] are the robots' measured (x, y, theta) in a shared world frame (REP-103),
``default_commands`` [N, 2] the (v, w) each robot's own controller wants. It returns the
commands to send, who was overridden, and each robot's smallest pairwise safety value. Robots
marked inactive (stale or broken odometry) get a zero command and stay in the picture as static
obstacles at their last pose. Static obstacles (walls, a map: :meth:`ControlStep.set_obstacles`)
are kept clear of as in simulation (:mod:`lrcam.shield.scene`). Measured poses are used as
they are: no simulated noise.

**Delays.** Odometry arrives late and a command acts late. Pass ``stamps=Stamps(now, age,
twist)`` (:class:`lrcam.compensation.Stamps`: the caller's clock [s], each pose's age [N] s,
optionally the measured (v, w) [N, 2]) and build the step with ``cmd_delay`` (seconds from
sending a command to its acting, default 0): each active robot's pose is then predicted at now
+ cmd_delay, when the command computed now starts to act, by driving it from its stamp along
the commands this step sent it (kept with their times, :mod:`lrcam.compensation`; through the
profile's rate limits, on arcs of the real time spans), and the policy decides on the predicted
poses. A robot whose stamp the history does not reach is moved with its twist, or not at all.
Pass stamps on every call or on none; when the caller sends a robot something else than the
step returned (switched off, a failed step), it says so with :meth:`ControlStep.record`.
Without stamps the poses are used as measured and nothing is recorded.

After a call, ``step.neighbour`` [N] names each robot's most critical neighbour (the j of its
smallest V_ij; -1 when there is no other robot), the partner its safety value belongs to, and
``step.predicted`` [N, 3] holds the poses the policy decided on.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from lrcam import env, robots
from lrcam import reachability as hj
from lrcam.checks import positive_int
from lrcam.compensation import CommandHistory, Plan, Stamps, idle_plan, predict
from lrcam.config import SimConfig
from lrcam.env import FROZEN, TRAVELLING, EnvState, EpisodeStats
from lrcam.obstacles import Obstacles
from lrcam.obstacles import pad as pad_obstacles
from lrcam.obstacles import stack as stack_obstacles
from lrcam.policies import make_policy
from lrcam.protocol import PolicyInput
from lrcam.scenarios.base import finish_spec
from lrcam.shield.frame import pair_states
from lrcam.shield.team import TeamTables, load_team_tables


class ControlStep:
    """A policy wrapped for a live team of ``num_robots`` robots (one episode, B = 1)."""

    def __init__(self, sim: SimConfig, policy: str = "lrcam", num_robots: int = 2,
                 cmd_delay: float = 0.0, **options: Any) -> None:
        positive_int(num_robots, "num_robots")
        self.sim = dataclasses.replace(sim, pos_noise=0.0, heading_noise=0.0)
        self.n = num_robots
        self.limits = robots.limits(self.sim, num_robots)  # one model: its floats
        self.history = CommandHistory(self.limits, num_robots, cmd_delay)
        opts = {k: v for k, v in options.items() if v is not None}
        self.policy = make_policy(policy, self.sim, **opts)
        self.table: hj.ValueTable | TeamTables = (
            load_team_tables(self.sim)[0] if self.sim.mixed_models
            else hj.load_table(self.sim.profile, self.sim.danger_radius, progress=False))
        zeros = jnp.zeros((1, num_robots, 2), jnp.float32)
        start = jnp.zeros((1, num_robots, 3), jnp.float32)
        self.spec = finish_spec(self.sim, start, zeros, jnp.zeros((1, num_robots), jnp.int32),
                                jnp.zeros((1, num_robots), bool), True, time_limit=1e9)
        self.key = jax.random.key(0)
        self.neighbour = np.full(num_robots, -1)
        self.predicted = np.full((num_robots, 3), np.nan)
        self.reset()
        p = self.policy
        act: Any = p.act
        sim, spec, table, n = self.sim, self.spec, self.table, num_robots

        def state_of(poses: jax.Array, active: jax.Array, key: jax.Array) -> EnvState:
            status = jnp.where(active, TRAVELLING, FROZEN)[None].astype(jnp.int32)
            stats = EpisodeStats(jnp.zeros((1, n), jnp.int32), jnp.zeros((1, n), jnp.int32),
                                 jnp.full((1, n), jnp.nan), jnp.full((1,), jnp.inf),
                                 jnp.zeros((1, n), bool), jnp.full((1,), jnp.inf))
            return EnvState(pose=poses[None], status=status, waypoint=jnp.zeros((1, n), jnp.int32),
                            step=jnp.zeros((1,), jnp.int32), key=key, stats=stats)

        def safety_of(state: EnvState) -> tuple[jax.Array, jax.Array]:
            """Each robot's smallest V over its neighbour slots and the robot it belongs to."""
            _, v, nb = pair_states(sim, spec, state, table)
            k = jnp.argmin(v[0], axis=-1)
            return jnp.min(v[0], axis=-1), jnp.take_along_axis(nb.robot[0], k[:, None], -1)[:, 0]

        # One compiled call per control step: state, policy and safety values together, from
        # one neighbour search.
        def fused(params: Any, poses: jax.Array, plan: Plan, default: jax.Array,
                  active: jax.Array, key: jax.Array, memory: Any, obs: Obstacles) -> tuple:
            poses = predict(poses, plan)
            state = state_of(poses, active, key)
            here = spec._replace(obstacles=obs)
            with env.sharing_neighbours():
                cmd, over, memory = act(params, PolicyInput(sim, here, state, default[None]),
                                        memory, key)
                return cmd[0], over[0], safety_of(state), memory, poses

        self._fused = jax.jit(fused) if p.jittable else None
        self._state_of = state_of
        self._safety = jax.jit(safety_of)
        self._predict = jax.jit(predict)

    def set_obstacles(self, segments: Any = (), circles: Any = ()) -> None:
        """The static obstacles the layer keeps the robots clear of from now on (walls and
        polygon edges [S, 4], pillars [C, 3], world frame; :mod:`lrcam.obstacles`), replacing
        the previous ones; none: robots against each other only. The features are padded to a
        power of two (at least 16), so a map that changes a little compiles nothing new; a
        new size is compiled here, before the obstacles take over, so a call from another
        thread never holds up the control steps (they go on with the old obstacles)."""
        seg = np.asarray(segments, np.float64).reshape(-1, 4)
        circ = np.asarray(circles, np.float64).reshape(-1, 3)
        for name, a in (("obstacle segments", seg), ("pillars", circ)):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be finite numbers")
        obs = stack_obstacles([(seg, circ)])
        if len(seg) or len(circ):
            obs = pad_obstacles(obs, _capacity(len(seg)), _capacity(len(circ)))
        if self._fused is not None:  # compile for the new shapes, off the control steps
            n, p = self.n, self.policy
            far = jnp.stack([jnp.arange(n) * 1e3, jnp.zeros(n), jnp.zeros(n)], axis=1)
            self._fused(p.params, far.astype(jnp.float32), idle_plan(n),
                        jnp.zeros((n, 2), jnp.float32), jnp.ones(n, bool), jax.random.key(0),
                        self.memory, obs)
        self.spec = self.spec._replace(obstacles=obs)

    def reset(self) -> None:
        """Forget the policy's history and the commands sent (call when the team restarts)."""
        self.history.clear()
        p = self.policy
        self.memory = p.init(p.params, self.sim, self.spec)
        if p.reset is not None:
            p.reset(self.sim, self.spec)

    def __call__(self, poses: Any, default_commands: Any, active: Any = None,
                 stamps: Stamps | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(commands [N, 2], overridden [N], safety [N]) for measured ``poses`` [N, 3] and the
        ``default_commands`` [N, 2]; inactive robots get zero and stand as obstacles where
        measured. With ``stamps`` the active robots' poses are first predicted at now +
        cmd_delay and the commands returned are recorded as sent at ``stamps.now``
        (module docstring, "Delays"). Raises ValueError for a non-finite pose, age or clock
        of an active robot."""
        poses = np.asarray(poses, np.float64).reshape(self.n, 3)
        default = np.asarray(default_commands, np.float64).reshape(self.n, 2)
        act = np.ones(self.n, bool) if active is None else np.asarray(active, bool)
        if not np.all(np.isfinite(poses[act])):
            raise ValueError("poses of active robots must be finite")
        poses = np.where(np.isfinite(poses), poses, 0.0)
        plan = idle_plan(self.n) if stamps is None else self.history.plan(stamps, act)
        self.key, sub = jax.random.split(self.key)
        p = self.policy
        pj = jnp.asarray(poses, jnp.float32)
        if self._fused is not None:
            cmd, over, safety, self.memory, seen = self._fused(
                p.params, pj, plan, jnp.asarray(default, jnp.float32), jnp.asarray(act), sub,
                self.memory, self.spec.obstacles)
        else:
            seen = self._predict(pj, plan) if stamps is not None else pj
            state = self._state_of(seen, jnp.asarray(act), sub)
            inp = PolicyInput(self.sim, self.spec, state, jnp.asarray(default[None], jnp.float32))
            cmd, over, self.memory = p.act(p.params, inp, self.memory, sub)
            cmd, over, safety = cmd[0], over[0], self._safety(state)
        safety, nearest = safety
        self.neighbour = np.where(np.isfinite(np.asarray(safety)), np.asarray(nearest), -1)
        self.predicted = np.where(act[:, None], np.asarray(seen, np.float64), poses)
        cmd = np.array(cmd, np.float64)
        over = np.asarray(over, bool) & act
        lim = self.limits
        cmd[:, 0] = np.clip(cmd[:, 0], 0.0, lim.v_max)
        cmd[:, 1] = np.clip(cmd[:, 1], -lim.w_max, lim.w_max)
        cmd[~act] = 0.0
        if stamps is not None:
            self.history.record(stamps.now, cmd)
        return cmd, over, np.asarray(safety, np.float64)

    def record(self, now: float, commands: Any) -> None:
        """The commands [N, 2] actually sent at ``now`` where they differ from what the call
        at ``now`` returned (a robot the caller switched off, zeros after a failed call): the
        prediction drives the robots along these. Only with stamps."""
        self.history.record(now, np.asarray(commands, np.float64).reshape(self.n, 2))


def _capacity(count: int) -> int:
    """Feature slots for ``count`` features: a power of two, at least 16 (none: 0)."""
    return 0 if count == 0 else max(16, 1 << (count - 1).bit_length())
