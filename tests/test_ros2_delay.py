"""The ROS 2 team node (Cyclone DDS backend) compensates late odometry (issue 36): odometry
published with stamps 0.3 s old (``stamp_source: header``, ``cmd_delay: 0.1``) is driven on along
the commands the node sent, so two robots heading for each other are overridden where their
stamped poses alone would not be; odometry older than ``odom_timeout`` stops its robot.

Inside a loopback-only network namespace (tests/helpers.py: loopback_netns), as root; without
root it skips, except when CI is set: then it fails.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
from collections import defaultdict

import numpy as np
import pytest

from lrcam.config import SimConfig
from lrcam.ros import kinematics

if not os.environ.get("CI"):
    pytest.importorskip("cyclonedds")
from helpers import loopback_netns, wait_for  # noqa: E402
from lrcam.ros2 import LOOPBACK_CONFIG, msgs  # noqa: E402

SIM = SimConfig()
V = SIM.profile.v_max
DOMAIN = 11
AGE_S, CMD_DELAY_S = 0.3, 0.1
# Head-on, 0.72 m apart: safe for hj-pairwise as stamped (no override), not 2 V (age + delay)
# = 0.18 m closer, where the node predicts them.
POSES = {"d0": (-0.36, 0.0, 0.0), "d1": (0.36, 0.02, math.pi)}


@pytest.fixture()
def netns():
    problem = None if os.geteuid() == 0 else "not root"
    ns = None
    if problem is None:
        try:
            ns = loopback_netns(120)
            ns.__enter__()
        except OSError as err:
            problem = str(err)
    if problem is not None:
        msg = f"needs a loopback-only network namespace (unshare -n, as root): {problem}"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    os.environ["CYCLONEDDS_URI"] = LOOPBACK_CONFIG.as_uri()
    try:
        yield
    finally:
        assert ns is not None
        ns.__exit__(None, None, None)


def _odometry(pose, stamp):
    x, y, th = pose
    m = msgs.Odometry(header=msgs.Header(stamp=msgs.stamp(stamp), frame_id="odom"),
                      child_frame_id="base_footprint")
    m.pose.pose = msgs.Pose(position=msgs.Point(x=x, y=y, z=0.0),
                            orientation=msgs.Quaternion(*kinematics.quaternion_from_yaw(th)))
    return m


def _on_delayed_poses_alone():
    """What the layer says on the stamped poses as they are: (overridden, safety)."""
    from lrcam.control import ControlStep

    step = ControlStep(SIM, policy="hj-pairwise", num_robots=2)
    _, over, safety = step(list(POSES.values()), [[V, 0.0], [V, 0.0]])
    return bool(over.any()), float(safety.min())


def test_node_drives_old_odometry_on_and_stops_stale_odometry(netns, tmp_path):
    from lrcam.ros2.wire import Wire

    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), PYTHONUNBUFFERED="1",
               JAX_PLATFORMS="cpu")
    log = tmp_path / "team.log"
    with open(log, "wb") as f:
        proc = subprocess.Popen(
            [sys.executable, "-m", "lrcam", "ros2", "--backend", "cyclone", "--robots", "d0,d1",
             "--policy", "hj-pairwise", "--ros-args", "-p", "stamp_source:=header",
             "-p", f"cmd_delay:={CMD_DELAY_S}", "-p", "warn_period:=10.0"],
            stdout=f, stderr=subprocess.STDOUT, env=env, stdin=subprocess.DEVNULL)
    wire = Wire(DOMAIN)
    lock = threading.Lock()
    seen: dict[tuple[str, str], list] = defaultdict(list)

    def keep(key):
        def on(m, now):
            if not isinstance(m, Exception):
                with lock:
                    seen[key].append(m.data)
        return on

    for ns in POSES:
        for what, cls in (("overriding", msgs.Bool), ("safety_value", msgs.Float32),
                          ("status", msgs.String)):
            wire.reader(ns, f"lrcam/{what}", cls, keep((ns, what)), reliable=True)
    odom = {ns: wire.writer(ns, "odom", msgs.Odometry) for ns in POSES}
    default = {ns: wire.writer(ns, "cmd_vel_default", msgs.Twist) for ns in POSES}
    ages = {"d0": AGE_S, "d1": AGE_S}
    stop = threading.Event()

    def robots():  # standing, their odometry stamped AGE_S ago, their controllers at V
        while not stop.is_set():
            now = time.time()
            for ns, pose in POSES.items():
                odom[ns].write(_odometry(pose, now - ages[ns]))
                default[ns].write(msgs.twist(V, 0.0))
            time.sleep(0.05)

    def values(ns, what):
        with lock:
            return list(seen[(ns, what)])

    driver = threading.Thread(target=robots, daemon=True)
    driver.start()
    try:
        over_alone, safety_alone = _on_delayed_poses_alone()
        wait_for(lambda: "ok" in values("d0", "status") and "ok" in values("d1", "status"),
                 30, "both robots filtered", proc)
        wait_for(lambda: any(values("d0", "overriding")) and any(values("d1", "overriding")),
                 5, "the node overriding the pair", proc)
        ok = [s for s in values("d0", "safety_value") if math.isfinite(s)]
        # On the stamped poses alone: no override, V 0.198; predicted: close to the danger.
        assert not over_alone and safety_alone > 0.15
        assert min(ok) < 0.1, ok
        ages["d1"] = 0.8  # older than odom_timeout (0.5 s): stopped, said in the log
        wait_for(lambda: any("odometry is stale" in s for s in values("d1", "status")), 5,
                 "d1 stopped for stale odometry", proc)
    finally:
        stop.set()
        driver.join(2)
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        del wire
    text = log.read_text(errors="replace")
    assert text.count("d1: zero command: odometry is stale") == 1, text[-2000:]
    assert np.isfinite(ok).all()
