"""A stock ROS 2 robot side and operator, written in rclpy only (no lrcam import): run by the
ROS 2 environment's Python (``.venv-ros2``, rclpy on Fast DDS) from tests/test_ros2_rclpy.py,
against an lrcam team node already started. Prints one JSON object of measurements on stdout;
the test asserts on them.

argv[1] is a JSON spec: ``node`` (its name), ``node_pid``, ``graph`` (whether to expect the node
in the graph and to use its parameters and services), ``groups`` {name: [[x, y, yaw], ...]}
(robots ``<name><i>``; a name ending in ``_off`` is driven straight on ``cmd_vel``, bypassing the
node), ``stuck`` [[x, y, yaw], ...] (robots ``t<i>`` whose odometry stands still),
``faults`` {ns: [x, y, yaw]} (``f0`` goes silent, ``f1`` sends NaN positions), ``v``,
``stamped`` (the node's commands are TwistStamped), ``trial_s``, and optionally ``map``
{"origin": [x, y], "resolution": r, "width": w, "height": h, "occupied": [[row, col], ...]}:
an OccupancyGrid published once on /map, transient local, as Nav2's map_server does.
"""

from __future__ import annotations

import json
import math
import os
import sys
import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import OccupancyGrid, Odometry
from rcl_interfaces.msg import Parameter as ParameterMsg
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from std_srvs.srv import SetBool
from visualization_msgs.msg import MarkerArray

STEP_S = 0.1
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def say(text: str) -> None:
    print(f"[stock side {time.time():.3f}] {text}", file=sys.stderr, flush=True)


class Robot:
    def __init__(self, side: Side, ns: str, pose: list[float], moves: bool, direct: bool):
        self.ns, self.pose, self.moves = ns, list(pose), moves
        self.cmd: tuple[float, float] | None = None
        self.cmds: list[tuple[float, float]] = []
        self.track: list[tuple[float, float, float]] = []
        self.odom = side.create_publisher(Odometry, f"/{ns}/odom", RELIABLE)
        self.default = side.create_publisher(Twist, f"/{ns}/cmd_vel" if direct else
                                             f"/{ns}/cmd_vel_default", RELIABLE)
        if not direct:
            kind = TwistStamped if side.spec["stamped"] else Twist
            side.create_subscription(kind, f"/{ns}/cmd_vel", self.on_cmd, RELIABLE)
        self.direct = direct
        self.silent = self.nan = False
        self.last = time.time()

    def on_cmd(self, msg) -> None:
        tw = msg.twist if isinstance(msg, TwistStamped) else msg
        self.cmd = (tw.linear.x, tw.angular.z)
        self.cmds.append(self.cmd)

    def step(self, v: float, now: float) -> None:
        """Move along the latest command for the time since the last step (a timer on a busy
        machine is late), then publish odometry and the default command."""
        cmd = (v, 0.0) if self.direct else self.cmd
        dt, self.last = min(now - self.last, 0.3), now
        if self.moves and cmd is not None:
            x, y, th = self.pose
            lin, ang = cmd
            if abs(ang) < 1e-9:
                x, y = x + lin * dt * math.cos(th), y + lin * dt * math.sin(th)
            else:
                x += lin / ang * (math.sin(th + ang * dt) - math.sin(th))
                y -= lin / ang * (math.cos(th + ang * dt) - math.cos(th))
            self.pose = [x, y, th + ang * dt]
        self.track.append((now, self.pose[0], self.pose[1]))
        if not self.silent:
            msg = Odometry()
            sec = int(now)
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec, int((now - sec) * 1e9)
            msg.header.frame_id = "map"
            p = msg.pose.pose
            p.position.x = math.nan if self.nan else self.pose[0]
            p.position.y = self.pose[1]
            half = self.pose[2] / 2
            p.orientation.z, p.orientation.w = math.sin(half), math.cos(half)
            self.odom.publish(msg)
        tw = Twist()
        tw.linear.x = v
        self.default.publish(tw)


