"""The ROS-independent core of the team node: the latest input of every robot, the fault rules,
and one control tick through :class:`lrcam.control.ControlStep`.

A ROS 1 or ROS 2 node only converts messages and calls ``set_odometry``, ``set_default`` (from
its subscriber threads) and ``tick`` (from its timer). Times are seconds on the node's clock.

Fault rules (each makes the robot *inactive*: zero command, and the others keep treating its last
known pose as a static obstacle):

- no odometry yet (it is then placed far away, so it is nobody's obstacle);
- the latest odometry message was not usable (NaN/inf, a zero quaternion, absurd coordinates);
  the last usable pose stays the obstacle until a usable message arrives;
- odometry older than ``odom_timeout`` (its stamp's age at the tick);
- odometry that no robot could have produced: a stamp that goes back, a jump faster than v_max
  or a turn faster than w_max since the last reading (conflicting sources, a reset): stopped
  until its readings are consistent for ``odom_timeout`` (a second publisher on the topic
  otherwise switched the filter off without a word);
- no default command yet, or the latest one not finite, or older than ``default_timeout``.

Switched off (:meth:`TeamFilter.set_enabled`, the whole team or one robot), a robot gets its
latest default command as it came, whatever the odometry says (a missing, broken or stale default
still gives zero): the layer steps aside, as Nav2's collision monitor does when disabled. The
others still see it and avoid it.

Delays (``extrapolate``, on by default): each tick passes every pose's age (the tick's time minus
the odometry's stamp) and the odometry's twist to the control step, built with ``cmd_delay``; it
predicts each active robot where it will be when the new command acts, along the commands the
node sent it (:class:`lrcam.control.ControlStep`, "Delays"). What a robot is actually sent when
it differs from the policy's command (switched off, a failed tick) is recorded for that.
"""

from __future__ import annotations

import math
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from lrcam.angles import wrap_angle
from lrcam.compensation import Stamps
from lrcam.config import SimConfig
from lrcam.limits import MAX_COORDINATE_M
from lrcam.robots import limits as robot_limits
from lrcam.ros.kinematics import compose, yaw_from_quaternion

# Where a robot with no odometry yet is placed: far from everything, 100 m apart.
_NOWHERE_M = 1e5
# Consistent odometry: between two readings a robot moves at most v_max and turns at most w_max
# times the time between their stamps, plus this much (wheel odometry's noise and message
# jitter are far below; a second source that agrees with the first within it is harmless).
JUMP_SLACK_M = 0.05
JUMP_SLACK_RAD = 0.2


@dataclass
class _Robot:
    pose: np.ndarray | None = None  # last usable pose in the shared frame
    pose_time: float = -math.inf
    twist: np.ndarray | None = None  # (v, w) measured with the pose (odometry's twist)
    odom_fault: str | None = None  # the latest odometry message was unusable: why
    default: np.ndarray | None = None
    default_time: float = -math.inf
    default_fault: str | None = None
    inconsistent: str | None = None  # the last reading no robot could have produced: why
    settled_at: float = -math.inf  # readings must be consistent up to this stamp to clear it
    v_max: float = math.inf  # its model's limits (a team of mixed models: each its own)
    w_max: float = math.inf


@dataclass(frozen=True)
class TickResult:
    commands: np.ndarray  # [N, 2] (v, w) to send
    overriding: np.ndarray  # [N] bool: the policy replaced the default command
    safety: np.ndarray  # [N] smallest pairwise value (NaN: no pose yet)
    status: list[str]  # "ok" or why the robot is stopped
    warnings: list[str]  # throttled fault messages to log now
    infos: list[str]  # robots whose fault cleared
    errors: list[str]  # throttled: the policy failed this tick (all robots got zero)
    compute_s: float
    poses: np.ndarray  # [N, 3] the poses the policy was given (NaN: no pose yet)
    neighbour: np.ndarray  # [N] each robot's most critical neighbour, -1: none
    enabled: np.ndarray  # [N] bool: the layer filtered this robot (not switched off)
    policy_error: str | None = None  # this tick's policy failure, unthrottled (errors: throttled)


class Throttle:
    """At most one message per key and period; counts what it held back."""

    def __init__(self, period: float) -> None:
        self.period = period
        self.last: dict[Any, float] = {}
        self.held: dict[Any, int] = {}

    def __call__(self, key: Any, now: float) -> int | None:
        """None: stay quiet; otherwise how many were held back since the last one."""
        if now - self.last.get(key, -math.inf) >= self.period:
            self.last[key] = now
            return self.held.pop(key, 0)
        self.held[key] = self.held.get(key, 0) + 1
        return None

    def forget(self, key: Any) -> None:
        self.last.pop(key, None)
        self.held.pop(key, None)


