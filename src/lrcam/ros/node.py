"""The lrcam team node (ROS 1): one node filters the commands of a whole team.

For each robot namespace ``ns`` it subscribes to ``/<ns>/odom`` (nav_msgs/Odometry) and
``/<ns>/cmd_vel_default`` (geometry_msgs/Twist) and publishes, at ``rate`` Hz, ``/<ns>/cmd_vel``
(geometry_msgs/Twist), ``/<ns>/lrcam/overriding`` (std_msgs/Bool), ``/<ns>/lrcam/safety_value``
(std_msgs/Float32) and ``/<ns>/lrcam/status`` (std_msgs/String). The fault rules live in
:class:`lrcam.ros.team.TeamFilter`; this module only converts messages and keeps time.

Threads: rospy runs each subscriber's callback in its own thread, the control loop runs in one
more, and the main thread spins. One lock orders the control loop's publishing against the
shutdown hook, so the zero commands sent on shutdown are the last commands a robot gets.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
import rospy
from geometry_msgs.msg import Twist
from nav_msgs.msg import OccupancyGrid, Odometry
from std_msgs.msg import Bool, Float32, String

from lrcam.ros import settings, topic
from lrcam.ros.loop import exit_code_on_shutdown, spin_at
from lrcam.ros.mapping import MapInput
from lrcam.ros.team import TeamFilter, Throttle, build_team, rate_warning, warm_up

STATS_PERIOD_S = 60.0


def get_private_param(name: str) -> Any:
    return rospy.get_param("~" + name, settings.MISSING)


class TeamNode:
    def __init__(self, team: TeamFilter, cfg: dict[str, Any]) -> None:
        self.team = team
        self.cfg = cfg
        self.rate = float(cfg["rate"])
        self.stamp_from_header = cfg["stamp_source"] == "header"
        self.lock = threading.Lock()
        self.stopping = False
        self.callback_throttle = Throttle(float(cfg["warn_period"]))
        self.throttle_lock = threading.Lock()
        self.cmd_pubs, self.over_pubs, self.safety_pubs, self.status_pubs = [], [], [], []
        for ns in team.robots:
            self.cmd_pubs.append(rospy.Publisher(topic(ns, cfg["cmd_topic"]), Twist,
                                                 queue_size=1))
            self.over_pubs.append(rospy.Publisher(topic(ns, cfg["overriding_topic"]), Bool,
                                                  queue_size=10))
            self.safety_pubs.append(rospy.Publisher(topic(ns, cfg["safety_topic"]), Float32,
                                                    queue_size=10))
            self.status_pubs.append(rospy.Publisher(topic(ns, cfg["status_topic"]), String,
                                                    queue_size=10))
        self.inputs: dict[tuple[int, str], tuple[str, Any, Any]] = {}
        for i, ns in enumerate(team.robots):
            self.inputs[i, "odom"] = (topic(ns, cfg["odom_topic"]), Odometry, self._on_odom)
            self.inputs[i, "default"] = (topic(ns, cfg["default_topic"]), Twist,
                                         self._on_default)
        self.subs: dict[tuple[int, str], Any] = {k: self._subscribe(k) for k in self.inputs}
        self.orphaned: dict[tuple[int, str], int] = {}
        self.thread = threading.Thread(target=self._loop, name="lrcam-control", daemon=True)
        self.last_stats = time.monotonic()
        self.map = MapInput(team, str(cfg["map_topic"]), int(cfg["map_threshold"]), time.time())
        if cfg["map_topic"]:  # a latched topic: the last map comes on subscribing
            self.map_sub = rospy.Subscriber(cfg["map_topic"], OccupancyGrid, self._on_map,
                                            queue_size=1)

    def _subscribe(self, key: tuple[int, str]) -> Any:
        name, cls, callback = self.inputs[key]
        # queue_size=1: a late callback sees the newest message, never a backlog.
        return rospy.Subscriber(name, cls, callback, callback_args=key[0], queue_size=1)

    def _watch_connections(self, _event: Any = None) -> None:
        """Subscribe again to an input that has a publisher but no connection.

        rospy 1.15 drops a subscriber's connection for good after a message it cannot
        deserialize (its reconnect reads the stale buffer as a handshake), and nothing reconnects
        until that publisher re-registers. The robot then counts as stale (zero command); this
        brings its input back. Checked once a second, acted on after two checks in a row.
        """
        try:
            import rosgraph.masterapi

            published = dict(rosgraph.masterapi.Master(rospy.get_name()).getPublishedTopics(""))
        except Exception:
            return  # master unreachable: rospy itself will complain
        for key, sub in list(self.subs.items()):
            name, cls, _ = self.inputs[key]
            kind = published.get(name)
            if kind is None or kind != cls._type or sub.get_num_connections() > 0:
                self.orphaned[key] = 0
                if kind is not None and kind != cls._type:
                    self._complain(("type", key), f"{name} is published as {kind}, lrcam "
                                   f"expects {cls._type}: ignored")
                continue
            self.orphaned[key] = self.orphaned.get(key, 0) + 1
            if self.orphaned[key] >= 2:
                self.orphaned[key] = 0
                self._complain(("resubscribe", key), f"{name} has a publisher but no "
                               "connection (after a message that could not be deserialized, or "
                               "the publisher died): subscribing again")
                sub.unregister()
                self.subs[key] = self._subscribe(key)

    # ------------------------------------------------------------------------------------------
    # subscriber callbacks: never raise (rospy would only log it, but keep the message clear)

    def _complain(self, key: Any, text: str) -> None:
        with self.throttle_lock:
            held = self.callback_throttle(key, time.monotonic())
        if held is not None:
            rospy.logwarn(text + (f" ({held} more since the last warning)" if held else ""))

    def _on_odom(self, msg: Any, i: int) -> None:
        stamp = (lambda m: m.header.stamp.to_sec()) if self.stamp_from_header else None
        reason = self.team.take_odometry(i, msg, rospy.get_time(), stamp)
        if reason is not None:
            self._complain(("odom", i), f"{self.team.robots[i]}: malformed odometry message "
                           f"ignored: {reason}")

    def _on_default(self, msg: Any, i: int) -> None:
        try:
            self.team.set_default(i, msg.linear.x, msg.angular.z, rospy.get_time())
        except Exception as err:
            self.team.set_default_fault(i, f"{type(err).__name__}: {err}")
            self._complain(("default", i), f"{self.team.robots[i]}: malformed default command "
                           f"ignored: {type(err).__name__}: {err}")

    # ------------------------------------------------------------------------------------------
    # the control loop

    def start(self) -> None:
        self.thread.start()
        self.watchdog = rospy.Timer(rospy.Duration(1.0), self._watch_connections)

    def _on_map(self, msg: Any) -> None:
        ok, text = self.map.take(msg)
        (rospy.loginfo if ok else rospy.logwarn)(text)

    def _loop(self) -> None:
        spin_at(self.rate, self.tick)

    def tick(self) -> None:
        try:
            with self.lock:
                if self.stopping:
                    return
                res = self.team.tick(rospy.get_time())
                self._publish(res.commands, res.overriding, res.safety, res.status)
            for text in res.errors:
                rospy.logerr(text)
            for text in res.warnings:
                rospy.logwarn(text)
            for text in res.infos:
                rospy.loginfo(text)
            missing = self.map.missing(time.time()) if self.cfg["map_topic"] else None
            if missing:
                rospy.logwarn(missing)
            if time.monotonic() - self.last_stats > STATS_PERIOD_S:
                self.last_stats = time.monotonic()
                rospy.loginfo(self.team.compute_summary())
        except Exception as err:  # e.g. publishing while rospy shuts down
            if not rospy.is_shutdown():
                self._complain("tick", f"control tick failed: {type(err).__name__}: {err}")

    def _publish(self, cmd: np.ndarray, over: Any, safety: Any, status: list[str]) -> None:
        for i in range(self.team.n):
            twist = Twist()
            twist.linear.x = float(cmd[i, 0])
            twist.angular.z = float(cmd[i, 1])
            self.cmd_pubs[i].publish(twist)
            self.over_pubs[i].publish(Bool(data=bool(over[i])))
            self.safety_pubs[i].publish(Float32(data=float(safety[i])))
            self.status_pubs[i].publish(String(data=status[i]))

    def shutdown(self) -> None:
        """rospy's shutdown hook (runs before any connection closes): zero commands to every
        robot, repeated, then a pause so that the publishers' queues reach the sockets."""
        with self.lock:
            self.stopping = True
            zeros = self.team.zero_commands()
            n = self.team.n
            for _ in range(3):
                try:
                    self._publish(zeros, [False] * n, [math.nan] * n,
                                  ["stopped: lrcam node shutting down"] * n)
                except Exception as err:
                    print(f"lrcam: could not publish zero commands on shutdown: {err}",
                          flush=True)
                    break
                time.sleep(0.05)
        time.sleep(0.2)
        print(f"lrcam: sent zero commands to {', '.join(self.team.robots)}; "
              f"{self.team.compute_summary()}", flush=True)


def resolve(flags: dict[str, Any]) -> dict[str, Any]:
    return settings.finish_team(settings.resolve(settings.TEAM, flags, get_private_param))


def run(flags: dict[str, Any], ros_args: list[str], name: str = "lrcam") -> int:
    """``lrcam ros``: start the node and spin until shutdown."""
    rospy.init_node(name, argv=[name, *ros_args])
    exit_code = exit_code_on_shutdown()
    cfg = resolve(flags)
    team = build_team(cfg)
    compile_s = warm_up(team)
    slow = rate_warning(team, cfg["rate"])
    if slow:
        rospy.logwarn(slow)
    node = TeamNode(team, cfg)
    rospy.on_shutdown(node.shutdown)
    robots = ", ".join(team.robots)
    rospy.loginfo(f"lrcam: {cfg['policy']} for {robots} at {cfg['rate']:g} Hz "
                  f"({team.sim.team_names()}, d = {team.sim.danger_radius:g} m; compiled in "
                  f"{compile_s:.1f} s); /<ns>/{cfg['odom_topic']} + /<ns>/{cfg['default_topic']}"
                  f" -> /<ns>/{cfg['cmd_topic']}")
    node.start()
    rospy.spin()
    return exit_code()
