"""The team node as a ROS 2 node proper (``backend: rclpy``): the same filter
(:class:`lrcam.ros.team.TeamFilter`) and topics as the Cyclone DDS node, plus what the ROS 2
graph offers a node: it is listed by ``ros2 node list``, its parameters are read and set with
the standard parameter services, ``~/toggle`` (std_srvs/srv/SetBool) switches it off and on,
``~/state`` (std_msgs/msg/String, JSON) says what it does, ``~/markers``
(visualization_msgs/msg/MarkerArray) shows it in RViz or Foxglove, ``/diagnostics``
(diagnostic_msgs/msg/DiagnosticArray) carries each robot's input ages and the tick time.

Settable at run time (:data:`RUNTIME`): ``enabled``, ``disabled``, ``summary_period``,
``warn_period``, ``odom_timeout``, ``default_timeout``, ``markers``; every other parameter is
read-only (a change needs a restart: the policy is compiled for them). Values are checked by the
same readers as at start-up; a bad one is refused with the reason. See docs/ros.md.
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time
from functools import partial
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Twist, TwistStamped
from nav_msgs.msg import OccupancyGrid, Odometry
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Bool, ColorRGBA, Float32, String
from std_srvs.srv import SetBool
from visualization_msgs.msg import Marker, MarkerArray

from lrcam.ros.mapping import MapInput
from lrcam.ros.monitor import Monitor, Report, diagnostics
from lrcam.ros.settings import Option
from lrcam.ros.team import TeamFilter, Throttle, TickResult, build_team, rate_warning, warm_up
from lrcam.ros2 import params

RUNTIME = ("enabled", "disabled", "summary_period", "warn_period", "odom_timeout",
           "default_timeout", "markers")
# As the Cyclone DDS node (lrcam.ros2.wire): reliable writers, keep last 10; best-effort readers
# keeping the newest sample (they connect to reliable and best-effort publishers alike).
WRITER_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                        depth=10, durability=DurabilityPolicy.VOLATILE)
# The map: as Nav2's map_server publishes it (reliable, transient local: a late subscriber
# still gets the last map).
MAP_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                     depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
READER_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                        history=HistoryPolicy.KEEP_LAST, depth=1,
                        durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS_PERIOD_S = 1.0
ACK_TIMEOUT_S = 1.0
# Marker colours (r, g, b, a) by mode.
COLOURS = {"following": (0.2, 0.7, 0.3, 0.6), "overriding": (1.0, 0.55, 0.0, 0.8),
           "stopped": (0.85, 0.1, 0.1, 0.8), "off": (0.5, 0.5, 0.5, 0.5)}


def ros_value(value: Any) -> Any:
    """A setting's value as a ROS 2 parameter value: bool, int, float, str or a string array;
    unset (None) is ``"auto"``, per-robot tables are ``"NS=A,B;NS=C,D"``."""
    if value is None:
        return "auto"
    if isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, dict):
        return ";".join(f"{k}={','.join(str(x) for x in np.ravel(v))}" for k, v in value.items())
    if isinstance(value, tuple | list) and all(isinstance(v, str) for v in value):
        return list(value)
    return str(value)


class Outputs:
    """One robot's four publishers, as on the Cyclone DDS wire."""

    def __init__(self, node: Node, ns: str, cfg: dict[str, Any]) -> None:
        self.stamped = bool(cfg["cmd_stamped"])
        self.frame = f"{ns}/base_footprint"
        self.cmd = node.create_publisher(TwistStamped if self.stamped else Twist,
                                         f"/{ns}/{cfg['cmd_topic']}", WRITER_QOS)
        self.over = node.create_publisher(Bool, f"/{ns}/{cfg['overriding_topic']}", WRITER_QOS)
        self.safety = node.create_publisher(Float32, f"/{ns}/{cfg['safety_topic']}", WRITER_QOS)
        self.status = node.create_publisher(String, f"/{ns}/{cfg['status_topic']}", WRITER_QOS)

    def command(self, v: float, w: float, now: float) -> None:
        tw = Twist()
        tw.linear.x, tw.angular.z = float(v), float(w)
        if not self.stamped:
            self.cmd.publish(tw)
            return
        msg = TwistStamped(twist=tw)
        msg.header.stamp = _stamp(now)
        msg.header.frame_id = self.frame
        self.cmd.publish(msg)

    def monitoring(self, over: bool, safety: float, status: str) -> None:
        self.over.publish(Bool(data=bool(over)))
        self.safety.publish(Float32(data=float(safety)))
        self.status.publish(String(data=status))


