"""What the team node is doing, for operators: each robot's mode, its most critical neighbour
and why it was last overridden or stopped (the node's state topic), the periodic one-line log
summary, and the diagnostics of each robot's inputs. ROS-independent, no JAX: the ROS 2 nodes
turn these records into messages (:mod:`lrcam.ros2.rclpy_node`, :mod:`lrcam.ros2.node`).

Modes: ``following`` (the default command went through), ``overriding`` (the policy replaced
it), ``stopped`` (a fault rule of :mod:`lrcam.ros.team` gave zero), ``off`` (the layer is
switched off for this robot: its default passes through unfiltered).
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lrcam.ros.team import TeamFilter, TickResult

MODES = ("following", "overriding", "stopped", "off")


def modes(res: TickResult) -> list[str]:
    """Each robot's mode (:data:`MODES`) in one tick."""
    out = []
    for i, status in enumerate(res.status):
        if not res.enabled[i]:
            out.append("off")
        elif status != "ok":
            out.append("stopped")
        else:
            out.append("overriding" if res.overriding[i] else "following")
    return out


def separations(poses: np.ndarray) -> np.ndarray:
    """[N] each robot's distance to its nearest other robot with a pose (inf: none)."""
    xy = np.asarray(poses, np.float64)[:, :2]
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    d = np.where(np.isnan(d), np.inf, d)
    np.fill_diagonal(d, np.inf)
    return d.min(axis=1) if len(xy) else np.zeros(0)


@dataclass
class Latch:
    """Per robot, the latest event that was not plain following: (its onset, its latest text,
    its kind). It stays after the robot went back to following, so that an operator can still
    see why it was held. An event goes on while its kind stays: overriding for the same
    neighbour, stopped by the same fault rule (the status text changes with the ages it
    quotes), switched off."""

    events: dict[int, tuple[float, str, tuple[Any, ...]]] = field(default_factory=dict)
    was: list[str] = field(default_factory=list)

    def update(self, team: TeamFilter, res: TickResult, mode: list[str], now: float) -> None:
        was = self.was or ["following"] * len(mode)
        for i, m in enumerate(mode):
            if m == "following":
                continue
            if m == "overriding":
                kind: tuple[Any, ...] = (m, int(res.neighbour[i]))
                text = overriding_reason(team, res, i)
            else:
                kind, text = (m, res.status[i].split(" (")[0].split(":")[0]), res.status[i]
            old = self.events.get(i)
            going_on = old is not None and old[2] == kind and was[i] == m
            self.events[i] = (old[0] if going_on and old else now, text, kind)
        self.was = list(mode)


def overriding_reason(team: TeamFilter, res: TickResult, i: int) -> str:
    j = int(res.neighbour[i])
    who = team.robots[j] if 0 <= j < team.n else "nobody"
    return f"overriding: most critical neighbour {who}, safety value {res.safety[i]:.3f}"


def state_record(team: TeamFilter, res: TickResult, mode: list[str], latch: Latch,
                 now: float) -> dict[str, Any]:
    """The state topic's content for one tick (JSON-ready): per robot its mode, most critical
    neighbour and that pair's HJ value, its status and its latched event; ``obstacles``: the
    static obstacle features the layer keeps the robots clear of now (file and map)."""
    robots = []
    for i, ns in enumerate(team.robots):
        j = int(res.neighbour[i])
        value = float(res.safety[i])
        event = latch.events.get(i)
        robots.append({
            "robot": ns, "mode": mode[i],
            "neighbour": team.robots[j] if 0 <= j < team.n else None,
            "value": value if math.isfinite(value) else None,
            "status": res.status[i],
            "latched": None if event is None else {"since": round(event[0], 3),
                                                   "reason": event[1]},
        })
    return {"stamp": round(now, 3), "enabled": bool(team.team_enabled),
            "compute_ms": round(1e3 * res.compute_s, 3),
            "obstacles": int(getattr(team, "obstacles_in_use", 0)), "robots": robots}