def _twist(twist: tuple[float, float] | None) -> np.ndarray | None:
    """A measured (v, w), or None for none or a non-finite one."""
    if twist is None:
        return None
    try:
        out = np.array([float(twist[0]), float(twist[1])])
    except (TypeError, ValueError, IndexError):
        return None
    return out if np.all(np.isfinite(out)) else None


class TeamFilter:
    """One team's inputs and control ticks. Thread-safe: setters may run concurrently with tick."""

    def __init__(self, sim: SimConfig, robots: Sequence[str], policy: str = "lrcam", *,
                 odom_timeout: float = 0.5, default_timeout: float = 0.5,
                 extrapolate: bool = True, cmd_delay: float = 0.0, warn_period: float = 2.0,
                 origins: dict[str, tuple[float, float, float]] | None = None,
                 policy_options: dict[str, Any] | None = None,
                 control: Any = None) -> None:
        from lrcam.control import ControlStep

        self.robots = list(robots)
        self.n = len(self.robots)
        self.index = {ns: i for i, ns in enumerate(self.robots)}
        self.sim = sim
        self.odom_timeout = float(odom_timeout)
        self.default_timeout = float(default_timeout)
        self.extrapolate = bool(extrapolate)
        origins = origins or {}
        unknown = sorted(set(origins) - set(self.robots))
        if unknown:
            raise ValueError(f"origins names {unknown[0]!r}, which is not one of the robots")
        self.origins = [origins.get(ns, (0.0, 0.0, 0.0)) for ns in self.robots]
        self.control = control if control is not None else ControlStep(
            sim, policy=policy, num_robots=self.n, cmd_delay=cmd_delay, **(policy_options or {}))
        # Delay compensation needs a control step that keeps a history (ControlStep's stamps and
        # record); a stand-in without one (a test double) is given the poses as measured.
        self.predicts = self.extrapolate and callable(getattr(self.control, "record", None))
        self.state = [_Robot(v_max=sim.robot(i).v_max, w_max=sim.robot(i).w_max)
                      for i in range(len(self.robots))]
        self.lock = threading.Lock()
        self.throttle = Throttle(warn_period)
        self.faulty: list[str | None] = [None] * self.n
        self.compute_times: deque[float] = deque(maxlen=6000)
        self.team_enabled = True
        self.robot_enabled = np.ones(self.n, bool)
        self.obstacles: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.obstacle_lock = threading.Lock()
        self.obstacles_in_use = 0  # features the layer holds now

    def set_obstacles(self, source: str, segments: Any = (), circles: Any = ()) -> None:
        """The static obstacles from ``source`` ("file", "map"), replacing that source's last
        ones; the layer keeps the robots clear of all sources' together."""
        seg = np.asarray(segments, np.float64).reshape(-1, 4)
        circ = np.asarray(circles, np.float64).reshape(-1, 3)
        with self.obstacle_lock:  # one change at a time; the ticks go on meanwhile
            self.obstacles[source] = (seg, circ)
            every = list(self.obstacles.values())
            self.control.set_obstacles(np.concatenate([s for s, _ in every]),
                                       np.concatenate([c for _, c in every]))
            self.obstacles_in_use = sum(len(s) + len(c) for s, c in every)

    def set_enabled(self, on: bool, robot: str | int | None = None) -> None:
        """Switch the layer on or off for the whole team (``robot`` None) or for one robot; a
        robot is filtered when both its own switch and the team's are on."""
        with self.lock:
            if robot is None:
                self.team_enabled = bool(on)
            else:
                self.robot_enabled[robot if isinstance(robot, int) else self.index[robot]] = on

    def enabled(self) -> np.ndarray:
        """[N] bool: which robots the layer filters now."""
        with self.lock:
            return self.robot_enabled & self.team_enabled

    def ages(self, now: float) -> tuple[np.ndarray, np.ndarray]:
        """([N] seconds since each robot's odometry stamp, [N] since its default command; inf:
        none yet)."""
        with self.lock:
            return (np.array([now - r.pose_time for r in self.state]),
                    np.array([now - r.default_time for r in self.state]))

    # ------------------------------------------------------------------------------------------
    # inputs (any thread)

    def set_odometry(self, robot: str | int, x: float, y: float,
                     quaternion: tuple[float, float, float, float], t: float,
                     twist: tuple[float, float] | None = None) -> str | None:
        """A new odometry reading taken (or received) at time t, with the (v, w) measured with
        it (optional; a non-finite one counts as none). Returns why it is unusable, or None. An
        unusable reading makes the robot inactive until a usable one arrives."""
        i = robot if isinstance(robot, int) else self.index[robot]
        fault = None
        try:
            x, y = float(x), float(y)
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError(f"position is not finite ({x}, {y})")
            yaw = yaw_from_quaternion(*quaternion)
            pose = compose(self.origins[i], (x, y, yaw))
            if max(abs(pose[0]), abs(pose[1])) > MAX_COORDINATE_M:
                raise ValueError(f"position ({pose[0]:.3g}, {pose[1]:.3g}) is beyond "
                                 f"{MAX_COORDINATE_M:g} m")
            if not math.isfinite(float(t)):
                raise ValueError("time stamp is not finite")
        except (TypeError, ValueError) as err:
            fault = f"odometry unusable: {err}"
        with self.lock:
            r = self.state[i]
            if fault is not None:
                r.odom_fault = fault
                return fault
            jumped = self._inconsistent(r, np.asarray(pose), float(t))
            if jumped is not None:
                r.inconsistent, r.settled_at = jumped, max(float(t), r.pose_time) + \
                    self.odom_timeout
            if float(t) >= r.pose_time:  # an older stamp never replaces a newer pose
                r.pose, r.pose_time = np.asarray(pose), float(t)
                r.twist = _twist(twist)
            r.odom_fault = None
        return None

    def _inconsistent(self, r: _Robot, pose: np.ndarray, t: float) -> str | None:
        """Why a reading cannot follow the robot's last one (a stamp that goes back, a jump
        faster than v_max or a turn faster than w_max), or None: conflicting sources, an
        odometry reset. The robot is then stopped until its readings are consistent for
        ``odom_timeout`` (:meth:`_reason`)."""
        if r.pose is None:
            return None
        dt = t - r.pose_time
        if dt < 0:
            return f"odometry stamp went back {-dt:.3f} s (out of order, or two sources)"
        moved, reach = float(np.hypot(*(pose[:2] - r.pose[:2]))), r.v_max * dt + JUMP_SLACK_M
        turned = abs(wrap_angle(float(pose[2] - r.pose[2])))
        if moved > reach:
            return (f"odometry jumped {moved:.2f} m in {dt:.2f} s, more than the robot can move "
                    f"({reach:.2f} m; two sources, or a reset)")
        if turned > r.w_max * dt + JUMP_SLACK_RAD:
            return (f"odometry turned {turned:.2f} rad in {dt:.2f} s, faster than the robot can "
                    "(two sources, or a reset)")
        return None

    def take_odometry(self, robot: int, msg: Any, now: float,
                      stamp_of: Callable[[Any], float] | None = None) -> str | None:
        """A nav_msgs/Odometry message (ROS 1 or ROS 2: anything with ``pose.pose``), or the
        exception its decoding raised, received at ``now``; ``stamp_of(msg)`` its stamp in
        seconds (None, or an unset stamp of 0: the arrival time is used); its twist
        (``twist.twist``: linear.x, angular.z, in the robot's frame), if it has one, goes with
        the pose. Returns why it could not be read at all (the robot then counts as having
        unusable odometry), or None; an unusable reading (NaN, say) is kept as
        :meth:`set_odometry` keeps it."""
        try:
            if isinstance(msg, Exception):
                raise msg
            t = stamp_of(msg) if stamp_of is not None else 0.0
            p = msg.pose.pose
            q = p.orientation
            reading = (p.position.x, p.position.y, (q.x, q.y, q.z, q.w), t if t > 0 else now)
        except Exception as err:
            reason = f"{type(err).__name__}: {err}"
            self.set_odometry_fault(robot, reason)
            return reason
        try:  # the twist is optional: a message without one is still a pose
            tw = msg.twist.twist
            twist = (float(tw.linear.x), float(tw.angular.z))
        except (AttributeError, TypeError, ValueError):
            twist = None
        self.set_odometry(robot, *reading, twist=twist)
        return None

    def set_odometry_fault(self, robot: str | int, reason: str) -> None:
        """The latest odometry message could not be read at all."""
        i = robot if isinstance(robot, int) else self.index[robot]
        with self.lock:
            self.state[i].odom_fault = f"odometry unusable: {reason}"

    def set_default_fault(self, robot: str | int, reason: str) -> None:
        """The latest default command could not be read at all."""
        i = robot if isinstance(robot, int) else self.index[robot]
        with self.lock:
            self.state[i].default_fault = f"default command unusable: {reason}"

    def set_default(self, robot: str | int, v: float, w: float, t: float) -> str | None:
        """The robot's own controller's latest command. Returns why it is unusable, or None."""
        i = robot if isinstance(robot, int) else self.index[robot]
        try:
            v, w = float(v), float(w)
            fault = None if math.isfinite(v) and math.isfinite(w) else (
                f"default command is not finite (v={v}, w={w})")
        except (TypeError, ValueError) as err:
            fault = f"default command unusable: {err}"
        with self.lock:
            r = self.state[i]
            if fault is None:
                r.default, r.default_time, r.default_fault = np.array([v, w]), float(t), None
            else:
                r.default_fault = fault
        return fault

    # ------------------------------------------------------------------------------------------
    # one control period

    def _reason(self, r: _Robot, now: float) -> str | None:
        if r.pose is None:
            return "no odometry yet" if r.odom_fault is None else r.odom_fault
        if r.odom_fault is not None:
            return r.odom_fault
        if r.inconsistent is not None and r.pose_time < r.settled_at:
            return (f"{r.inconsistent}: stopped until its odometry is consistent for "
                    f"{self.odom_timeout:g} s")
        age = now - r.pose_time
        if age > self.odom_timeout:
            return f"odometry is stale ({age:.2f} s old, timeout {self.odom_timeout:g} s)"
        if age < -self.odom_timeout:
            return f"odometry stamp is {-age:.2f} s in the future (clocks not synchronised?)"
        if r.default_fault is not None:
            return r.default_fault
        if r.default is None:
            return "no default command yet"
        d_age = now - r.default_time
        if self.default_timeout > 0 and d_age > self.default_timeout:
            return f"default command is stale ({d_age:.2f} s old)"
        return None

    def _inputs(self, now: float) -> tuple[Any, ...]:
        """Under the lock: (poses, default, active, known, passed, enabled, reasons, stamps)
        for a tick at ``now``; stamps None without prediction (:attr:`predicts`)."""
        poses = np.zeros((self.n, 3))
        default = np.zeros((self.n, 2))
        active = np.zeros(self.n, bool)
        known = np.zeros(self.n, bool)
        passed = np.zeros((self.n, 2))  # what a switched-off robot gets
        age = np.zeros(self.n)
        twist = np.full((self.n, 2), np.nan)
        reasons: list[str | None] = []
        with self.lock:
            enabled = self.robot_enabled & self.team_enabled
            for i, r in enumerate(self.state):
                if r.default is not None and r.default_fault is None and (
                        self.default_timeout <= 0 or
                        now - r.default_time <= self.default_timeout):
                    passed[i] = r.default
                reason = self._reason(r, now)
                reasons.append(reason)
                if r.pose is None:
                    poses[i] = (_NOWHERE_M + 100.0 * i, _NOWHERE_M, 0.0)
                    continue
                known[i] = True
                poses[i] = r.pose
                if reason is None:
                    active[i] = True
                    assert r.default is not None
                    default[i] = r.default
                    age[i] = now - r.pose_time
                    if r.twist is not None:
                        twist[i] = r.twist
        stamps = Stamps(now, age, twist) if self.predicts else None
        return poses, default, active, known, passed, enabled, reasons, stamps

    def tick(self, now: float) -> TickResult:
        """Commands for every robot at time ``now``. Never raises: a policy failure gives every
        robot a zero command and an error message."""
        t0 = time.perf_counter()
        lim = robot_limits(self.sim, self.n)
        poses, default, active, known, passed, enabled, reasons, stamps = self._inputs(now)
        # lrcam's robots drive forwards only (the HJ game's model): reversing becomes a stop.
        default[:, 0] = np.clip(default[:, 0], 0.0, lim.v_max)
        default[:, 1] = np.clip(default[:, 1], -lim.w_max, lim.w_max)
        errors: list[str] = []
        policy_error = None
        try:
            if stamps is None:
                cmd, over, safety = self.control(poses, default, active)
            else:
                cmd, over, safety = self.control(poses, default, active, stamps=stamps)
                poses = np.asarray(self.control.predicted, np.float64)
            cmd = np.where(active[:, None], cmd, 0.0)
            if not np.all(np.isfinite(cmd)):
                raise FloatingPointError(f"policy returned non-finite commands {cmd.tolist()}")
            safety = np.where(known, np.asarray(safety, np.float64), np.nan)
            over = np.asarray(over, bool) & active & enabled
            neighbour = np.asarray(getattr(self.control, "neighbour", np.full(self.n, -1)))
        except Exception as err:  # a fault of the policy must stop the team, not the node
            policy_error = f"policy failed, all robots stopped: {type(err).__name__}: {err}"
            cmd = np.zeros((self.n, 2))
            over = np.zeros(self.n, bool)
            safety = np.full(self.n, np.nan)
            neighbour = np.full(self.n, -1)
            if self.throttle("policy", now) is not None:
                errors.append(policy_error)
        cmd = np.where(enabled[:, None], cmd, passed)
        if stamps is not None:  # what was sent: switched off, or zeros after a failure
            self.control.record(now, cmd)
        warnings, infos = self._fault_messages(reasons, now)
        dt_compute = time.perf_counter() - t0
        self.compute_times.append(dt_compute)
        status = ["ok" if r is None else r for r in reasons]
        status = [s if on else f"switched off ({s})" for s, on in zip(status, enabled,
                                                                     strict=True)]
        poses = np.where(known[:, None], poses, np.nan)
        return TickResult(cmd, over, safety, status, warnings, infos, errors, dt_compute, poses,
                          neighbour, enabled, policy_error)

    def _fault_messages(self, reasons: list[str | None], now: float
                        ) -> tuple[list[str], list[str]]:
        out: list[str] = []
        infos: list[str] = []
        for i, reason in enumerate(reasons):
            ns = self.robots[i]
            kind = None if reason is None else reason.split(" (")[0].split(":")[0]
            if kind != self.faulty[i]:
                if self.faulty[i] is not None:
                    self.throttle.forget((i, self.faulty[i]))
                if reason is None:
                    infos.append(f"{ns}: inputs ok ({self.faulty[i]}: cleared)")
                self.faulty[i] = kind
            if reason is None:
                continue
            held = self.throttle((i, kind), now)
            if held is not None:
                more = f" ({held} more since the last warning)" if held else ""
                out.append(f"{ns}: zero command: {reason}{more}")
        return out, infos

    def zero_commands(self) -> np.ndarray:
        """The shutdown's commands: zero for every robot."""
        return np.zeros((self.n, 2))

    def compute_summary(self) -> str:
        t = sorted(self.compute_times)
        if not t:
            return "no ticks yet"
        p99 = t[min(len(t) - 1, int(0.99 * len(t)))]
        return (f"tick compute over {len(t)} ticks: median {1e3 * statistics.median(t):.2f} ms, "
                f"p99 {1e3 * p99:.2f} ms, max {1e3 * t[-1]:.2f} ms")


