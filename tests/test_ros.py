"""The ROS 1 layer: conversions and fault rules without ROS, then the nodes against a real
rosmaster on a loopback port (simulated robots, straight-line default controllers).

The ROS tests need Debian's rospy (`make ros-deps`). Without it they skip, except when CI is set:
then they fail, so that CI cannot pass by skipping them.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import xml.etree.ElementTree as ET
import xmlrpc.client
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from helpers import FaultRig, wait_for
from lrcam.cli import main
from lrcam.config import SimConfig
from lrcam.ros import kinematics, settings
from lrcam.ros.team import TeamFilter

try:
    import genpy
    import rospy
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import OccupancyGrid, Odometry
    from std_msgs.msg import Bool, Float32, String

    ROS_MISSING = None if shutil.which("rosmaster") else "rosmaster is not on PATH"
except ImportError as err:  # pragma: no cover - depends on the machine
    ROS_MISSING = f"rospy is not importable ({err})"

# rospy's threads use threading's old camelCase names.
pytestmark = pytest.mark.filterwarnings("ignore:notifyAll:DeprecationWarning")

SIM = SimConfig()
D = SIM.danger_radius
V = SIM.profile.v_max
ROS_PKG = Path(__file__).resolve().parents[1] / "src" / "lrcam" / "ros"
HAVE_LRCAM = (ROS_PKG.parent / "data" / "lrcam_burger.msgpack").exists()


# ----------------------------------------------------------------------------------------------
# without ROS


@pytest.mark.parametrize("yaw", [0.0, 0.5, -1.2, 3.0, -3.1, math.pi / 2])
def test_yaw_from_quaternion_by_hand(yaw):
    q = kinematics.quaternion_from_yaw(yaw)
    assert kinematics.yaw_from_quaternion(*q) == pytest.approx(kinematics.wrap_angle(yaw))
    # Not normalised, and the negated quaternion (same rotation).
    assert kinematics.yaw_from_quaternion(*(3.0 * c for c in q)) == pytest.approx(
        kinematics.wrap_angle(yaw))
    assert kinematics.yaw_from_quaternion(*(-c for c in q)) == pytest.approx(
        kinematics.wrap_angle(yaw))
    # A small roll (a bump) keeps the heading: q = q_yaw * q_roll.
    r = 0.1
    x, y, z, w = q
    qr = (math.sin(r / 2), 0.0, 0.0, math.cos(r / 2))
    rolled = (w * qr[0] + x * qr[3] + y * qr[2] - z * qr[1],
              w * qr[1] - x * qr[2] + y * qr[3] + z * qr[0],
              w * qr[2] + x * qr[1] - y * qr[0] + z * qr[3],
              w * qr[3] - x * qr[0] - y * qr[1] - z * qr[2])
    assert kinematics.yaw_from_quaternion(*rolled) == pytest.approx(
        kinematics.wrap_angle(yaw), abs=1e-9)


@pytest.mark.parametrize("q", [(0, 0, 0, 0), (math.nan, 0, 0, 1), (0, 0, math.inf, 1)])
def test_unusable_quaternions_are_refused(q):
    with pytest.raises(ValueError):
        kinematics.yaw_from_quaternion(*q)


def test_odometry_frame_origins_and_the_arc():
    x, y, th = kinematics.compose((1.0, 2.0, math.pi / 2), (0.5, 0.0, 0.1))
    assert (x, y, th) == pytest.approx((1.0, 2.5, math.pi / 2 + 0.1))
    # A quarter circle of radius v / w.
    p = kinematics.arc_step(np.zeros(3), 0.2, 1.0, math.pi / 2)
    assert p == pytest.approx([0.2, 0.2, math.pi / 2])
    assert kinematics.arc_step(np.zeros(3), 0.2, 0.0, 2.0) == pytest.approx([0.4, 0, 0])


def test_settings_flag_beats_parameter_beats_default():
    params = {"rate": 5, "odom_timeout": "0.8", "robots": ["a", "/b"], "extrapolate": False}
    cfg = settings.resolve(settings.TEAM, {"rate": "20"},
                           lambda n: params.get(n, settings.MISSING))
    assert cfg["rate"] == 20.0 and cfg["odom_timeout"] == 0.8 and cfg["robots"] == ("a", "b")
    assert cfg["extrapolate"] is False and cfg["cmd_topic"] == "cmd_vel"
    assert settings.resolve(settings.TEAM, {})["policy"] == "lrcam"
    with pytest.raises(ValueError, match=r"--rate: must be a positive number"):
        settings.resolve(settings.TEAM, {"rate": "-1"})
    with pytest.raises(ValueError, match=r"ROS parameter ~odom_topic: .*no leading"):
        settings.resolve(settings.TEAM, {}, lambda n: "/odom" if n == "odom_topic"
                         else settings.MISSING)
    with pytest.raises(ValueError, match="given twice"):
        settings.robot_list("a,b,a")
    assert settings.poses("a=1,2,3; b=0,0,0") == {"a": (1, 2, 3), "b": (0, 0, 0)}
    assert settings.resolve(settings.TEAM, {"gate": "inf"})["gate"] == math.inf
    assert settings.resolve(settings.TEAM, {})["gate"] is None  # the policy's default
    assert settings.resolve(settings.TEAM, {"shield_rule": "turn"})["shield_rule"] == "turn"
    assert settings.resolve(settings.TEAM, {})["shield_rule"] is None
    with pytest.raises(ValueError, match=r"--shield-rule: must be one of stop, turn, got 'brake'"):
        settings.resolve(settings.TEAM, {"shield_rule": "brake"})
    with pytest.raises(ValueError, match=r"--gate: must be a positive number or inf, got 0"):
        settings.resolve(settings.TEAM, {"gate": "0"})
    with pytest.raises(ValueError, match=r"--tau: must be a positive number, got -1"):
        settings.resolve(settings.TEAM, {"tau": "-1"})  # hj-rule would never act in time
    assert settings.waypoints({"a": [1, 2], "b": [[0, 0], [1, 1]]}) == {
        "a": ((1, 2),), "b": ((0, 0), (1, 1))}


def _feed(team, i, pose, t, default=(0.1, 0.5)):
    team.set_odometry(i, pose[0], pose[1], kinematics.quaternion_from_yaw(pose[2]), t)
    if default is not None:
        team.set_default(i, *default, t)


def test_team_filter_fault_rules():
    team = TeamFilter(SIM, ["a", "b", "c"], "hj-pairwise", warn_period=1.0, extrapolate=False)
    res = team.tick(0.0)
    assert np.all(res.commands == 0) and res.status == ["no odometry yet"] * 3
    assert np.all(np.isnan(res.safety))
    # Far apart, fresh: the default passes through; c has no default command yet.
    _feed(team, 0, (0, 0, 0), 1.0)
    _feed(team, 1, (5, 0, 0), 1.0)
    _feed(team, 2, (10, 0, 0), 1.0, default=None)
    res = team.tick(1.05)
    assert res.commands[0] == pytest.approx([0.1, 0.5]) and not res.overriding.any()
    assert res.status == ["ok", "ok", "no default command yet"] and np.all(res.commands[2] == 0)
    # b's odometry is reset in front of a: a jump no robot can make stops b until its readings
    # are consistent for odom_timeout; then a's odometry goes stale: a stops, b avoids a's
    # last pose.
    _feed(team, 1, (0.6, 0, math.pi), 1.1)
    res = team.tick(1.15)
    assert res.status[1].startswith("odometry jumped 4.40 m in 0.10 s") and res.status[0] == "ok"
    assert np.all(res.commands[1] == 0)
    _feed(team, 1, (0.6, 0, math.pi), 1.6)
    team.set_default(2, 0.1, 0.0, 1.6)
    res = team.tick(1.65)
    assert res.status[0].startswith("odometry is stale") and np.all(res.commands[0] == 0)
    assert res.overriding[1] and res.safety[1] < 0.2
    assert any(w.startswith("a: zero command: odometry is stale") for w in res.warnings)
    # Throttled: the next ticks stay quiet about a, then one warning with a count.
    quiet = [team.tick(1.7 + 0.1 * k).warnings for k in range(5)]
    assert not any("a:" in w for ws in quiet for w in ws)
    _feed(team, 1, (0.6, 0, math.pi), 2.6)
    team.set_default(2, 0.1, 0.0, 2.6)
    later = team.tick(2.7).warnings
    assert any("a: zero command: odometry is stale" in w and "more since" in w for w in later)
    # NaN odometry: a stays stopped at its last usable pose.
    assert team.set_odometry(0, math.nan, 0.0, (0, 0, 0, 1), 2.7) is not None
    res = team.tick(2.75)
    assert res.status[0].startswith("odometry unusable") and res.overriding[1]
    # Back to normal; non-finite and huge defaults.
    _feed(team, 0, (0, 0, 0), 2.8)
    team.set_default(1, math.nan, 0.0, 2.8)
    team.set_default(2, 1e9, -1e9, 2.8)
    team.set_odometry(1, 0.6, 0, kinematics.quaternion_from_yaw(math.pi), 2.8)
    team.set_odometry(2, 10, 0, (0, 0, 0, 1), 2.8)
    res = team.tick(2.85)
    assert res.status[0] == "ok" and res.status[1].startswith("default command is not finite")
    assert res.commands[2] == pytest.approx([V, -SIM.profile.w_max])
    assert any(m.startswith("a: inputs ok") for m in res.infos)
    # Default commands expire after default_timeout.
    res = team.tick(3.5)
    assert all(s.startswith(("odometry is stale", "default command")) for s in res.status)


def test_conflicting_odometry_stops_the_robot_until_it_is_consistent():
    """Issue 39: a second publisher on a robot's odometry topic claiming another pose made the
    filter act on 3 to 5 % of ticks (100 % with one source) while the status said ok. Readings
    no robot could produce (a jump faster than v_max, a turn faster than w_max, a stamp that
    goes back) stop it, say why, and it drives again once one source is consistent."""
    team = TeamFilter(SIM, ["a", "b"], "hj-pairwise", extrapolate=False)
    for k in range(6):  # a head-on pair 0.45 m apart; b's topic has two publishers
        t = 1.0 + 0.05 * k
        _feed(team, 0, (0, 0, 0), t)
        _feed(team, 1, (0.45, 0, math.pi) if k % 2 == 0 else (3.0, 2.0, 0.0), t)
        res = team.tick(t + 0.01)
        if k:
            assert res.status[1].startswith("odometry jumped") and np.all(res.commands[1] == 0)
            assert "stopped until its odometry is consistent for 0.5 s" in res.status[1]
        if k == 1:
            assert any(w.startswith("b: zero command: odometry jumped") for w in res.warnings)
    # One source again: still stopped for odom_timeout, then it drives (and avoids a).
    for k in range(12):
        t = 1.3 + 0.05 * k
        _feed(team, 0, (0, 0, 0), t)
        _feed(team, 1, (0.45, 0, math.pi), t)
    res = team.tick(1.3 + 0.05 * 11 + 0.01)
    assert res.status == ["ok", "ok"] and res.overriding.all()
    # A stamp that goes back is refused as well, and the older pose never replaces the newer.
    team.set_odometry(1, 0.45, 0.0, kinematics.quaternion_from_yaw(math.pi), 1.0)
    res = team.tick(1.9)
    assert res.status[1].startswith("odometry stamp went back")
    # A turn faster than w_max in place.
    team2 = TeamFilter(SIM, ["a"], "none", extrapolate=False)
    _feed(team2, 0, (0, 0, 0), 1.0)
    _feed(team2, 0, (0, 0, 2.0), 1.1)
    assert team2.tick(1.15).status[0].startswith("odometry turned 2.00 rad in 0.10 s")
    # Moving at v_max is consistent.
    _feed(team2, 0, (SIM.profile.v_max * 1.0, 0, 2.0), 2.2)
    _feed(team2, 0, (SIM.profile.v_max * 1.1, 0, 2.0), 2.3)
    assert team2.tick(2.35).status == ["ok"]


def test_team_filter_survives_a_failing_policy():
    class Broken:
        def __call__(self, poses, default, active):
            raise RuntimeError("boom")

    team = TeamFilter(SIM, ["a", "b"], control=Broken())
    _feed(team, 0, (0, 0, 0), 0.0)
    _feed(team, 1, (3, 0, 0), 0.0)
    res = team.tick(0.05)
    assert np.all(res.commands == 0) and "boom" in res.errors[0]


def test_lrcam_ros_without_rospy_is_one_line_naming_make_ros_deps(monkeypatch, capsys):
    from lrcam.cli import main

    monkeypatch.setitem(sys.modules, "rospy", None)  # import rospy -> ImportError
    assert main(["ros", "--robots", "a,b", "--policy", "hj-pairwise"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "make ros-deps" in err and err.startswith("lrcam:")
    assert main(["ros", "--robots", "a", "stray"]) == 2  # not a name:=value ROS argument


def test_a_node_stopped_by_a_signal_exits_as_a_shell_expects():
    """rospy's SIGINT handler shuts the node down and swallows the KeyboardInterrupt: the
    shutdown reason it passes to the hooks decides the exit code (130 after Ctrl-C)."""
    from lrcam.ros import shutdown_exit_code

    assert shutdown_exit_code(f"signal-{int(signal.SIGINT)}") == 130
    assert shutdown_exit_code("keyboard interrupt") == 130  # Ctrl-C inside rospy.spin
    assert shutdown_exit_code(f"signal-{int(signal.SIGTERM)}") == 143
    assert shutdown_exit_code("user request") == 0  # rosnode kill
    assert shutdown_exit_code("") == 0


def test_launch_file_names_four_turtlebots_and_shipped_executables():
    root = ET.parse(ROS_PKG / "launch" / "lrcam_four.launch").getroot()
    pkg = ET.parse(ROS_PKG / "package.xml").getroot().findtext("name")
    nodes = root.findall(".//node")
    assert nodes and {n.get("pkg") for n in nodes} == {pkg}
    for n in nodes:
        script = ROS_PKG / "scripts" / n.get("type")
        assert script.is_file() and os.access(script, os.X_OK), script
    robots = {a.get("name"): a.get("default") for a in root.findall("arg")}["robots"]
    assert robots == "tb3_0,tb3_1,tb3_2,tb3_3"


def test_tick_benchmark_runs():
    from lrcam.bench import bench_ticks

    r = bench_ticks(SIM, "hj-pairwise", robots=3, ticks=5)
    assert r["ticks"] == 5 and r["median_ms"] > 0


def test_bench_command_times_the_named_team(capsys):
    """`lrcam ros --bench` (no ROS needed): the robots given, as a line or as JSON."""
    argv = ["ros", "--bench", "--bench-ticks", "4", "--policy", "hj-pairwise", "--robots",
            "a,b,c"]
    assert main(argv) == 0
    line = capsys.readouterr().out
    assert line.startswith("hj-pairwise, 3 robots, 4 ticks: median ") and "p99" in line
    assert main([*argv, "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert (r["robots"], r["ticks"], r["policy"]) == (3, 4, "hj-pairwise")
    assert 0 < r["median_ms"] <= r["max_ms"] and r["machine"]["cpu_count"] >= 1


# ----------------------------------------------------------------------------------------------
# with ROS: a rosmaster on a free loopback port, the nodes as subprocesses, and this process as
# one more node (it publishes the default commands and test odometry, and records).

STEP_S = 0.1


def _require_ros():
    if ROS_MISSING:
        msg = f"ROS 1 tests need Debian's rospy: {ROS_MISSING}; run `make ros-deps`"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _stop(procs: list[subprocess.Popen], timeout: float = 5.0) -> None:
    """SIGTERM to each (by PID), then SIGKILL to any still running after the timeout."""
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    end = time.monotonic() + timeout
    for proc in procs:
        try:
            proc.wait(max(end - time.monotonic(), 0.01))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


class Ros:
    """The master, the processes started, and this process's recordings."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.port = _free_port()
        self.env = dict(os.environ, ROS_MASTER_URI=f"http://localhost:{self.port}",
                        ROS_HOSTNAME="localhost", ROS_HOME=str(tmp / "home"),
                        ROS_LOG_DIR=str(tmp / "log"), PYTHONUNBUFFERED="1",
                        JAX_PLATFORMS="cpu")  # XLA_FLAGS: the suite's (tests/conftest.py)
        self.env.pop("ROS_IP", None)
        self.procs: list[subprocess.Popen] = []
        self.logs: dict[str, Path] = {}
        self.lock = threading.Lock()
        self.odom: dict[str, list] = defaultdict(list)  # ns -> [(stamp, x, y, yaw)]
        self.cmd: dict[str, list] = defaultdict(list)  # ns -> [(t, v, w)]
        self.latest: dict[tuple[str, str], object] = {}  # (ns, what) -> last value
        self.subs: list = []
        self.pubs: dict[tuple[str, str], object] = {}

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        log = self.tmp / f"{name}.log"
        self.logs[name] = log
        with open(log, "wb") as f:
            proc = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, env=self.env,
                                    stdin=subprocess.DEVNULL)
        self.procs.append(proc)
        return proc

    def lrcam(self, name: str, *args: str) -> subprocess.Popen:
        return self.start(name, [sys.executable, "-m", "lrcam", *args, f"__name:={name}"])

    def log(self, name: str) -> str:
        return self.logs[name].read_text(errors="replace")

    def close(self) -> None:
        """The nodes first (they unregister with the master as they go), the master last."""
        _stop(self.procs[1:])
        _stop(self.procs[:1])

    # recording (rospy callback threads)

    def watch(self, ns: str, odom: bool = False, outputs: bool = False) -> None:
        if odom:
            self.subs.append(rospy.Subscriber(f"/{ns}/odom", Odometry, self._on_odom, ns))
        if outputs:
            self.subs.append(rospy.Subscriber(f"/{ns}/cmd_vel", Twist, self._on_cmd, ns))
            for what, cls in (("overriding", Bool), ("safety_value", Float32),
                              ("status", String)):
                self.subs.append(rospy.Subscriber(f"/{ns}/lrcam/{what}", cls, self._on_value,
                                                  (ns, what)))

    def _on_odom(self, msg, ns):
        p = msg.pose.pose
        yaw = kinematics.yaw_from_quaternion(p.orientation.x, p.orientation.y, p.orientation.z,
                                             p.orientation.w)
        with self.lock:
            self.odom[ns].append((msg.header.stamp.to_sec(), p.position.x, p.position.y, yaw))

    def _on_cmd(self, msg, ns):
        with self.lock:
            self.cmd[ns].append((time.monotonic(), msg.linear.x, msg.angular.z))

    def _on_value(self, msg, key):
        with self.lock:
            self.latest[key] = msg.data

    def value(self, ns, what):
        with self.lock:
            return self.latest.get((ns, what))

    def last_cmd(self, ns):
        with self.lock:
            return self.cmd[ns][-1][1:] if self.cmd[ns] else None

    def pub(self, name: str, cls) -> object:
        key = (name, cls._type)
        if key not in self.pubs:
            self.pubs[key] = rospy.Publisher(name, cls, queue_size=10)
        return self.pubs[key]


