"""The ROS 2 layer: message bytes against rosbags' CDR serialiser, ROS 2 parameters, then the
nodes on DDS inside a loopback-only network namespace (tests/helpers.py: loopback_netns) with the
loopback Cyclone DDS configuration: simulated robots, straight-line default controllers, the
TurtleBot3 recipe's params file, faults.

The DDS tests need root (for the namespace). Without it they skip, except when CI is set: then
they fail, so that CI cannot pass by skipping them.
"""

from __future__ import annotations

import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from lrcam.config import SimConfig
from lrcam.ros import kinematics
from lrcam.ros2 import LOOPBACK_CONFIG, dds_topic, params

if not os.environ.get("CI"):  # the dev extra installs both; CI must not skip
    pytest.importorskip("cyclonedds")
    pytest.importorskip("rosbags")
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from helpers import FaultRig, loopback_netns, wait_for  # noqa: E402
from lrcam.ros2 import msgs  # noqa: E402

SIM = SimConfig()
D = SIM.danger_radius
V = SIM.profile.v_max
RECIPE = Path(__file__).resolve().parents[1] / "src" / "lrcam" / "ros2" / "params" / \
    "turtlebot3_four.yaml"
TS = get_typestore(Stores.ROS2_JAZZY)

# ----------------------------------------------------------------------------------------------
# without DDS


def _rb(name, **fields):
    return TS.types[name](**fields)


def _rb_header(sec, ns, frame):
    return _rb("std_msgs/msg/Header", stamp=_rb("builtin_interfaces/msg/Time", sec=sec,
                                                nanosec=ns), frame_id=frame)


def _rb_twist(v, w):
    vec = TS.types["geometry_msgs/msg/Vector3"]
    return _rb("geometry_msgs/msg/Twist", linear=vec(x=v, y=0.5, z=-1.0),
               angular=vec(x=0.25, y=-2.0, z=w))


COV = np.arange(36, dtype=np.float64) / 7.0


def _rb_odometry(x, y, q):
    pose = _rb("geometry_msgs/msg/Pose",
               position=_rb("geometry_msgs/msg/Point", x=x, y=y, z=0.01),
               orientation=_rb("geometry_msgs/msg/Quaternion", x=q[0], y=q[1], z=q[2], w=q[3]))
    return _rb("nav_msgs/msg/Odometry", header=_rb_header(1_800_000_000, 123_456_789, "tb3/odom"),
               child_frame_id="tb3/base_footprint",
               pose=_rb("geometry_msgs/msg/PoseWithCovariance", pose=pose, covariance=COV),
               twist=_rb("geometry_msgs/msg/TwistWithCovariance", twist=_rb_twist(0.2, -0.7),
                         covariance=-COV))


def _twist(v, w):
    return msgs.Twist(linear=msgs.Vector3(x=v, y=0.5, z=-1.0),
                      angular=msgs.Vector3(x=0.25, y=-2.0, z=w))


def _header():
    return msgs.Header(stamp=msgs.Time(sec=1_800_000_000, nanosec=123_456_789),
                       frame_id="tb3/odom")


def _odometry(x, y, q):
    odom = msgs.Odometry(header=_header(), child_frame_id="tb3/base_footprint")
    odom.pose.pose = msgs.Pose(position=msgs.Point(x=x, y=y, z=0.01),
                               orientation=msgs.Quaternion(*q))
    odom.pose.covariance = list(COV)
    odom.twist.twist = _twist(0.2, -0.7)
    odom.twist.covariance = list(-COV)
    return odom


Q = kinematics.quaternion_from_yaw(2.5)
PAIRS = {
    "builtin_interfaces/msg/Time": (msgs.Time(sec=-3, nanosec=999_999_999),
                                    _rb("builtin_interfaces/msg/Time", sec=-3,
                                        nanosec=999_999_999)),
    "std_msgs/msg/Header": (_header(), _rb_header(1_800_000_000, 123_456_789, "tb3/odom")),
    "geometry_msgs/msg/Pose": (
        msgs.Pose(position=msgs.Point(x=1.5, y=-2.0, z=0.01), orientation=msgs.Quaternion(*Q)),
        _rb("geometry_msgs/msg/Pose", position=_rb("geometry_msgs/msg/Point", x=1.5, y=-2.0,
                                                   z=0.01),
            orientation=_rb("geometry_msgs/msg/Quaternion", x=Q[0], y=Q[1], z=Q[2], w=Q[3]))),
    "geometry_msgs/msg/Twist": (_twist(0.22, -2.84), _rb_twist(0.22, -2.84)),
    "geometry_msgs/msg/TwistStamped": (
        msgs.TwistStamped(header=_header(), twist=_twist(0.1, 0.3)),
        _rb("geometry_msgs/msg/TwistStamped", header=_rb_header(1_800_000_000, 123_456_789,
                                                                "tb3/odom"),
            twist=_rb_twist(0.1, 0.3))),
    "nav_msgs/msg/Odometry": (_odometry(1.5, -2.0, Q), _rb_odometry(1.5, -2.0, Q)),
    "std_msgs/msg/Bool": (msgs.Bool(data=True), _rb("std_msgs/msg/Bool", data=True)),
    "std_msgs/msg/Float32": (msgs.Float32(data=0.375), _rb("std_msgs/msg/Float32",
                                                          data=np.float32(0.375))),
    "std_msgs/msg/String": (msgs.String(data="odometry is stale (0.61 s old)"),
                            _rb("std_msgs/msg/String", data="odometry is stale (0.61 s old)")),
}