class Side(Node):
    def __init__(self, spec: dict) -> None:
        super().__init__("stock_robot_side")
        self.spec = spec
        self.lock = threading.Lock()
        self.robots: dict[str, Robot] = {}
        for group, poses in spec["groups"].items():
            for i, pose in enumerate(poses):
                ns = f"{group}{i}"
                self.robots[ns] = Robot(self, ns, pose, True, group.endswith("_off"))
        for i, pose in enumerate(spec.get("stuck", [])):
            self.robots[f"t{i}"] = Robot(self, f"t{i}", pose, False, False)
        for ns, pose in spec.get("faults", {}).items():
            self.robots[ns] = Robot(self, ns, pose, False, False)
        self.go = False  # the trial started: the default controllers drive
        self.latest: dict[str, object] = {}
        self.states: list[dict] = []
        self.status: dict[str, str] = {}
        node = spec["node"]
        self.create_subscription(String, f"/{node}/state", self.on_state, RELIABLE)
        self.marker_namespaces: set[str] = set()
        self.create_subscription(MarkerArray, f"/{node}/markers", self.on_markers, RELIABLE)
        self.create_subscription(DiagnosticArray, "/diagnostics",
                                 lambda m: self.keep("diagnostics", m), RELIABLE)
        for ns in self.robots:
            self.create_subscription(String, f"/{ns}/lrcam/status",
                                     lambda m, ns=ns: self.status.__setitem__(ns, m.data),
                                     RELIABLE)
        self.create_timer(STEP_S, self.step)
        if "map" in spec:
            latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self.map_pub = self.create_publisher(OccupancyGrid, "/map", latched)
            self.map_pub.publish(occupancy(spec["map"]))

    def keep(self, key: str, msg) -> None:
        with self.lock:
            self.latest[key] = msg

    def on_markers(self, msg) -> None:
        with self.lock:
            self.latest["markers"] = msg
            self.marker_namespaces |= {m.ns for m in msg.markers}

    def on_state(self, msg) -> None:
        with self.lock:
            self.states.append(json.loads(msg.data))

    def step(self) -> None:
        now = time.time()
        with self.lock:
            for r in self.robots.values():
                r.step(self.spec["v"] if self.go or r.ns[0] in "tf" else 0.0, now)

    def mode(self, ns: str) -> str | None:
        with self.lock:
            if not self.states:
                return None
            return {r["robot"]: r["mode"] for r in self.states[-1]["robots"]}.get(ns)