def _stamp(t: float) -> Any:
    from builtin_interfaces.msg import Time

    ns = int(round(t * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _seconds(stamp: Any) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


class TeamNode(Node):
    """The team node on rclpy; ``tick`` runs from its timer, the readers from the executor."""

    def __init__(self, team: TeamFilter, cfg: dict[str, Any], name: str) -> None:
        super().__init__(name)
        self.team, self.cfg = team, cfg
        self.options = {o.name: o for o in params.TEAM}
        self.monitor = Monitor(team, cfg["summary_period"])
        self.throttle = Throttle(float(cfg["warn_period"]))
        self.markers_on = bool(cfg["markers"])
        self.markers = Markers(team, str(cfg["frame_id"]))
        self._declare(cfg)
        self.add_on_set_parameters_callback(self._on_set)
        self._apply({"enabled": cfg["enabled"], "disabled": cfg["disabled"]})
        self.outputs = [Outputs(self, ns, cfg) for ns in team.robots]
        stamped_in = TwistStamped if cfg["default_stamped"] else Twist
        for i, ns in enumerate(team.robots):
            self.create_subscription(Odometry, f"/{ns}/{cfg['odom_topic']}",
                                     partial(self._on_odom, i), READER_QOS)
            self.create_subscription(stamped_in, f"/{ns}/{cfg['default_topic']}",
                                     partial(self._on_default, i), READER_QOS)
            self.create_service(SetBool, f"/{ns}/lrcam/toggle", partial(self._on_toggle, ns))
        self.create_service(SetBool, "~/toggle", partial(self._on_toggle, None))
        self.state_pub = self.create_publisher(String, "~/state", WRITER_QOS)
        self.marker_pub = self.create_publisher(MarkerArray, "~/markers", WRITER_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", WRITER_QOS)
        self.last_diag = -math.inf
        self.map = MapInput(team, str(cfg["map_topic"]), int(cfg["map_threshold"]), time.time())
        if cfg["map_topic"]:
            self.create_subscription(OccupancyGrid, str(cfg["map_topic"]), self._on_map, MAP_QOS)
        self.timer = self.create_timer(1.0 / float(cfg["rate"]), self.tick)

    # ------------------------------------------------------------------------------------------
    # parameters

    def _declare(self, cfg: dict[str, Any]) -> None:
        for opt in params.TEAM:
            if opt.name not in cfg:
                continue
            runtime = opt.name in RUNTIME
            desc = ParameterDescriptor(description=opt.help, read_only=not runtime,
                                       dynamic_typing=opt.name == "disabled")
            value = ",".join(cfg["disabled"]) if opt.name == "disabled" else \
                ros_value(cfg[opt.name])
            self.declare_parameter(opt.name, value, desc, ignore_override=True)

    def _on_set(self, changes: list[Parameter]) -> SetParametersResult:
        """Check every change with its setting's reader; apply them all or none."""
        parsed: dict[str, Any] = {}
        for p in changes:
            opt: Option | None = self.options.get(p.name)
            if opt is None or p.name not in RUNTIME:
                continue  # read-only ones are refused by rclpy itself
            try:
                parsed[p.name] = opt.parse(p.value)
                if p.name == "disabled":
                    unknown = sorted(set(parsed[p.name]) - set(self.team.robots))
                    if unknown:
                        raise ValueError(f"{unknown[0]!r} is not one of the robots "
                                         f"({', '.join(self.team.robots)})")
            except (TypeError, ValueError) as err:
                return SetParametersResult(successful=False, reason=f"{p.name}: {err}")
        self._apply(parsed)
        for name, value in parsed.items():
            self.get_logger().info(f"parameter {name} set to {ros_value(value)!r}")
        return SetParametersResult(successful=True)

    def _apply(self, values: dict[str, Any]) -> None:
        team = self.team
        for name, value in values.items():
            if name == "enabled":
                team.set_enabled(value)
                if not value:
                    self.get_logger().warn("switched off: every robot gets its default command "
                                           "unfiltered")
            elif name == "disabled":
                for ns in team.robots:
                    team.set_enabled(ns not in value, ns)
            elif name == "summary_period":
                self.monitor.period = float(value)
            elif name == "warn_period":
                self.throttle.period = team.throttle.period = float(value)
            elif name in ("odom_timeout", "default_timeout"):
                setattr(team, name, float(value))
            elif name == "markers":
                self.markers_on = bool(value)

    def _on_toggle(self, robot: str | None, request: Any, response: Any) -> Any:
        """``~/toggle`` (the team) or ``/<ns>/lrcam/toggle`` (one robot): data true = filter."""
        if robot is None:
            change = Parameter("enabled", value=bool(request.data))
        else:
            off = [ns for ns in self.team.robots
                   if ns != robot and not self.team.robot_enabled[self.team.index[ns]]]
            change = Parameter("disabled", value=",".join(off if request.data else
                                                          [*off, robot]))
        result = self.set_parameters([change])[0]
        response.success = bool(result.successful)
        who = "lrcam" if robot is None else f"lrcam for {robot}"
        response.message = (f"{who} {'on' if request.data else 'off'}" if result.successful
                            else result.reason)
        return response

    # ------------------------------------------------------------------------------------------
    # inputs

    def _complain(self, key: Any, text: str) -> None:
        held = self.throttle(key, time.monotonic())
        if held is not None:
            self.get_logger().warn(text + (f" ({held} more since the last warning)"
                                           if held else ""))

    def _on_odom(self, i: int, msg: Any) -> None:
        now = time.time()
        stamp = _stamp_of if self.cfg["stamp_source"] == "header" else None
        reason = self.team.take_odometry(i, msg, now, stamp)
        if reason is not None:
            self._complain(("odom", i), f"{self.team.robots[i]}: malformed odometry ignored: "
                           f"{reason}")

    def _on_default(self, i: int, msg: Any) -> None:
        tw = msg.twist if isinstance(msg, TwistStamped) else msg
        self.team.set_default(i, tw.linear.x, tw.angular.z, time.time())

    # ------------------------------------------------------------------------------------------
    # one tick

    def _on_map(self, msg: Any) -> None:
        ok, text = self.map.take(msg)
        (self.get_logger().info if ok else self.get_logger().warn)(text)

    def tick(self) -> None:
        now = time.time()
        res = self.team.tick(now)
        report = self.send(res, now)
        log = self.get_logger()
        missing = self.map.missing(now) if self.cfg["map_topic"] else None
        if missing:
            log.warn(missing)
        for text in res.errors:
            log.error(text)
        for text in res.warnings:
            log.warn(text)
        for text in res.infos:
            log.info(text)
        if report.summary is not None:
            log.info(report.summary)

    def send(self, res: TickResult, now: float) -> Report:
        """One tick's outputs: each robot's four topics, the state, the markers, and (every
        ``DIAGNOSTICS_PERIOD_S``) the diagnostics."""
        report = self.monitor(res, now)
        try:
            for i, out in enumerate(self.outputs):
                out.command(res.commands[i, 0], res.commands[i, 1], now)
                out.monitoring(res.overriding[i], res.safety[i], res.status[i])
            self.state_pub.publish(String(data=json.dumps(report.state)))
            if self.markers_on:
                self.marker_pub.publish(self.markers(res, report, now))
            if now - self.last_diag >= DIAGNOSTICS_PERIOD_S:
                self.last_diag = now
                self.diag_pub.publish(diagnostic_array(self.team, res, report, now))
        except Exception as err:  # a publishing error must not end the node
            self._complain("write", f"publishing failed: {type(err).__name__}: {err}")
        return report

    def shutdown(self) -> None:
        """Zero commands to every robot, three times, then wait (at most ``ACK_TIMEOUT_S`` in
        all) until their reliable readers acknowledged them; the log says whose were."""
        zeros = self.team.zero_commands()
        for _ in range(3):
            now = time.time()
            for i, out in enumerate(self.outputs):
                out.command(zeros[i, 0], zeros[i, 1], now)
                out.monitoring(False, math.nan, "stopped: lrcam node shutting down")
            time.sleep(0.05)
        end = time.monotonic() + ACK_TIMEOUT_S
        acked: list[str] = []
        unacked: list[str] = []
        unread: list[str] = []
        for ns, out in zip(self.team.robots, self.outputs, strict=True):
            if out.cmd.get_subscription_count() == 0:
                unread.append(ns)
                continue
            left = max(end - time.monotonic(), 0.0)
            ok = out.cmd.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
            (acked if ok else unacked).append(ns)
        log = self.get_logger()
        if unacked:
            log.warn(f"zero commands to {', '.join(unacked)} written but not acknowledged "
                     f"within {ACK_TIMEOUT_S:g} s (a reader that vanished stays matched until "
                     "its lease runs out)")
        log.info(f"sent zero commands to {', '.join(self.team.robots)} (acknowledged: "
                 f"{', '.join(acked) or 'none'}; not acknowledged: {', '.join(unacked) or 'none'}"
                 f"{'; no reader: ' + ', '.join(unread) if unread else ''}); "
                 f"{self.team.compute_summary()}")


def _stamp_of(msg: Any) -> float:
    return _seconds(msg.header.stamp)


def _colour(mode: str) -> ColorRGBA:
    r, g, b, a = COLOURS[mode]
    return ColorRGBA(r=r, g=g, b=b, a=a)


class Markers:
    """``~/markers``: per robot with a pose its danger disc (diameter d: two discs touch at the
    danger radius) coloured by mode, and its name and mode; one line list from every overriding
    robot to its most critical neighbour. Each lives 1 s, so a robot that vanished leaves no
    marker. The messages are made once and updated in place each tick (a fresh rclpy message
    per marker costs more than the tick itself at 64 robots)."""

    def __init__(self, team: TeamFilter, frame: str) -> None:
        self.team = team
        d = float(team.sim.danger_radius)
        life = Duration(seconds=1.0).to_msg()
        self.discs, self.labels, self.modes = [], [], [""] * team.n
        for i in range(team.n):
            disc = Marker(type=Marker.CYLINDER, ns="lrcam/discs", id=i, action=Marker.ADD,
                          lifetime=life)
            disc.scale.x = disc.scale.y = d
            disc.scale.z = 0.02
            label = Marker(type=Marker.TEXT_VIEW_FACING, ns="lrcam/names", id=i,
                           action=Marker.ADD, lifetime=life,
                           color=ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0))
            label.scale.z = 0.12
            for m, z in ((disc, 0.01), (label, 0.3)):
                m.header.frame_id = frame
                m.pose.position.z = z
                m.pose.orientation.w = 1.0
            self.discs.append(disc)
            self.labels.append(label)
        self.conflict = Marker(type=Marker.LINE_LIST, ns="lrcam/conflicts", id=0,
                               action=Marker.ADD, lifetime=life, color=_colour("overriding"))
        self.conflict.header.frame_id = frame
        self.conflict.scale.x = 0.03
        self.conflict.pose.orientation.w = 1.0
        self.colours = {mode: _colour(mode) for mode in COLOURS}

    def __call__(self, res: TickResult, report: Report, now: float) -> MarkerArray:
        team, stamp = self.team, _stamp(now)
        out = MarkerArray()
        finite = np.isfinite(res.poses[:, :2]).all(axis=1)
        points = []
        for i in np.flatnonzero(finite).tolist():
            x, y = float(res.poses[i, 0]), float(res.poses[i, 1])
            disc, label, mode = self.discs[i], self.labels[i], report.mode[i]
            if mode != self.modes[i]:
                self.modes[i] = mode
                disc.color = self.colours[mode]
                label.text = f"{team.robots[i]}: {mode}"
            for m in (disc, label):
                m.header.stamp = stamp
                m.pose.position.x, m.pose.position.y = x, y
            out.markers += [disc, label]
            j = int(res.neighbour[i])
            if mode == "overriding" and 0 <= j < team.n and finite[j]:
                points += [Point(x=x, y=y, z=0.05), Point(x=float(res.poses[j, 0]),
                                                          y=float(res.poses[j, 1]), z=0.05)]
        if points:
            self.conflict.header.stamp = stamp
            self.conflict.points = points
            out.markers.append(self.conflict)
        return out


def diagnostic_array(team: TeamFilter, res: TickResult, report: Report, now: float
                     ) -> DiagnosticArray:
    out = DiagnosticArray()
    out.header.stamp = _stamp(now)
    for name, level, message, values in diagnostics(team, res, report.mode, now):
        out.status.append(DiagnosticStatus(
            level=bytes([level]), name=name, message=message, hardware_id=name.split(": ")[-1],
            values=[KeyValue(key=k, value=v) for k, v in values.items()]))
    return out


def run(cfg: dict[str, Any], name: str) -> int:
    """``lrcam ros2`` on rclpy: start the node, spin until SIGINT or SIGTERM, send zeros; the
    exit code (130 or 143)."""
    team = build_team(cfg)
    compile_s = warm_up(team)
    rclpy.init(domain_id=cfg["domain_id"], signal_handler_options=SignalHandlerOptions.NO)
    node = TeamNode(team, cfg, name)
    log = node.get_logger()
    slow = rate_warning(team, cfg["rate"])
    if slow:
        log.warn(slow)
    log.info(f"{cfg['policy']} for {', '.join(team.robots)} at {cfg['rate']:g} Hz "
             f"({team.sim.team_names()}, d = {team.sim.danger_radius:g} m; compiled in "
             f"{compile_s:.1f} s); rclpy, domain {cfg['domain_id']}, ROS 2 "
             f"{cfg.get('distro') or '(distribution unknown)'}: commands "
             f"{'TwistStamped' if cfg['cmd_stamped'] else 'Twist'}, defaults "
             f"{'TwistStamped' if cfg['default_stamped'] else 'Twist'}")
    stop = threading.Event()
    code = {"value": 0}

    def on_signal(signum: int, frame: Any) -> None:
        code["value"] = 128 + signum
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)
    finally:
        node.shutdown()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown()
    return code["value"]