@pytest.mark.parametrize("name", sorted(PAIRS))
def test_bytes_equal_those_of_rosbags_and_rosbags_bytes_decode(name):
    ours, theirs = PAIRS[name]
    pkg, _, typ = name.split("/")
    assert type(ours).__idl_typename__ == f"{pkg}::msg::dds_::{typ}_"  # ROS 2's DDS type name
    expected = bytes(TS.serialize_cdr(theirs, name))
    assert expected[:2] == b"\x00\x01"  # CDR little-endian (XCDR1) encapsulation
    assert ours.serialize() == expected
    assert type(ours).deserialize(expected) == ours


def test_time_conversions_and_dds_topic_names():
    assert msgs.seconds(msgs.stamp(1_800_000_000.25)) == pytest.approx(1_800_000_000.25)
    assert msgs.stamp(1.5) == msgs.Time(sec=1, nanosec=500_000_000)
    assert math.isnan(msgs.seconds(msgs.Time(sec=1, nanosec=2_000_000_000)))
    assert dds_topic("/tb3_0", "lrcam/overriding") == "rt/tb3_0/lrcam/overriding"
    assert msgs.velocity(msgs.command(msgs.TwistStamped, 0.2, -1.0, 5.0)) == (0.2, -1.0)


class _FakeWriter:
    """Answers wait_for_acks(0) as cyclonedds 11.0.1's DataWriter does: True once acknowledged
    (after ``ack_after_s``, never if None), else its AttributeError bug, or ``error``."""

    def __init__(self, ack_after_s=None, error=None):
        self.t0, self.ack_after_s, self.error, self.asked = time.monotonic(), ack_after_s, error, 0

    def wait_for_acks(self, timeout):
        self.asked += 1
        if self.error is not None:
            raise self.error
        if self.ack_after_s is not None and time.monotonic() - self.t0 >= self.ack_after_s:
            return True
        raise AttributeError("type object 'Exception' has no attribute 'DDS_RETCODE_TIMEOUT'")


def test_waiting_for_acks_survives_the_binding_bug_and_waits_for_every_writer(monkeypatch):
    """Issue 39, 9, without DDS: a writer that never gets its acknowledgement (the binding's
    AttributeError) or fails (DDSException) neither raises nor cuts the others' wait short."""
    from cyclonedds.core import DDSException

    from lrcam.ros2 import wire

    monkeypatch.setattr(wire, "DataWriter", _FakeWriter)
    never, failing = _FakeWriter(), _FakeWriter(error=DDSException(-3, "bad"))
    late, soon = _FakeWriter(ack_after_s=0.3), _FakeWriter(ack_after_s=0.0)
    t0 = time.monotonic()
    got = wire.wait_for_acks([never, failing, "a reader", late, soon], 1.0)
    took = time.monotonic() - t0
    assert got[never] == "not acknowledged within 1 s" and never.asked > 10
    assert "DDSException" in got[failing] and failing.asked == 1
    assert got[late] is None and got[soon] is None and soon.asked == 1
    assert len(got) == 4 and 1.0 <= took < 1.5, took