def wait(what: str, cond, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    say(f"timed out waiting for {what}")
    return False


def closest(side: Side, names: list[str], t0: float, t1: float) -> tuple[float, float]:
    """(closest approach, least distance travelled) over [t0, t1]."""
    with side.lock:
        tracks = [[p for p in side.robots[n].track if t0 <= p[0] <= t1] for n in names]
    k = min(len(t) for t in tracks)
    best, moved = math.inf, math.inf
    for a in range(len(names)):
        moved = min(moved, sum(math.dist(tracks[a][s][1:], tracks[a][s + 1][1:])
                               for s in range(k - 1)))
        for b in range(a + 1, len(names)):
            best = min(best, min(math.dist(tracks[a][s][1:], tracks[b][s][1:])
                                 for s in range(k)))
    return best, moved


def call(side: Side, future, timeout: float = 10.0):
    end = time.monotonic() + timeout
    while not future.done() and time.monotonic() < end:
        time.sleep(0.02)
    return future.result() if future.done() else None


def operator(side: Side, out: dict) -> None:
    """The graph, parameters, the toggles, state, markers and diagnostics."""
    node = side.spec["node"]
    client = AsyncParameterClient(side, f"/{node}")
    out["param_services"] = client.wait_for_services(timeout_sec=10.0)
    got = call(side, client.get_parameters(["policy", "rate", "enabled", "disabled"]))
    out["params"] = None if got is None else [
        Parameter.from_parameter_msg(ParameterMsg(name=n, value=v)).value
        for n, v in zip(["policy", "rate", "enabled", "disabled"], got.values, strict=False)]
    trials = {"odom_timeout_too_long": [Parameter("odom_timeout", value=5.0)],
              "policy_read_only": [Parameter("policy", value="orca")],
              "disabled_unknown": [Parameter("disabled", value=["nobody"])]}
    out["refused"] = {}
    for key, change in trials.items():
        res = call(side, client.set_parameters(change))
        out["refused"][key] = None if res is None else [res.results[0].successful,
                                                        res.results[0].reason]
    t0 = "t0"
    def override():  # the pair's layer drives one of them otherwise than its default (v, 0):
        # it turns them, or, once they have held each other up for standoff_s, holds one
        cmds = [side.robots[ns].cmd for ns in ("t0", "t1")]
        return any(c is not None and (abs(c[0] - side.spec["v"]) > 1e-3 or abs(c[1]) > 1e-3)
                   for c in cmds)
    out["stuck_overridden"] = wait("t0 overridden", override, 10)
    res = call(side, client.set_parameters([Parameter("enabled", value=False)]))
    out["set_enabled_false"] = None if res is None else res.results[0].successful
    out["off_passes_default"] = wait("t0's default passed", lambda: side.robots[t0].cmd == (
        side.spec["v"], 0.0) and side.mode(t0) == "off", 5)
    toggle = side.create_client(SetBool, f"/{node}/toggle")
    toggle.wait_for_service(timeout_sec=5.0)
    res = call(side, toggle.call_async(SetBool.Request(data=True)))
    out["toggle_on"] = None if res is None else [res.success, res.message]
    out["on_overrides_again"] = wait("t0 overridden again", override, 5)
    one = side.create_client(SetBool, "/t1/lrcam/toggle")
    one.wait_for_service(timeout_sec=5.0)
    res = call(side, one.call_async(SetBool.Request(data=False)))
    out["toggle_t1_off"] = None if res is None else [res.success, res.message]
    out["t1_off"] = wait("t1 off", lambda: side.mode("t1") == "off" and side.robots["t1"].cmd == (
        side.spec["v"], 0.0), 5)
    out["t0_still_filtered"] = side.mode(t0) in ("overriding", "following")
    got = call(side, client.get_parameters(["disabled"]))
    out["disabled_after"] = None if got is None else list(got.values[0].string_array_value) or \
        got.values[0].string_value


def occupancy(spec: dict) -> OccupancyGrid:
    msg = OccupancyGrid()
    msg.header.frame_id = "map"
    msg.info.resolution = float(spec["resolution"])
    msg.info.width, msg.info.height = int(spec["width"]), int(spec["height"])
    msg.info.origin.position.x, msg.info.origin.position.y = map(float, spec["origin"])
    msg.info.origin.orientation.w = 1.0
    data = [0] * (msg.info.width * msg.info.height)
    for row, col in spec["occupied"]:
        data[row * msg.info.width + col] = 100
    msg.data = data
    return msg


def report_views(side: Side, out: dict) -> None:
    with side.lock:
        markers = side.latest.get("markers")
        diags = side.latest.get("diagnostics")
        state = side.states[-1] if side.states else None
        seen = {}
        for s in side.states:
            for r in s["robots"]:
                seen.setdefault(r["robot"], set()).add(r["mode"])
    out["state"] = state
    out["modes_seen"] = {k: sorted(v) for k, v in seen.items()}
    out["marker_namespaces"] = sorted(side.marker_namespaces)
    out["marker_discs"] = sorted(m.text.split(":")[0] for m in markers.markers
                                 if m.ns == "lrcam/names") if markers else []
    out["diagnostics"] = {s.name: {kv.key: kv.value for kv in s.values} | {
        "_level": int.from_bytes(s.level, "little") if isinstance(s.level, bytes) else s.level,
        "_message": s.message} for s in diags.status} if diags else {}


def main() -> int:
    spec = json.loads(sys.argv[1])
    rclpy.init()
    side = Side(spec)
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(side)
    threading.Thread(target=executor.spin, daemon=True).start()
    out: dict = {}
    node = spec["node"]
    def names():
        return side.get_node_names_and_namespaces()
    if spec["graph"]:
        out["in_graph"] = wait("the node in the graph", lambda: (node, "/") in names(), 90)
    filtered = [ns for ns, r in side.robots.items() if not r.direct]
    out["commands_came"] = wait("the node's first commands", lambda: all(
        side.robots[ns].cmd is not None for ns in filtered), 90)
    if "map" in spec:  # the node compiles the map's obstacles off its ticks: wait for them
        out["map_in_use"] = wait("the map in use", lambda: bool(
            side.states and side.states[-1].get("obstacles", 0) > 0), 90)
    with side.lock:
        side.go = True
    t0 = time.time()
    time.sleep(2.0)
    with side.lock:
        side.robots["f0"].silent = True
        side.robots["f1"].nan = True
    time.sleep(spec["trial_s"] - 2.0)
    t1 = time.time()
    out["groups"] = {g: closest(side, [f"{g}{i}" for i in range(len(p))], t0, t1)
                     for g, p in spec["groups"].items()}
    out["faults"] = {ns: [side.status.get(ns), side.robots[ns].cmd] for ns in spec["faults"]}
    with side.lock:  # how far each robot got in x (a wall across its way: how close it came)
        out["max_x"] = {ns: max(p[1] for p in r.track) for ns, r in side.robots.items()
                        if r.track}
    with side.lock:
        out["state_after_trial"] = side.states[-1] if side.states else None
        out["steps"] = len([p for p in side.robots["head_off0"].track if t0 <= p[0] <= t1])
    if spec["graph"]:
        operator(side, out)
    report_views(side, out)
    heads = [ns for ns in filtered if ns.startswith(("head", "circle"))]
    out["driving_before_stop"] = all(side.robots[ns].cmd[0] > 0.05 for ns in heads)
    os.kill(spec["node_pid"], 15)
    def gone():
        return not os.path.exists(f"/proc/{spec['node_pid']}") or open(
            f"/proc/{spec['node_pid']}/stat").read().split(") ")[1][0] in "ZX"
    out["node_exited"] = wait("the node's exit", gone, 15)
    time.sleep(0.3)
    out["last_commands"] = {ns: side.robots[ns].cmd for ns in heads}
    print(json.dumps(out), flush=True)
    # The measurements are out. Leave without rclpy's teardown: with the executor's threads
    # still spinning it can abort in Fast DDS ("terminate called without an active
    # exception"), which says nothing about the node under test.
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
