"""The ROS-free cores of ``ros-sim`` and ``ros-goals`` (ROS 1 and ROS 2): simulated unicycles and
the goal-reaching default controller. Times are seconds on the node's clock. See docs/ros.md."""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from typing import Any

import numpy as np

from lrcam.ros.kinematics import arc_step, compose, goal_command, relative, yaw_from_quaternion


def per_robot(limit: float | Sequence[float], n: int) -> list[float]:
    """One limit per robot: ``limit`` for each of ``n``, or the ``n`` given."""
    values = [float(limit)] * n if isinstance(limit, int | float) else [float(x) for x in limit]
    if len(values) != n:
        raise ValueError(f"{len(values)} limits for {n} robots")
    return values


def team_limits(cfg: dict[str, Any], n: int) -> tuple[list[float], list[float], str]:
    """(v_max, w_max) of each of ``n`` robots and the team's models for a log line, from a
    node's ``profile`` setting (one profile, or a comma-separated team: robot i the (i mod k)-th)
    and its ``v_max`` / ``w_max`` overrides."""
    from lrcam.config import SimConfig, load_team
    from lrcam.robots import robots as models

    sim = SimConfig(team=load_team(cfg["profile"], cfg["v_max"], cfg["w_max"]))
    team = models(sim, n)
    return [p.v_max for p in team], [p.w_max for p in team], sim.team_names()


class SimulatedRobots:
    """Unicycles driven by the latest command of each (it acts from when it arrives, clipped to
    the limits; non-finite commands are refused). Thread-safe. ``origins``: the pose of each
    robot's odometry frame in the shared frame (odometry is reported in that frame).
    ``v_max`` / ``w_max``: one limit for every robot, or one each (a team of mixed models)."""

    def __init__(self, robots: Sequence[str], poses: dict[str, tuple[float, float, float]],
                 v_max: float | Sequence[float], w_max: float | Sequence[float], now: float,
                 cmd_timeout: float = 0.0,
                 origins: dict[str, tuple[float, float, float]] | None = None) -> None:
        self.robots = list(robots)
        n = len(self.robots)
        self.v_max, self.w_max = per_robot(v_max, n), per_robot(w_max, n)
        self.cmd_timeout = cmd_timeout
        self.pose = np.array([poses.get(ns, (0.0, float(i), 0.0))
                              for i, ns in enumerate(self.robots)], np.float64)
        origins = origins or {}
        self.origins = [origins.get(ns, (0.0, 0.0, 0.0)) for ns in self.robots]
        self.cmd = np.zeros((n, 2))
        self.t = np.full(n, now)  # time up to which each robot's pose is integrated
        self.cmd_time = np.full(n, now)
        self.lock = threading.Lock()

    def _advance(self, i: int, now: float) -> None:
        dt = max(now - self.t[i], 0.0)
        self.pose[i] = arc_step(self.pose[i], self.cmd[i, 0], self.cmd[i, 1], dt)
        self.t[i] = max(now, self.t[i])

    def command(self, i: int, v: float, w: float, now: float) -> bool:
        """A new command for robot i at ``now``; False (ignored) when it is not finite."""
        v, w = float(v), float(w)
        if not (math.isfinite(v) and math.isfinite(w)):
            return False
        with self.lock:
            self._advance(i, now)
            v_max, w_max = self.v_max[i], self.w_max[i]
            self.cmd[i] = (min(max(v, -v_max), v_max), min(max(w, -w_max), w_max))
            self.cmd_time[i] = now
        return True

    def step(self, now: float) -> tuple[np.ndarray, np.ndarray]:
        """Every robot moved up to ``now``: (odometry poses [N, 3] in each robot's odometry
        frame, commands [N, 2])."""
        with self.lock:
            for i in range(len(self.robots)):
                self._advance(i, now)
                if self.cmd_timeout > 0 and now - self.cmd_time[i] > self.cmd_timeout:
                    self.cmd[i] = 0.0
            poses, cmds = self.pose.copy(), self.cmd.copy()
        odom = np.array([relative(o, tuple(p)) for o, p in zip(self.origins, poses, strict=True)])
        return odom.reshape(-1, 3), cmds


class GoalFollower:
    """Each robot drives to its goals in turn (:func:`lrcam.ros.kinematics.goal_command`); stale
    odometry (or none yet) gives zero. Thread-safe: ``set_pose`` from subscriber threads."""

    def __init__(self, cfg: dict[str, Any], v_max: float | Sequence[float],
                 w_max: float | Sequence[float]) -> None:
        self.cfg = cfg
        self.robots: list[str] = list(cfg["robots"])
        n = len(self.robots)
        self.goals = [cfg["goals"][ns] for ns in self.robots]
        self.next = [0] * n
        self.done = [False] * n
        self.v_max, self.w_max = per_robot(v_max, n), per_robot(w_max, n)
        self.origins = [cfg["origins"].get(ns, (0.0, 0.0, 0.0)) for ns in self.robots]
        self.poses: list[tuple[float, float, float] | None] = [None] * n
        self.times = [0.0] * n
        self.lock = threading.Lock()

    def set_pose(self, i: int, x: float, y: float, q: tuple[float, float, float, float],
                 now: float) -> None:
        """Odometry of robot i (in its odometry frame); raises ValueError when unusable."""
        pose = compose(self.origins[i], (float(x), float(y), yaw_from_quaternion(*q)))
        if not all(math.isfinite(c) for c in pose):
            raise ValueError(f"pose is not finite: {pose}")
        with self.lock:
            self.poses[i], self.times[i] = pose, now

    def commands(self, now: float) -> tuple[list[tuple[float, float]], list[str]]:
        """(v, w) per robot at ``now``, and a log line per goal reached."""
        out: list[tuple[float, float]] = []
        reached_log: list[str] = []
        with self.lock:
            for i, ns in enumerate(self.robots):
                v = w = 0.0
                pose = self.poses[i]
                if pose is not None and now - self.times[i] <= self.cfg["odom_timeout"]:
                    v, w = self._follow(i, ns, pose, reached_log)
                out.append((v, w))
        return out, reached_log

    def _follow(self, i: int, ns: str, pose: tuple[float, float, float],
                log: list[str]) -> tuple[float, float]:
        cfg = self.cfg
        v = w = 0.0
        while not self.done[i]:
            goal = self.goals[i][self.next[i]]
            v, w, reached = goal_command(pose, goal, self.v_max[i], self.w_max[i], cfg["gain"],
                                         cfg["tolerance"])
            if not reached:
                break
            log.append(f"{ns}: reached goal {self.next[i]} at ({goal[0]:g}, {goal[1]:g})")
            self.next[i] += 1
            if self.next[i] == len(self.goals[i]):
                self.next[i] = 0
                self.done[i] = not cfg["cycle"]
            if len(self.goals[i]) == 1 and cfg["cycle"]:
                break  # a single goal, cycled: hold there
        return v, w