@pytest.fixture(scope="module")
def ros(tmp_path_factory):
    _require_ros()
    tmp = tmp_path_factory.mktemp("ros")
    r = Ros(tmp)
    saved = {k: os.environ.get(k) for k in ("ROS_MASTER_URI", "ROS_HOSTNAME", "ROS_HOME",
                                            "ROS_LOG_DIR", "ROS_IP")}
    try:
        master = r.start("rosmaster", ["rosmaster", "--core", "-p", str(r.port)])
        proxy = xmlrpc.client.ServerProxy(r.env["ROS_MASTER_URI"])

        def master_up():
            try:
                return proxy.getPid("/test")[0] == 1
            except OSError:
                return False

        wait_for(master_up, 15, "rosmaster", master)
        for k in saved:
            if k in r.env:
                os.environ[k] = r.env[k]
            else:
                os.environ.pop(k, None)
        rospy.init_node("lrcam_test", anonymous=True, disable_signals=True, disable_rosout=True)
        yield r
    finally:
        if rospy.core.is_initialized():
            rospy.signal_shutdown("tests done")
        r.close()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


# The trials: groups of simulated robots 20 m apart, all driven at once by straight-line default
# controllers (constant v_max, w = 0). "+" groups go through a team node, "-" groups do not.
R = 1.0
CIRCLE = [(R * math.cos(a), R * math.sin(a), a + math.pi)
          for a in np.pi / 2 * np.arange(4) + np.array([0.0, 0.03, -0.02, 0.01])]
