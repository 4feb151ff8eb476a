"""The lrcam team node on ROS 2 (DDS): the ROS 1 node's topics and fault rules
(:class:`lrcam.ros.team.TeamFilter`), ROS 2's names, encoding and QoS (:mod:`lrcam.ros2.wire`).

Per robot ``ns``: reads ``/<ns>/odom`` (nav_msgs/msg/Odometry) and ``/<ns>/cmd_vel_default``
(Twist, or TwistStamped), writes ``/<ns>/cmd_vel`` (Twist, or TwistStamped),
``/<ns>/lrcam/overriding`` (Bool), ``/<ns>/lrcam/safety_value`` (Float32) and
``/<ns>/lrcam/status`` (String) every tick. Readers run in DDS threads; ticks and the shutdown's
zero commands run in the main thread, one after the other. See docs/ros.md.
"""

from __future__ import annotations

import math
import os
import time
from functools import partial
from typing import Any

import numpy as np

from lrcam.ros.team import TeamFilter, Throttle, build_team, rate_warning, warm_up
from lrcam.ros2 import msgs
from lrcam.ros2.wire import Wire, log, spin

STATS_PERIOD_S = 60.0


class Outputs:
    """The four writers of each robot; ``publish`` sends one tick's outputs."""

    def __init__(self, wire: Wire, robots: list[str], cfg: dict[str, Any]) -> None:
        self.robots = robots
        self.cmd_type = msgs.TwistStamped if cfg["cmd_stamped"] else msgs.Twist
        self.writers = [
            (wire.writer(ns, cfg["cmd_topic"], self.cmd_type),
             wire.writer(ns, cfg["overriding_topic"], msgs.Bool),
             wire.writer(ns, cfg["safety_topic"], msgs.Float32),
             wire.writer(ns, cfg["status_topic"], msgs.String))
            for ns in robots]

    def publish(self, cmd: np.ndarray, over: Any, safety: Any, status: list[str],
                now: float) -> None:
        for i, ns in enumerate(self.robots):
            cmd_w, over_w, safety_w, status_w = self.writers[i]
            cmd_w.write(msgs.command(self.cmd_type, cmd[i, 0], cmd[i, 1], now,
                                     f"{ns}/base_footprint"))
            over_w.write(msgs.Bool(data=bool(over[i])))
            safety_w.write(msgs.Float32(data=float(safety[i])))
            status_w.write(msgs.String(data=status[i]))


class TeamNode:
    def __init__(self, wire: Wire, team: TeamFilter, cfg: dict[str, Any], name: str) -> None:
        self.wire, self.team, self.cfg, self.name = wire, team, cfg, name
        self.stamp_from_header = cfg["stamp_source"] == "header"
        default_type = msgs.TwistStamped if cfg["default_stamped"] else msgs.Twist
        self.throttle = Throttle(float(cfg["warn_period"]))
        self.outputs = Outputs(wire, team.robots, cfg)
        self.publish = self.outputs.publish
        for i, ns in enumerate(team.robots):
            wire.reader(ns, cfg["odom_topic"], msgs.Odometry,
                        partial(self._on_odom, i))
            wire.reader(ns, cfg["default_topic"], default_type,
                        partial(self._on_default, i))
        self.last_stats = time.monotonic()

    def _complain(self, key: Any, text: str) -> None:
        held = self.throttle(key, time.monotonic())
        if held is not None:
            log("WARN", self.name, text + (f" ({held} more since the last warning)"
                                           if held else ""))

    def _on_odom(self, i: int, msg: Any, now: float) -> None:
        stamp = (lambda m: msgs.seconds(m.header.stamp)) if self.stamp_from_header else None
        reason = self.team.take_odometry(i, msg, now, stamp)
        if reason is not None:
            self._complain(("odom", i), f"{self.team.robots[i]}: malformed odometry ignored: "
                           f"{reason}")

    def _on_default(self, i: int, msg: Any, now: float) -> None:
        try:
            if isinstance(msg, Exception):
                raise msg
            self.team.set_default(i, *msgs.velocity(msg), now)
        except Exception as err:
            self.team.set_default_fault(i, f"{type(err).__name__}: {err}")
            self._complain(("default", i), f"{self.team.robots[i]}: malformed default command "
                           f"ignored: {type(err).__name__}: {err}")

    def tick(self) -> None:
        now = time.time()
        res = self.team.tick(now)
        try:
            self.publish(res.commands, res.overriding, res.safety, res.status, now)
        except Exception as err:  # a DDS write error must not end the node
            self._complain("write", f"publishing failed: {type(err).__name__}: {err}")
        for text in res.errors:
            log("ERROR", self.name, text)
        for text in res.warnings:
            log("WARN", self.name, text)
        for text in res.infos:
            log("INFO", self.name, text)
        if time.monotonic() - self.last_stats > STATS_PERIOD_S:
            self.last_stats = time.monotonic()
            log("INFO", self.name, self.team.compute_summary())

    def shutdown(self) -> None:
        """Zero commands to every robot, three times, then wait until the reliable readers
        acknowledged them (at most 1 s)."""
        zeros = self.team.zero_commands()
        n = self.team.n
        try:
            for _ in range(3):
                self.publish(zeros, [False] * n, [math.nan] * n,
                             ["stopped: lrcam node shutting down"] * n, time.time())
                time.sleep(0.05)
            self.wire.flush(1.0)
        except Exception as err:
            log("ERROR", self.name, f"could not publish zero commands on shutdown: {err}")
            return
        log("INFO", self.name, f"sent zero commands to {', '.join(self.team.robots)}; "
            f"{self.team.compute_summary()}")


def run(cfg: dict[str, Any], name: str) -> int:
    """``lrcam ros2``: start the node and tick until SIGINT or SIGTERM; the exit code."""
    team = build_team(cfg)
    compile_s = warm_up(team)
    slow = rate_warning(team, cfg["rate"])
    if slow:
        log("WARN", name, slow)
    wire = Wire(cfg["domain_id"])
    node = TeamNode(wire, team, cfg, name)
    log("INFO", name, f"{cfg['policy']} for {', '.join(team.robots)} at {cfg['rate']:g} Hz "
        f"({team.sim.profile.name}, d = {team.sim.danger_radius:g} m; compiled in "
        f"{compile_s:.1f} s); domain {cfg['domain_id']}, CYCLONEDDS_URI="
        f"{os.environ.get('CYCLONEDDS_URI', '(unset)')}; /<ns>/{cfg['odom_topic']} + "
        f"/<ns>/{cfg['default_topic']} -> /<ns>/{cfg['cmd_topic']}")
    try:
        code = spin(cfg["rate"], node.tick)
    finally:
        node.shutdown()
    return code