@dataclass
class Summary:
    """Counts between two log summaries: override onsets per robot, the least separation
    between two robots (and who), the robots stopped by a fault rule."""

    overrides: dict[int, int] = field(default_factory=dict)
    ticks: int = 0
    least: float = math.inf
    pair: tuple[int, int] = (-1, -1)
    stopped: set[int] = field(default_factory=set)
    was_over: np.ndarray | None = None

    def add(self, res: TickResult, mode: list[str]) -> None:
        self.ticks += 1
        over = np.array([m == "overriding" for m in mode], bool)
        onset = over & ~(self.was_over if self.was_over is not None else np.zeros_like(over))
        for k in np.flatnonzero(onset).tolist():
            self.overrides[k] = self.overrides.get(k, 0) + 1
        self.was_over = over
        sep = separations(res.poses)
        if sep.size and float(sep.min()) < self.least:
            a = int(np.argmin(sep))
            xy = res.poses[:, :2]
            d = np.linalg.norm(xy - xy[a], axis=-1)
            d[a] = np.inf
            self.least, self.pair = float(sep[a]), (a, int(np.nanargmin(d)))
        self.stopped |= {i for i, m in enumerate(mode) if m == "stopped"}

    def line(self, team: TeamFilter, period_s: float) -> str:
        """One log line (the caller starts a new Summary for the next period)."""
        names = team.robots
        over = ", ".join(f"{names[i]} x{k}" for i, k in sorted(self.overrides.items()))
        least = (f"least separation {self.least:.2f} m ({names[self.pair[0]]}, "
                 f"{names[self.pair[1]]})" if math.isfinite(self.least) else
                 "least separation: fewer than two robots with odometry")
        stopped = ", ".join(names[i] for i in sorted(self.stopped)) or "none"
        off = [n for n, on in zip(names, team.enabled(), strict=True) if not on]
        return (f"last {period_s:g} s ({self.ticks} ticks): overrides "
                f"{sum(self.overrides.values())} ({over or 'none'}); {least}; stopped by a "
                f"fault: {stopped}" + (f"; switched off: {', '.join(off)}" if off else ""))


def diagnostics(team: TeamFilter, res: TickResult, mode: list[str], now: float
                ) -> list[tuple[str, int, str, dict[str, str]]]:
    """diagnostic_msgs' content: (name, level 0 OK / 1 WARN / 2 ERROR, message, values) for the
    node (its tick time) and for each robot (its inputs' ages). Overriding is OK: it is the
    layer's job; a robot whose inputs break a fault rule is a WARN (switched off too: its
    inputs are still what they are), a policy failure an ERROR."""
    t = sorted(team.compute_times)
    tick = {"tick_ms": f"{1e3 * res.compute_s:.3f}",
            "tick_median_ms": f"{1e3 * statistics.median(t):.3f}" if t else "nan",
            "tick_p99_ms": f"{1e3 * t[min(len(t) - 1, int(0.99 * len(t)))]:.3f}" if t else "nan",
            "enabled": str(team.team_enabled).lower()}
    failed = res.policy_error
    out = [("lrcam: team filter", 2 if failed else 0, failed or "ticking", tick)]
    odom_age, default_age = team.ages(now)
    for i, ns in enumerate(team.robots):
        level = 0 if res.status[i] in ("ok", "switched off (ok)") else 1
        out.append((f"lrcam: {ns}", level, res.status[i] if level else mode[i], {
            "mode": mode[i],
            "odometry_age_s": f"{odom_age[i]:.3f}" if math.isfinite(odom_age[i]) else "none yet",
            "default_age_s": f"{default_age[i]:.3f}" if math.isfinite(default_age[i])
            else "none yet"}))
    return out


@dataclass(frozen=True)
class Report:
    mode: list[str]
    state: dict[str, Any]
    summary: str | None  # the periodic log line, when one is due


class Monitor:
    """Follows a team's ticks: modes, latched events, and every ``period_s`` (0: never) the
    summary line of the period."""

    def __init__(self, team: TeamFilter, period_s: float) -> None:
        self.team, self.period = team, float(period_s)
        self.latch, self.summary = Latch(), Summary()
        self.since: float | None = None

    def __call__(self, res: TickResult, now: float) -> Report:
        mode = modes(res)
        self.latch.update(self.team, res, mode, now)
        self.summary.add(res, mode)
        line = None
        if self.since is None:
            self.since = now
        elif self.period > 0 and now - self.since >= self.period:
            line = self.summary.line(self.team, now - self.since)
            self.summary, self.since = Summary(), now
        return Report(mode, state_record(self.team, res, mode, self.latch, now), line)