GROUPS: dict[str, list[tuple[float, float, float]]] = {
    "head+": [(-R, 0.0, 0.0), (R, 0.02, math.pi)],
    "head-": [(-R, 0.0, 0.0), (R, 0.02, math.pi)],
    "circle+": CIRCLE,
    "circle-": CIRCLE,
}
TEAMS = {"head+": "hj-pairwise", "circle+": "hj-rule"}
if HAVE_LRCAM:
    GROUPS["lrcam+"] = CIRCLE
    TEAMS["lrcam+"] = "lrcam"
# A robot driving at the wall of a map (a latched OccupancyGrid on /test_map, as map_server
# publishes it), through a team node that reads it; the wall's face is at the group's x = 0.
GROUPS["wall+"] = [(-1.2, 0.0, 0.0)]
TEAMS["wall+"] = "hj-pairwise"
MAP_TOPIC = "/test_map"


def _map(ox: float, oy: float) -> OccupancyGrid:
    """A wall two 5 cm cells thick from x = ox, y in [oy - 1, oy + 1.05]."""
    msg = OccupancyGrid()
    msg.info.resolution, msg.info.width, msg.info.height = 0.05, 20, 41
    msg.info.origin.position.x, msg.info.origin.position.y = ox - 0.5, oy - 1.0
    msg.info.origin.orientation.w = 1.0
    data = np.zeros((41, 20), np.int8)
    data[:, 10:12] = 100
    msg.data = data.ravel().tolist()
    return msg