def test_ros2_parameters_flags_then_p_then_params_file(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    robots: [a, b]\n    goals: {a: [1, 0]}\n"
                 "lrcam:\n  ros__parameters:\n    rate: 5\n    odom_timeout: 0.8\n"
                 "    origins: {a: [1, 2, 0.5]}\n")
    ros_args = ["--ros-args", "--params-file", str(f), "-p", "rate:=20.0"]
    name, cfg = params.resolve(params.TEAM, {"odom_timeout": "1.5"}, ros_args, "lrcam")
    assert name == "lrcam" and cfg["robots"] == ("a", "b") and cfg["rate"] == 20.0
    assert cfg["odom_timeout"] == 1.5 and cfg["origins"] == {"a": (1, 2, 0.5)}
    assert cfg["cmd_stamped"] is False and cfg["domain_id"] == 0  # `goals` (in /**) ignored
    name, cfg = params.resolve(params.TEAM, {}, ["-r", "__node:=other", "--params-file",
                                                 str(f)], "lrcam")
    assert name == "other" and cfg["rate"] == 10.0  # the lrcam section is not other's
    with pytest.raises(ValueError, match="unknown ROS parameter 'rtae'"):
        params.resolve(params.TEAM, {}, ["-p", "rtae:=5"], "lrcam")
    with pytest.raises(ValueError, match=r"ROS parameter ~domain_id: must be an integer"):
        params.resolve(params.TEAM, {}, ["-p", "domain_id:=300"], "lrcam")
    with pytest.raises(ValueError, match="unsupported remapping 'cmd_vel:=x'"):
        params.resolve(params.TEAM, {}, ["-r", "cmd_vel:=x"], "lrcam")
    with pytest.raises(ValueError, match=r"params file .*missing.yaml"):
        params.resolve(params.TEAM, {}, ["--params-file", str(tmp_path / "missing.yaml")], "x")


def test_recipe_params_file_configures_all_three_nodes():
    args = ["--ros-args", "--params-file", str(RECIPE)]
    _, team = params.resolve(params.TEAM, {}, args, "lrcam")
    _, goals = params.resolve(params.GOALS, {}, args, "lrcam_goals")
    _, sim = params.resolve(params.SIM, {}, args, "lrcam_sim")
    robots = ("tb3_0", "tb3_1", "tb3_2", "tb3_3")
    assert team["robots"] == goals["robots"] == sim["robots"] == robots
    assert team["origins"] == goals["origins"] == sim["origins"] == sim["poses"]
    assert set(goals["goals"]) == set(robots)


def test_launch_file_starts_the_shipped_nodes_from_one_params_file(capsys):
    """ROS 2's launch is not installable here: the launch file's command lines (plain Python)
    are checked instead, each against the CLI of the node it starts and the params file."""
    import importlib.util

    from lrcam.cli import main
    from lrcam.cli.ros2 import SHIPPED

    assert main(["ros2", "--where", "launch"]) == 0
    path = Path(capsys.readouterr().out.strip())
    assert path.is_file() and path.name.endswith(".launch.py")
    spec = importlib.util.spec_from_file_location("lrcam_team_launch", path)
    launch = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launch)  # no `launch` import at module level
    assert launch.DEFAULT_PARAMS == RECIPE and (path.parents[2] / Path(*SHIPPED["params"])) \
        == RECIPE
    cmds = dict(launch.commands(str(RECIPE), goals=True, sim=True))
    assert list(cmds) == ["lrcam", "lrcam_goals", "lrcam_sim"]
    assert list(dict(launch.commands(str(RECIPE)))) == ["lrcam"]
    options = {"ros2": params.TEAM, "ros2-goals": params.GOALS, "ros2-sim": params.SIM}
    for name, cmd in cmds.items():
        assert cmd[0] == "lrcam" and cmd[2] == "--ros-args"
        node, cfg = params.resolve(options[cmd[1]], {}, cmd[3:], name)
        assert node == name and cfg["robots"] == tuple(f"tb3_{i}" for i in range(4))