def build_team(cfg: dict[str, Any]) -> TeamFilter:
    """The team filter for resolved team-node settings (:data:`lrcam.ros.settings.TEAM`)."""
    from lrcam.config import load_team
    from lrcam.ros.settings import POLICY

    sim = SimConfig(team=load_team(cfg["profile"], cfg["v_max"], cfg["w_max"]))
    options = {o.name: cfg[o.name] for o in POLICY if cfg.get(o.name) is not None}
    team = TeamFilter(sim, cfg["robots"], cfg["policy"], odom_timeout=cfg["odom_timeout"],
                      default_timeout=cfg["default_timeout"], extrapolate=cfg["extrapolate"],
                      cmd_delay=cfg["cmd_delay"], warn_period=cfg["warn_period"],
                      origins=cfg["origins"], policy_options=options)
    if cfg.get("obstacles"):
        from lrcam.scenarios.custom import load_obstacle_file

        team.set_obstacles("file", *load_obstacle_file(cfg["obstacles"]))
    return team


def warm_up(team: TeamFilter) -> float:
    """Compile the policy before the first tick (JAX compiles on the first call); seconds."""
    t0 = time.perf_counter()
    n = team.n
    poses = np.stack([np.arange(n) * 10.0, np.zeros(n), np.zeros(n)], axis=1)
    team.control(poses, np.zeros((n, 2)), np.ones(n, bool))
    return time.perf_counter() - t0


def rate_warning(team: TeamFilter, rate: float) -> str | None:
    """A warning when the control rate is below the policies' design rate (1 / dt)."""
    if rate < 1.0 / team.sim.dt - 1e-9:
        return (f"rate {rate:g} Hz is below {1.0 / team.sim.dt:g} Hz: the policies' one-step "
                f"safety margins assume a control period of {team.sim.dt:g} s")
    return None