TRIAL_S = 11.0
GOAL = (0.6, 0.4)


def _names(group: str) -> list[str]:
    tag = group.replace("+", "_on").replace("-", "_off")
    return [f"{tag}{i}" for i in range(len(GROUPS[group]))]


def _offset(k: int) -> tuple[float, float]:
    return 20.0 * (k % 3), 20.0 * (k // 3)


@pytest.fixture(scope="module")
def nodes(ros):
    """Every node, started together so their start-ups (JAX compiles) overlap."""
    poses, names = [], []
    for k, group in enumerate(GROUPS):
        ox, oy = _offset(k)
        for ns, (x, y, th) in zip(_names(group), GROUPS[group], strict=True):
            names.append(ns)
            poses.append(f"{ns}={x + ox},{y + oy},{th}")
    names.append("goal0")
    poses.append("goal0=-40,0,1.0")
    procs = {"sim": ros.lrcam("sim", "ros-sim", "--robots", ",".join(names), "--poses",
                              ";".join(poses))}
    latched = rospy.Publisher(MAP_TOPIC, OccupancyGrid, queue_size=1, latch=True)
    latched.publish(_map(*_offset(list(GROUPS).index("wall+"))))
    ros.pubs[MAP_TOPIC, "map"] = latched
    for group, policy in TEAMS.items():
        extra = ["--map-topic", MAP_TOPIC] if group == "wall+" else []
        procs[group] = ros.lrcam(f"team_{group[:-1]}", "ros", "--robots",
                                 ",".join(_names(group)), "--policy", policy, *extra)
    # No extrapolation here: the test's odometry stands still whatever the command, so moving it
    # along the command would make f1 flicker in and out of overriding.
    procs["faults"] = ros.lrcam("faults", "ros", "--robots", "f0,f1,f2", "--policy",
                                "hj-pairwise", "_warn_period:=1.0", "_extrapolate:=false")
    procs["goals"] = ros.lrcam("goals", "ros-goals", "--goals",
                               f"goal0={GOAL[0] - 40},{GOAL[1]}", "--cmd-topic", "cmd_vel")
    for ns in names:
        ros.watch(ns, odom=True, outputs=any(ns in _names(g) for g in TEAMS))
    for ns in ("f0", "f1", "f2"):
        ros.watch(ns, outputs=True)
    return procs


@pytest.fixture(scope="module")
def trials(ros, nodes):
    """Run every group for TRIAL_S seconds: the closest approach and the least distance a robot
    travelled, per group. The default commands keep coming afterwards (for the shutdown test)."""
    pubs = []
    for group in GROUPS:
        topic = "cmd_vel_default" if group in TEAMS else "cmd_vel"
        pubs += [ros.pub(f"/{ns}/{topic}", Twist) for ns in _names(group)]
    wait_for(lambda: all(ros.odom[ns] for g in GROUPS for ns in _names(g)), 60,
             "odometry from the simulated robots", nodes["sim"])
    for group in TEAMS:
        wait_for(lambda g=group: all(ros.cmd[ns] for ns in _names(g)), 60,
                 f"the {group} team node's first commands", nodes[group])
    wait_for(lambda: all(p.get_num_connections() > 0 for p in pubs), 10,
             "connections to the default-command topics")
    time.sleep(0.5)  # the team nodes' own connections to the simulator
    go = Twist()
    go.linear.x = V
    t0 = rospy.get_time()
    timer = rospy.Timer(rospy.Duration(STEP_S), lambda _: [p.publish(go) for p in pubs])
    time.sleep(TRIAL_S)
    t_end = rospy.get_time()
    gaps, travelled, reach = {}, {}, {}
    with ros.lock:
        for ns in _names("wall+"):
            reach[ns] = max(x for stamp, x, _, _ in ros.odom[ns] if t0 <= stamp <= t_end)
        for group in GROUPS:
            ns = _names(group)
            by_stamp: dict[float, dict] = defaultdict(dict)
            for name in ns:
                for stamp, x, y, _ in ros.odom[name]:
                    if t0 <= stamp <= t_end:
                        by_stamp[stamp][name] = (x, y)
            frames = [np.array([f[n] for n in ns]) for f in by_stamp.values() if len(f) == len(ns)]
            assert len(frames) > 0.8 * TRIAL_S / STEP_S, f"{group}: only {len(frames)} frames"
            xy = np.stack(frames)  # [T, N, 2]
            dist = np.linalg.norm(xy[:, :, None] - xy[:, None, :], axis=-1)
            dist[:, np.arange(len(ns)), np.arange(len(ns))] = np.inf
            gaps[group] = float(dist.min())
            travelled[group] = float(np.linalg.norm(np.diff(xy, axis=0), axis=-1).sum(0).min())
    print(f"closest approach [m]: {gaps}; least distance travelled [m]: {travelled}")
    yield {"gaps": gaps, "travelled": travelled, "reach": reach}
    timer.shutdown()


def test_a_latched_map_keeps_a_robot_off_its_wall(trials, ros):
    ox = _offset(list(GROUPS).index("wall+"))[0]
    reach = trials["reach"][_names("wall+")[0]]
    assert reach <= ox - SIM.obstacle_radius + 0.02, reach  # the wall's face is at x = ox
    assert reach > ox - 1.2 + 0.5  # it drove towards it: the test is real
    assert f"map on {MAP_TOPIC}: 20 x 41 cells of 0.05 m, 4 wall segments" in ros.log("team_wall")


def test_head_on_pair_collides_without_the_node(trials):
    assert trials["gaps"]["head-"] < D


def test_head_on_pair_does_not_collide_with_the_node(trials, ros):
    assert trials["gaps"]["head+"] >= D, trials["gaps"]
    assert trials["travelled"]["head+"] > 1.5  # it got somewhere: not safe by standing still


def test_four_crossing_a_circle_collide_without_the_node(trials):
    assert trials["gaps"]["circle-"] < D


def test_four_crossing_a_circle_do_not_collide_with_the_node(trials):
    assert trials["gaps"]["circle+"] >= D, trials["gaps"]
    assert trials["travelled"]["circle+"] > 1.5


@pytest.mark.skipif(not HAVE_LRCAM, reason="no shipped lrcam checkpoint yet")
def test_four_crossing_a_circle_with_the_lrcam_policy(trials):
    assert trials["gaps"]["lrcam+"] >= D, trials["gaps"]
    assert trials["travelled"]["lrcam+"] > 1.5


def test_goal_node_drives_a_robot_to_its_goal(trials, ros):
    _, x, y, _ = ros.odom["goal0"][-1]
    assert math.hypot(x + 40 - GOAL[0], y - GOAL[1]) < SIM.goal_tolerance + 0.03


def test_node_sends_zero_commands_on_shutdown(trials, nodes, ros):
    proc = nodes["head+"]
    ns = _names("head+")
    assert all(ros.last_cmd(n)[0] > 0.05 for n in ns)  # still driving
    proc.send_signal(signal.SIGINT)  # what roslaunch sends
    assert proc.wait(15) == 130  # rospy's handler swallows the interrupt; the exit code keeps it
    time.sleep(0.3)
    assert all(ros.last_cmd(n) == (0.0, 0.0) for n in ns)
    with ros.lock:
        before = [ros.odom[n][-1][1:3] for n in ns]
    time.sleep(0.4)
    with ros.lock:
        after = [ros.odom[n][-1][1:3] for n in ns]
    assert np.allclose(before, after, atol=1e-9)  # the simulated robots stopped
    assert "sent zero commands" in ros.log("team_head")


# Fault handling: this process plays robots f0, f1, f2 (their odometry and default commands).


class Rig(FaultRig):
    def __init__(self, ros: Ros) -> None:
        super().__init__(ros)
        self.odom_pubs = {ns: ros.pub(f"/{ns}/odom", Odometry) for ns in ("f0", "f1", "f2")}
        self.default_pubs = {ns: ros.pub(f"/{ns}/cmd_vel_default", Twist) for ns in ("f0", "f1")}
        self.timer = rospy.Timer(rospy.Duration(STEP_S), lambda _event: self.send_all())

    @staticmethod
    def odometry(x, y, q) -> Odometry:
        msg = Odometry()
        msg.header.stamp = rospy.Time.now()
        p = msg.pose.pose
        p.position.x, p.position.y = x, y
        p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = q
        return msg

    def odometry_message(self, x, y, q) -> Odometry:
        return self.odometry(x, y, q)

    def send_odometry(self, ns, msg) -> None:
        self.odom_pubs[ns].publish(msg)

    def send_default(self, ns, cmd) -> None:
        t = Twist()
        t.linear.x, t.angular.z = cmd
        self.default_pubs[ns].publish(t)


@pytest.fixture(scope="module")
def rig(ros, nodes):
    wait_for(lambda: ros.value("f0", "status") is not None, 60, "the fault node",
             nodes["faults"])
    r = Rig(ros)
    wait_for(lambda: all(p.get_num_connections() > 0 for p in r.odom_pubs.values()), 10,
             "the fault node's odometry subscriptions", nodes["faults"])
    yield r
    r.timer.shutdown()


def test_no_default_command_yet_gives_zero(rig, nodes):
    rig.normal(nodes["faults"])
    wait_for(lambda: rig.status("f2") == "no default command yet", 3, "f2's status")
    assert rig.bus.last_cmd("f2") == (0.0, 0.0)
    assert rig.bus.last_cmd("f1") == pytest.approx((0.1, 0.5))


def _warnings(ros, text):
    return sum(text in line for line in ros.log("faults").splitlines())


def test_stale_odometry_stops_the_robot_and_keeps_it_as_an_obstacle(rig, nodes):
    proc, ros = nodes["faults"], rig.bus
    rig.normal(proc)
    rig.odom["f1"] = (0.6, 0.0, math.pi)  # f1 drives at f0
    wait_for(lambda: ros.value("f1", "overriding") is True, 3, "f1 avoiding f0")
    before = _warnings(ros, "f0: zero command: odometry is stale")
    rig.odom["f0"] = None  # f0 goes silent
    t0 = time.monotonic()
    wait_for(lambda: rig.status("f0").startswith("odometry is stale"), 2, "f0 stale", proc)
    assert time.monotonic() - t0 < 0.5 + 0.7  # the 0.5 s timeout, not some other
    wait_for(lambda: ros.last_cmd("f0") == (0.0, 0.0), 1, "f0's zero command")
    time.sleep(2.5)
    assert ros.last_cmd("f0") == (0.0, 0.0)
    # f1 still sees f0 at its last pose: without it f1 would have nobody near.
    assert ros.value("f1", "overriding") is True and ros.value("f1", "safety_value") < 0.2
    warned = _warnings(ros, "f0: zero command: odometry is stale") - before
    stale_s = time.monotonic() - t0 - 0.5
    # Throttled to one per warn_period (1 s here), not one per tick (10 per second).
    assert 2 <= warned <= stale_s / 1.0 + 1.5, (warned, stale_s)
    rig.odom["f0"] = (0.0, 0.0, 0.0)
    wait_for(lambda: rig.status("f0") == "ok", 2, "f0 ok again", proc)
    assert proc.poll() is None


def test_nan_odometry_stops_the_robot_and_keeps_its_last_pose(rig, nodes):
    proc, ros = nodes["faults"], rig.bus
    rig.normal(proc)
    rig.odom["f1"] = (0.6, 0.0, math.pi)
    wait_for(lambda: ros.value("f1", "overriding") is True, 3, "f1 avoiding f0")
    rig.odom["f0"] = lambda: rig.odometry(math.nan, 0.0, (0, 0, 0, 1))
    wait_for(lambda: rig.status("f0").startswith("odometry unusable: position is not finite"),
             2, "f0 unusable", proc)
    wait_for(lambda: ros.last_cmd("f0") == (0.0, 0.0), 1, "f0's zero command")
    time.sleep(0.5)
    assert ros.value("f1", "overriding") is True
    assert _warnings(ros, "f0: zero command: odometry unusable: position is not finite") >= 1
    rig.odom["f0"] = (0.0, 0.0, 0.0)
    wait_for(lambda: rig.status("f0") == "ok", 2, "f0 ok again", proc)


def test_malformed_messages_do_not_kill_the_node(rig, nodes):
    proc, ros = nodes["faults"], rig.bus
    rig.normal(proc)

    class Garbage(genpy.Message):  # claims to be an Odometry, is three bytes
        __slots__: list[str] = []
        _type, _md5sum, _full_text = Odometry._type, Odometry._md5sum, Odometry._full_text
        _has_header = False

        def serialize(self, buff):
            buff.write(b"\x01\x02\x03")

    rig.odom["f0"] = None
    garbage = rospy.Publisher("/f0/odom", Garbage, queue_size=10)
    for _ in range(3):
        garbage.publish(Garbage())
        time.sleep(0.05)
    # rospy drops the connection after such a message; the node notices and subscribes again.
    rig.odom["f0"] = (0.0, 0.0, 0.0)
    wait_for(lambda: rig.status("f0").startswith("odometry is stale"), 2, "f0 stale", proc)
    wait_for(lambda: rig.status("f0") == "ok", 8, "f0's odometry back", proc)
    assert "subscribing again" in ros.log("faults")
    garbage.unregister()
    bad = {
        "zero quaternion": lambda: rig.odometry(0.0, 0.0, (0, 0, 0, 0)),
        "infinite position": lambda: rig.odometry(math.inf, 0.0, (0, 0, 0, 1)),
        "absurd position": lambda: rig.odometry(1e300, 0.0, (0, 0, 0, 1)),
    }
    for what, make in bad.items():
        rig.odom["f0"] = make
        wait_for(lambda: rig.status("f0").startswith("odometry unusable"), 2, what, proc)
        wait_for(lambda: ros.last_cmd("f0") == (0.0, 0.0), 1, f"zero command after {what}")
    rig.default["f1"] = (math.nan, 0.0)
    wait_for(lambda: rig.status("f1").startswith("default command is not finite"), 2,
             "f1's NaN default", proc)
    rig.default["f1"] = (1e9, -1e9)  # clipped to the profile's limits
    wait_for(lambda: ros.last_cmd("f1") == pytest.approx((V, -SIM.profile.w_max)), 2,
             "f1's clipped command", proc)
    wrong = rospy.Publisher("/f2/cmd_vel_default", String, queue_size=1)  # wrong type
    for _ in range(3):
        wrong.publish(String(data="forward please"))
        time.sleep(0.1)
    wait_for(lambda: "/f2/cmd_vel_default is published as std_msgs/String, lrcam expects "
             "geometry_msgs/Twist" in ros.log("faults"), 4, "the wrong type reported", proc)
    wrong.unregister()
    rig.normal(proc)  # everything recovers, and the node is still running
    assert rig.status("f2") == "no default command yet"
    assert proc.poll() is None
