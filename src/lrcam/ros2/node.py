"""The lrcam team node on ROS 2 (DDS): the ROS 1 node's topics and fault rules
(:class:`lrcam.ros.team.TeamFilter`), ROS 2's names, encoding and QoS (:mod:`lrcam.ros2.wire`).

Per robot ``ns``: reads ``/<ns>/odom`` (nav_msgs/msg/Odometry) and ``/<ns>/cmd_vel_default``
(Twist, or TwistStamped), writes ``/<ns>/cmd_vel`` (Twist, or TwistStamped),
``/<ns>/lrcam/overriding`` (Bool), ``/<ns>/lrcam/safety_value`` (Float32) and
``/<ns>/lrcam/status`` (String) every tick, and the node's ``/<node>/state`` (String, JSON:
:mod:`lrcam.ros.monitor`). Readers run in DDS threads; ticks and the shutdown's zero commands run
in the main thread, one after the other. This is the ``cyclone`` backend: no ROS install needed,
but not a node of the ROS 2 graph (no parameter services, toggle, markers or diagnostics: those
are the ``rclpy`` backend's, :mod:`lrcam.ros2.rclpy_node`). See docs/ros.md.
"""

from __future__ import annotations

import json
import math
import os
import time
from functools import partial
from typing import Any

import numpy as np

from lrcam.ros.monitor import Monitor
from lrcam.ros.team import TeamFilter, Throttle, build_team, rate_warning, warm_up
from lrcam.ros2 import msgs
from lrcam.ros2.wire import Wire, log, matched_readers, spin

STATS_PERIOD_S = 60.0
# How long the shutdown waits for the reliable readers' acknowledgements, all robots together.
ACK_TIMEOUT_S = 1.0


class Outputs:
    """The four writers of each robot; ``publish`` sends one tick's outputs."""

    def __init__(self, wire: Wire, robots: list[str], cfg: dict[str, Any]) -> None:
        self.robots = robots
        self.cmd_type = msgs.TwistStamped if cfg["cmd_stamped"] else msgs.Twist
        self.names = [cfg["cmd_topic"], cfg["overriding_topic"], cfg["safety_topic"],
                      cfg["status_topic"]]
        self.writers = [
            (wire.writer(ns, cfg["cmd_topic"], self.cmd_type),
             wire.writer(ns, cfg["overriding_topic"], msgs.Bool),
             wire.writer(ns, cfg["safety_topic"], msgs.Float32),
             wire.writer(ns, cfg["status_topic"], msgs.String))
            for ns in robots]

    def publish(self, cmd: np.ndarray, over: Any, safety: Any, status: list[str],
                now: float) -> None:
        for i in range(len(self.robots)):
            self.publish_one(i, cmd[i], over[i], safety[i], status[i], now)

    def publish_one(self, i: int, cmd: Any, over: Any, safety: Any, status: str,
                    now: float) -> None:
        """Robot ``i``'s four outputs."""
        self.write_command(i, cmd, now)
        self.write_monitoring(i, over, safety, status)

    def write_command(self, i: int, cmd: Any, now: float) -> None:
        self.writers[i][0].write(msgs.command(self.cmd_type, cmd[0], cmd[1], now,
                                              f"{self.robots[i]}/base_footprint"))

    def write_monitoring(self, i: int, over: Any, safety: Any, status: str) -> None:
        _, over_w, safety_w, status_w = self.writers[i]
        over_w.write(msgs.Bool(data=bool(over)))
        safety_w.write(msgs.Float32(data=float(safety)))
        status_w.write(msgs.String(data=status))

    def topic(self, i: int, k: int) -> str:
        """The ROS 2 name of robot ``i``'s ``k``-th output (cmd, overriding, safety, status)."""
        return f"/{self.robots[i]}/{self.names[k].strip('/')}"