def test_a_profile_the_policy_was_not_trained_for_says_what_to_take(tmp_path, capsys):
    from lrcam.cli import main

    robot = tmp_path / "quick.toml"  # no policy is shipped for it (burger and waffle_pi are)
    robot.write_text('name = "quick"\nv_max = 0.3\nw_max = 2.0\nradius = 0.1\n')
    assert main(["ros2", "--robots", "a,b", "--profile", str(robot), "--backend",
                 "cyclone"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "profile quick" in err
    assert "take policy hj-pairwise" in err


def test_backend_rclpy_without_rclpy_is_one_line_naming_the_fix(monkeypatch, capsys):
    from lrcam.cli import main

    monkeypatch.setitem(sys.modules, "rclpy", None)
    assert main(["ros2", "--robots", "a,b", "--backend", "rclpy"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "lrcam[rclpy]" in err and "backend cyclone" in err


def test_lrcam_ros2_without_cyclonedds_is_one_line_naming_the_extra(monkeypatch, capsys):
    from lrcam.cli import main

    monkeypatch.setitem(sys.modules, "cyclonedds.domain", None)
    assert main(["ros2", "--robots", "a,b", "--policy", "hj-pairwise"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "lrcam[ros2]" in err and err.startswith("lrcam:")
    assert main(["ros2", "--robots", "a", "--ros-args", "--log-level", "debug"]) == 2
    assert "unsupported ROS argument '--log-level'" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------
# on DDS: one loopback-only network namespace for this process and the nodes it starts; this
# process publishes the default commands and test odometry, and records.

STEP_S = 0.1


def _stop(procs, timeout=5.0):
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


class Dds:
    """The nodes started, this process's participant and its recordings."""

    def __init__(self, tmp: Path) -> None:
        from lrcam.ros2.wire import Wire

        self.tmp = tmp
        self.env = dict(os.environ, CYCLONEDDS_URI=LOOPBACK_CONFIG.as_uri(), ROS_DOMAIN_ID="7",
                        PYTHONUNBUFFERED="1", JAX_PLATFORMS="cpu")  # XLA_FLAGS: the suite's
        os.environ["CYCLONEDDS_URI"] = self.env["CYCLONEDDS_URI"]
        self.wire = Wire(7)
        self.procs: dict[str, subprocess.Popen] = {}
        self.lock = threading.Lock()
        self.odom: dict[str, list] = defaultdict(list)  # ns -> [(stamp, x, y)]
        self.cmd: dict[str, list] = defaultdict(list)  # ns -> [(v, w)]
        self.latest: dict[tuple[str, str], object] = {}
        self.writers: dict[tuple[str, str], object] = {}

    def lrcam(self, name: str, *args: str) -> subprocess.Popen:
        with open(self.tmp / f"{name}.log", "wb") as f:
            proc = subprocess.Popen([sys.executable, "-m", "lrcam", *args], stdout=f,
                                    stderr=subprocess.STDOUT, env=self.env,
                                    stdin=subprocess.DEVNULL)
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text(errors="replace")

    def watch_odom(self, ns, origin=(0.0, 0.0, 0.0)):
        def on(m, now):
            if not isinstance(m, Exception):
                p = m.pose.pose
                yaw = kinematics.yaw_from_quaternion(p.orientation.x, p.orientation.y,
                                                     p.orientation.z, p.orientation.w)
                x, y, _ = kinematics.compose(origin, (p.position.x, p.position.y, yaw))
                with self.lock:
                    self.odom[ns].append((msgs.seconds(m.header.stamp), x, y))

        self.wire.reader(ns, "odom", msgs.Odometry, on, reliable=True)

    def watch_outputs(self, ns, stamped=False):
        def on_cmd(m, now):
            if not isinstance(m, Exception):
                with self.lock:
                    self.cmd[ns].append(msgs.velocity(m))

        kind = msgs.TwistStamped if stamped else msgs.Twist
        self.wire.reader(ns, "cmd_vel", kind, on_cmd, reliable=True)
        for what, cls in (("overriding", msgs.Bool), ("safety_value", msgs.Float32),
                          ("status", msgs.String)):
            self.wire.reader(ns, f"lrcam/{what}", cls,
                             lambda m, now, k=(ns, what): self._value(k, m), reliable=True)

    def _value(self, key, m):
        if not isinstance(m, Exception):
            with self.lock:
                self.latest[key] = m.data

    def value(self, ns, what):
        with self.lock:
            return self.latest.get((ns, what))

    def last_cmd(self, ns):
        with self.lock:
            return self.cmd[ns][-1] if self.cmd[ns] else None

    def writer(self, ns, name, kind, reliable=True):
        key = (ns, name)
        if key not in self.writers:
            self.writers[key] = self.wire.writer(ns, name, kind, reliable=reliable)
        return self.writers[key]


@pytest.fixture(scope="module")
def dds(tmp_path_factory):
    problem = None
    if os.geteuid() != 0:
        problem = "not root"
    if problem is None:
        try:
            netns = loopback_netns()
            netns.__enter__()
        except OSError as err:
            problem = str(err)
    if problem is not None:
        msg = (f"the ROS 2 tests need a loopback-only network namespace (unshare -n, as root): "
               f"{problem}")
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    d = Dds(tmp_path_factory.mktemp("ros2"))
    try:
        yield d
    finally:
        _stop(list(d.procs.values()))
        del d.wire
        netns.__exit__(None, None, None)


# The trials: groups of simulated robots 20 m apart, driven by straight-line default controllers
# (this process). "+" groups go through one team node, "-" groups do not. The recipe: the four
# TurtleBot3s of the shipped params file, with their own odometry frames, the goal node and a
# team node, all from that file.
R = 1.0
CIRCLE = [(R * math.cos(a), R * math.sin(a), a + math.pi)
          for a in np.pi / 2 * np.arange(4) + np.array([0.0, 0.03, -0.02, 0.01])]
GROUPS = {"head+": [(-R, 0.0, 0.0), (R, 0.02, math.pi)],
          "head-": [(-R, 0.0, 0.0), (R, 0.02, math.pi)],
          "circle+": CIRCLE, "circle-": CIRCLE}
TRIAL_S = 11.0
RECIPE_ROBOTS = [f"tb3_{i}" for i in range(4)]
# A burger and a waffle_pi head on through an LR-CAM team node of their own (--profile
# burger,waffle_pi, and a simulator of their own with each robot's limits), 40 m from the rest.
MIXED = ["mixed0", "mixed1"]
MIXED_POSES = "mixed0=-1.0,40.0,0.0;mixed1=1.0,40.02,3.14159"
D_MIXED = 0.415  # the pair's d_ij: r_burger + r_waffle_pi + 0.09


def _names(group):
    tag = group.replace("+", "_on").replace("-", "_off")
    return [f"{tag}{i}" for i in range(len(GROUPS[group]))]


ON = _names("head+") + _names("circle+")


@pytest.fixture(scope="module")
def nodes(dds):
    """Every node, started together so that their start-ups (JAX compiles) overlap."""
    poses, names = [], []
    for k, group in enumerate(GROUPS):
        for ns, (x, y, th) in zip(_names(group), GROUPS[group], strict=True):
            names.append(ns)
            poses.append(f"{ns}={x + 20.0 * k},{y},{th}")
    recipe = ["--ros-args", "--params-file", str(RECIPE)]
    procs = {
        "sim": dds.lrcam("sim", "ros2-sim", "--robots", ",".join(names), "--poses",
                         ";".join(poses)),
        "team": dds.lrcam("team", "ros2", "--robots", ",".join(ON), "--policy", "hj-rule"),
        # No extrapolation: the test's odometry stands still whatever the command.
        "faults": dds.lrcam("faults", "ros2", "--robots", "f0,f1,f2", "--policy", "hj-pairwise",
                            "--cmd-stamped", "true", "--ros-args", "-p", "warn_period:=1.0",
                            "-p", "extrapolate:=false"),
        "recipe_sim": dds.lrcam("recipe_sim", "ros2-sim", *recipe),
        "recipe_goals": dds.lrcam("recipe_goals", "ros2-goals", *recipe),
        "recipe_team": dds.lrcam("recipe_team", "ros2", *recipe),
        "mixed_sim": dds.lrcam("mixed_sim", "ros2-sim", "--robots", ",".join(MIXED), "--poses",
                               MIXED_POSES, "--profile", "burger,waffle_pi"),
        "mixed_team": dds.lrcam("mixed_team", "ros2", "--robots", ",".join(MIXED), "--profile",
                                "burger,waffle_pi", "--policy", "lrcam"),
    }
    _, team_cfg = params.resolve(params.TEAM, {}, recipe, "lrcam")
    for ns in names:
        dds.watch_odom(ns)
    for ns in RECIPE_ROBOTS:
        dds.watch_odom(ns, team_cfg["origins"][ns])
    for ns in ON + MIXED:
        dds.watch_outputs(ns)
    for ns in MIXED:
        dds.watch_odom(ns)
    for ns in ("f0", "f1", "f2"):
        dds.watch_outputs(ns, stamped=True)
    return procs


def _closest(dds, names, t0, t1):
    """(closest approach, least distance travelled) over the odometry stamped in [t0, t1]."""
    by_stamp = defaultdict(dict)
    with dds.lock:
        for name in names:
            for stamp, x, y in dds.odom[name]:
                if t0 <= stamp <= t1:
                    by_stamp[round(stamp, 3)][name] = (x, y)
    frames = [np.array([f[n] for n in names]) for f in by_stamp.values() if len(f) == len(names)]
    # At least half the 10 Hz frames (a loaded machine delays some ticks of the simulator).
    assert len(frames) > 0.5 * (t1 - t0) / STEP_S, f"{names}: only {len(frames)} frames"
    xy = np.stack(frames)
    dist = np.linalg.norm(xy[:, :, None] - xy[:, None, :], axis=-1)
    dist[:, np.arange(len(names)), np.arange(len(names))] = np.inf
    return float(dist.min()), float(np.linalg.norm(np.diff(xy, axis=0), axis=-1).sum(0).min())


@pytest.fixture(scope="module")
def trials(dds, nodes):
    """Every group for TRIAL_S seconds; the default commands keep coming afterwards."""
    groups = {g: _names(g) for g in GROUPS}
    writers = [dds.writer(ns, "cmd_vel_default" if g.endswith("+") else "cmd_vel", msgs.Twist)
               for g, ns_list in groups.items() for ns in ns_list]
    writers += [dds.writer(ns, "cmd_vel_default", msgs.Twist) for ns in MIXED]
    wait_for(lambda: all(dds.odom[ns] for ns in groups["circle-"]), 60, "simulated robots",
             nodes["sim"])
    wait_for(lambda: all(dds.cmd[ns] for ns in ON), 60, "the team node's first commands",
             nodes["team"])
    wait_for(lambda: all(dds.cmd[ns] for ns in MIXED), 90, "the mixed team node's first "
             "commands", nodes["mixed_team"])
    stop = threading.Event()

    def drive():
        while not stop.is_set():
            for w in writers:
                w.write(msgs.twist(V, 0.0))
            time.sleep(STEP_S)

    driver = threading.Thread(target=drive, daemon=True)
    t0 = time.time()
    driver.start()
    time.sleep(TRIAL_S)
    t1 = time.time()
    result = {g: _closest(dds, ns, t0, t1) for g, ns in groups.items()}
    result["mixed"] = _closest(dds, MIXED, t0, t1)
    print(f"(closest approach, least distance travelled) [m]: {result}")
    yield result
    stop.set()
    driver.join(5)


def test_head_on_pair_collides_without_the_node_and_not_with_it(trials):
    assert trials["head-"][0] < D
    assert trials["head+"][0] >= D, trials
    assert trials["head+"][1] > 1.5  # it got somewhere: not safe by standing still


def test_a_burger_and_a_waffle_pi_head_on_keep_their_pairs_distance(trials):
    """A team node of mixed models (--profile burger,waffle_pi) keeps the pair's own d_ij,
    0.415 m, and both get somewhere."""
    assert trials["mixed"][0] >= D_MIXED, trials
    assert trials["mixed"][1] > 1.5


def test_four_crossing_a_circle_collide_without_the_node_and_not_with_it(trials):
    assert trials["circle-"][0] < D
    assert trials["circle+"][0] >= D, trials
    assert trials["circle+"][1] > 1.5


def test_recipe_turtlebots_reach_their_goals_without_colliding(trials, dds, nodes):
    """The docs' TurtleBot3 recipe, with ros2-sim standing in for the bring-ups: odometry in
    each robot's own frame, lrcam's policy, goals across the circle."""
    _, goals = params.resolve(params.GOALS, {}, ["--params-file", str(RECIPE)], "lrcam_goals")
    wait_for(lambda: dds.log("recipe_goals").count("reached goal 0") == 4, 40,
             "the recipe's robots at their goals", nodes["recipe_team"])
    with dds.lock:
        start = max(dds.odom[ns][0][0] for ns in RECIPE_ROBOTS)
        end = min(dds.odom[ns][-1][0] for ns in RECIPE_ROBOTS)
        last = {ns: dds.odom[ns][-1][1:] for ns in RECIPE_ROBOTS}
    for ns in RECIPE_ROBOTS:  # where the goal node says, seen through each robot's own frame
        assert math.dist(last[ns], goals["goals"][ns][0]) < SIM.goal_tolerance + 0.03
    gap, _ = _closest(dds, RECIPE_ROBOTS, start, end)
    assert gap >= D


def test_node_sends_zero_commands_on_shutdown(trials, nodes, dds):
    proc = nodes["team"]
    ns = _names("head+")
    assert all(dds.last_cmd(n)[0] > 0.05 for n in ns)  # still driving
    proc.send_signal(signal.SIGINT)
    assert proc.wait(15) == 130
    time.sleep(0.3)
    assert all(dds.last_cmd(n) == (0.0, 0.0) for n in ns)
    with dds.lock:
        before = [dds.odom[n][-1][1:] for n in ns]
    time.sleep(0.4)
    with dds.lock:
        after = [dds.odom[n][-1][1:] for n in ns]
    assert np.allclose(before, after, atol=1e-9)  # the simulated robots stopped
    assert "sent zero commands" in dds.log("team")


# Fault handling: this process plays robots f0, f1, f2. Their odometry is encoded by rosbags
# (raw bytes on the wire) and sent best-effort: the node's readers must connect to it.


def _raw(kind, data: bytes):
    """A sample whose bytes on the wire are ``data`` (the binding writes what serialize gives)."""
    sample = kind()
    sample.serialize = lambda use_version_2=None: data
    return sample


def _rosbags_odometry(x, y, q):
    return _raw(msgs.Odometry, bytes(TS.serialize_cdr(_rb_odometry(x, y, q),
                                                      "nav_msgs/msg/Odometry")))


class Rig(FaultRig):
    def __init__(self, dds: Dds) -> None:
        super().__init__(dds)
        self.odom_w = {ns: dds.writer(ns, "odom", msgs.Odometry, reliable=False)
                       for ns in ("f0", "f1", "f2")}
        self.default_w = {ns: dds.writer(ns, "cmd_vel_default", msgs.Twist) for ns in ("f0", "f1")}
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            self.send_all()
            time.sleep(STEP_S)

    def odometry_message(self, x, y, q):
        return _rosbags_odometry(x, y, q)

    def send_odometry(self, ns, msg) -> None:
        self.odom_w[ns].write(msg)

    def send_default(self, ns, cmd) -> None:
        self.default_w[ns].write(msgs.twist(*cmd))


@pytest.fixture(scope="module")
def rig(dds, nodes):
    wait_for(lambda: dds.value("f0", "status") is not None, 60, "the fault node",
             nodes["faults"])
    r = Rig(dds)
    yield r
    r.stop.set()
    r.thread.join(5)


def test_no_default_command_yet_gives_zero_and_best_effort_odometry_connects(rig, nodes):
    rig.normal(nodes["faults"])  # f0's odometry: best-effort, encoded by rosbags
    wait_for(lambda: rig.status("f2") == "no default command yet", 3, "f2's status")
    assert rig.bus.last_cmd("f2") == (0.0, 0.0)
    assert rig.bus.last_cmd("f1") == pytest.approx((0.1, 0.5))  # a TwistStamped, decoded


def _warnings(dds, text):
    return sum(text in line for line in dds.log("faults").splitlines())


def test_stale_odometry_stops_the_robot_and_keeps_it_as_an_obstacle(rig, nodes):
    proc, dds = nodes["faults"], rig.bus
    rig.normal(proc)
    rig.odom["f1"] = (0.6, 0.0, math.pi)  # f1 drives at f0 (where rosbags' bytes put it)
    wait_for(lambda: dds.value("f1", "overriding") is True, 3, "f1 avoiding f0")
    before = _warnings(dds, "f0: zero command: odometry is stale")
    rig.odom["f0"] = None  # f0 goes silent
    t0 = time.monotonic()
    wait_for(lambda: rig.status("f0").startswith("odometry is stale"), 2, "f0 stale", proc)
    assert time.monotonic() - t0 < 0.5 + 0.7  # the 0.5 s timeout, not some other
    wait_for(lambda: dds.last_cmd("f0") == (0.0, 0.0), 1, "f0's zero command")
    time.sleep(2.5)
    assert dds.last_cmd("f0") == (0.0, 0.0)
    assert dds.value("f1", "overriding") is True and dds.value("f1", "safety_value") < 0.2
    warned = _warnings(dds, "f0: zero command: odometry is stale") - before
    stale_s = time.monotonic() - t0 - 0.5
    assert 2 <= warned <= stale_s / 1.0 + 1.5, (warned, stale_s)  # throttled to 1 per second
    rig.odom["f0"] = (0.0, 0.0, 0.0)
    wait_for(lambda: rig.status("f0") == "ok", 2, "f0 ok again", proc)


def test_nan_odometry_stops_the_robot_and_keeps_its_last_pose(rig, nodes):
    proc, dds = nodes["faults"], rig.bus
    rig.normal(proc)
    rig.odom["f1"] = (0.6, 0.0, math.pi)
    wait_for(lambda: dds.value("f1", "overriding") is True, 3, "f1 avoiding f0")
    rig.odom["f0"] = lambda: _rosbags_odometry(math.nan, 0.0, (0, 0, 0, 1))
    wait_for(lambda: rig.status("f0").startswith("odometry unusable: position is not finite"),
             2, "f0 unusable", proc)
    wait_for(lambda: dds.last_cmd("f0") == (0.0, 0.0), 1, "f0's zero command")
    time.sleep(0.5)
    assert dds.value("f1", "overriding") is True
    rig.odom["f0"] = (0.0, 0.0, 0.0)
    wait_for(lambda: rig.status("f0") == "ok", 2, "f0 ok again", proc)


def test_malformed_messages_do_not_kill_the_node(rig, nodes):
    """Bytes that do not decode cannot be sent: the binding's writer refuses them (Cyclone
    DDS checks a sample against its type), so the cases are unusable values."""
    proc, dds = nodes["faults"], rig.bus
    rig.normal(proc)
    bad = {
        "zero quaternion": lambda: _rosbags_odometry(0.0, 0.0, (0, 0, 0, 0)),
        "infinite position": lambda: _rosbags_odometry(math.inf, 0.0, (0, 0, 0, 1)),
        "absurd position": lambda: _rosbags_odometry(1e300, 0.0, (0, 0, 0, 1)),
    }
    for what, make in bad.items():
        rig.odom["f0"] = make
        wait_for(lambda: rig.status("f0").startswith("odometry unusable"), 2, what, proc)
        wait_for(lambda: dds.last_cmd("f0") == (0.0, 0.0), 1, f"zero command after {what}")
        rig.odom["f0"] = (0.0, 0.0, 0.0)
        wait_for(lambda: rig.status("f0") == "ok", 2, f"f0 ok after {what}", proc)
    rig.default["f1"] = (math.nan, 0.0)
    wait_for(lambda: rig.status("f1").startswith("default command is not finite"), 2,
             "f1's NaN default", proc)
    rig.default["f1"] = (1e9, -1e9)  # clipped to the profile's limits
    wait_for(lambda: dds.last_cmd("f1") == pytest.approx((V, -SIM.profile.w_max)), 2,
             "f1's clipped command", proc)
    rig.normal(proc)
    assert proc.poll() is None


# A reliable reader of one robot's cmd_vel in a process of its own, killed before the team node
# shuts down: it vanishes without leaving, so the node's writer stays matched to it (until its
# lease runs out) and never gets its acknowledgement.
VANISHING_READER = """
import sys, time
from lrcam.ros2 import msgs
from lrcam.ros2.wire import Wire
wire = Wire(7)
wire.reader(sys.argv[1], "cmd_vel", msgs.Twist,
            lambda m, now: print("got", flush=True), reliable=True)
print("ready", flush=True)
time.sleep(120)
"""


def _line(proc, timeout):
    """The next line of ``proc``'s unbuffered stdout, or b"" after ``timeout`` s."""
    line = b""
    end = time.monotonic() + timeout
    while not line.endswith(b"\n"):
        ready, _, _ = select.select([proc.stdout], [], [], max(end - time.monotonic(), 0.0))
        if not ready:
            break
        byte = proc.stdout.read(1)
        if not byte:
            break
        line += byte
    return line


def test_shutdown_after_a_reader_vanished_warns_and_still_flushes_the_others(dds):
    """Issue 39, 9: cyclonedds 11.0.1's wait_for_acks raised AttributeError ('type object
    'Exception' has no attribute 'DDS_RETCODE_TIMEOUT'') for the vanished reader's writer; the
    node logged 'could not publish zero commands' and stopped waiting for the other writers.
    The vanished robot comes first, so its wait must not use up the other's."""
    gone, kept = "vanish_gone0", "vanish_kept1"
    dds.watch_outputs(kept)
    closed = dds.wire.reader(gone, "cmd_vel", msgs.Twist, lambda m, now: None, reliable=True)
    child = subprocess.Popen([sys.executable, "-c", VANISHING_READER, gone], env=dds.env,
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                             stdin=subprocess.DEVNULL, bufsize=0)
    proc = dds.lrcam("vanish_team", "ros2", "--robots", f"{gone},{kept}", "--policy", "hj-rule")
    odom = {ns: dds.writer(ns, "odom", msgs.Odometry, reliable=False) for ns in (gone, kept)}
    default = {ns: dds.writer(ns, "cmd_vel_default", msgs.Twist) for ns in (gone, kept)}
    stop = threading.Event()

    def robots():  # far apart, standing still, their controllers wanting to drive
        while not stop.is_set():
            for k, ns in enumerate((gone, kept)):
                odom[ns].write(_odometry(10.0 * k, 0.0, (0.0, 0.0, 0.0, 1.0)))
                default[ns].write(msgs.twist(V, 0.0))
            time.sleep(STEP_S)

    driver = threading.Thread(target=robots, daemon=True)
    driver.start()
    try:
        assert _line(child, 60) == b"ready\n"
        wait_for(lambda: (dds.last_cmd(kept) or (0.0,))[0] > 0.05, 60, f"{kept} driving", proc)
        assert _line(child, 30) == b"got\n"  # the node's writer matched the child's reader
        dds.wire.entities.remove(closed)  # one reader closed properly: it leaves
        closed.__del__()
        del closed
        child.kill()  # the other vanishes
        child.wait(5)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(15) == 130
        shutdown_s = time.monotonic() - t0
    finally:
        stop.set()
        driver.join(5)
        _stop([child, proc])
    wait_for(lambda: dds.last_cmd(kept) == (0.0, 0.0), 2, f"{kept}'s zero command")
    wait_for(lambda: dds.value(kept, "status") == "stopped: lrcam node shutting down", 2,
             f"{kept}'s shutdown status")
    log = dds.log("vanish_team")
    print(log[log.find("sent zero"):] if "sent zero" in log else log[-2000:])
    assert "could not publish" not in log and "Traceback" not in log, log
    warn = [line for line in log.splitlines() if line.startswith("[WARN]")
            and "not acknowledged" in line]
    assert len(warn) == 1 and f"zero commands to {gone} written" in warn[0], log
    assert f"acknowledged: {kept}" in warn[0] and f"/{gone}/cmd_vel" in warn[0], warn
    assert f"(acknowledged: {kept}; not acknowledged: {gone})" in log, log
    assert shutdown_s < 1.0 + 5.0, shutdown_s  # the 1 s bound, plus start-up of exiting