class TeamNode:
    def __init__(self, wire: Wire, team: TeamFilter, cfg: dict[str, Any], name: str) -> None:
        self.wire, self.team, self.cfg, self.name = wire, team, cfg, name
        self.stamp_from_header = cfg["stamp_source"] == "header"
        default_type = msgs.TwistStamped if cfg["default_stamped"] else msgs.Twist
        self.throttle = Throttle(float(cfg["warn_period"]))
        self.outputs = Outputs(wire, team.robots, cfg)
        self.publish = self.outputs.publish
        self.monitor = Monitor(team, cfg["summary_period"])
        self.state_writer = wire.writer(name, "state", msgs.String)
        team.set_enabled(cfg["enabled"])
        for ns in cfg["disabled"]:
            team.set_enabled(False, ns)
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
        report = self.monitor(res, now)
        try:
            self.publish(res.commands, res.overriding, res.safety, res.status, now)
            self.state_writer.write(msgs.String(data=json.dumps(report.state)))
        except Exception as err:  # a DDS write error must not end the node
            self._complain("write", f"publishing failed: {type(err).__name__}: {err}")
        for text in res.errors:
            log("ERROR", self.name, text)
        for text in res.warnings:
            log("WARN", self.name, text)
        for text in res.infos:
            log("INFO", self.name, text)
        if report.summary is not None:
            log("INFO", self.name, report.summary)
        if time.monotonic() - self.last_stats > STATS_PERIOD_S:
            self.last_stats = time.monotonic()
            log("INFO", self.name, self.team.compute_summary())

    def shutdown(self) -> None:
        """Zero commands to every robot, three times, then wait until the reliable readers
        acknowledged them (at most ``ACK_TIMEOUT_S`` in all, every robot's writers for the whole
        of it). The log says whose zeros were acknowledged and whose were written but not
        acknowledged (a WARN: a reader that vanished); only a write that failed is an ERROR."""
        zeros = self.team.zero_commands()
        robots = self.team.robots
        out = self.outputs
        sent: set[str] = set()
        cmd_errors: dict[str, str] = {}
        status_errors: dict[str, str] = {}
        for _ in range(3):
            now = time.time()
            for i, ns in enumerate(robots):  # one robot's failure does not stop the others'
                try:
                    out.write_command(i, zeros[i], now)
                    sent.add(ns)
                except Exception as err:
                    cmd_errors.setdefault(ns, f"{type(err).__name__}: {err}")
                try:
                    out.write_monitoring(i, False, math.nan, "stopped: lrcam node shutting down")
                except Exception as err:
                    status_errors.setdefault(ns, f"{type(err).__name__}: {err}")
            time.sleep(0.05)
        for ns, why in cmd_errors.items():
            if ns in sent:
                log("WARN", self.name, f"{ns}: a zero command failed ({why}); another was "
                    f"written")
            else:
                log("ERROR", self.name, f"could not publish zero commands to {ns} on shutdown: "
                    f"{why}")
        for ns, why in status_errors.items():
            log("WARN", self.name, f"{ns}: could not publish the shutdown status: {why}")
        acks = self.wire.flush(ACK_TIMEOUT_S, [w for ws in out.writers for w in ws])
        acked: list[str] = []  # every matched reliable reader acknowledged the zeros
        unread: list[str] = []  # no reader matched: nothing to acknowledge
        unacked: list[str] = []  # some matched reliable reader did not acknowledge them
        late_cmd: list[str] = []
        late_status: list[str] = []
        for i, ns in enumerate(robots):
            if ns not in sent:
                continue
            cmd_w, *others = out.writers[i]
            if acks[cmd_w] is None:
                (unread if matched_readers(cmd_w) == 0 else acked).append(ns)
            else:
                unacked.append(ns)
                late_cmd.append(f"{out.topic(i, 0)}: {acks[cmd_w]}")
            late_status += [f"{out.topic(i, k + 1)}: {acks[w]}"
                            for k, w in enumerate(others) if acks[w] is not None]
        if unacked:
            log("WARN", self.name, f"zero commands to {', '.join(unacked)} written but not "
                f"acknowledged by every reliable reader ({'; '.join(late_cmd)}): a reader that "
                f"vanished without leaving (its process killed, its robot switched off or out "
                f"of reach) stays matched until its lease runs out; acknowledged: "
                f"{', '.join(acked) or 'none'}")
        if late_status:
            log("WARN", self.name, f"shutdown status written but not acknowledged by every "
                f"reliable reader ({'; '.join(late_status)})")
        log("INFO", self.name, f"sent zero commands to "
            f"{', '.join(ns for ns in robots if ns in sent) or 'no robot'} (acknowledged: "
            f"{', '.join(acked) or 'none'}; not acknowledged: {', '.join(unacked) or 'none'}"
            f"{'; no reader: ' + ', '.join(unread) if unread else ''}); "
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
        f"({team.sim.team_names()}, d = {team.sim.danger_radius:g} m; compiled in "
        f"{compile_s:.1f} s); domain {cfg['domain_id']}, CYCLONEDDS_URI="
        f"{os.environ.get('CYCLONEDDS_URI', '(unset)')}; /<ns>/{cfg['odom_topic']} + "
        f"/<ns>/{cfg['default_topic']} -> /<ns>/{cfg['cmd_topic']}")
    try:
        code = spin(cfg["rate"], node.tick)
    finally:
        node.shutdown()
    return code
