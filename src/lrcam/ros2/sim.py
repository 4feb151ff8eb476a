"""``lrcam ros2-sim``: simulated robots on ROS 2 (the unicycles of :class:`lrcam.ros.robots.
SimulatedRobots`): reads ``/<ns>/cmd_vel`` (reliable, like a TurtleBot3), writes ``/<ns>/odom``
every 1/rate s, in the shared frame or each robot's own odometry frame (``origins``)."""

from __future__ import annotations

import time
from functools import partial
from typing import Any

from lrcam.ros.kinematics import quaternion_from_yaw
from lrcam.ros.robots import SimulatedRobots, team_limits
from lrcam.ros2 import msgs
from lrcam.ros2.wire import Wire, log, spin


def _odometry(ns: str, pose: Any, cmd: Any, now: float) -> msgs.Odometry:
    x, y, z, w = quaternion_from_yaw(pose[2])
    odom = msgs.Odometry(header=msgs.Header(stamp=msgs.stamp(now), frame_id=f"{ns}/odom"),
                         child_frame_id=f"{ns}/base_footprint")
    odom.pose.pose = msgs.Pose(position=msgs.Point(x=float(pose[0]), y=float(pose[1])),
                               orientation=msgs.Quaternion(x=x, y=y, z=z, w=w))
    odom.twist.twist = msgs.twist(cmd[0], cmd[1])
    return odom


def run(cfg: dict[str, Any], name: str) -> int:
    robots = list(cfg["robots"])
    v_max, w_max, models = team_limits(cfg, len(robots))
    plant = SimulatedRobots(robots, cfg["poses"], v_max, w_max, time.time(),
                            cfg["cmd_timeout"], cfg["origins"])
    wire = Wire(cfg["domain_id"])
    cmd_type = msgs.TwistStamped if cfg["cmd_stamped"] else msgs.Twist
    writers = [wire.writer(ns, cfg["odom_topic"], msgs.Odometry) for ns in robots]

    def on_cmd(i: int, msg: Any, now: float) -> None:
        if isinstance(msg, Exception) or not plant.command(i, *msgs.velocity(msg), now):
            log("WARN", name, f"{robots[i]}: ignoring an unusable command")

    for i, ns in enumerate(robots):
        wire.reader(ns, cfg["cmd_topic"], cmd_type, partial(on_cmd, i),
                    reliable=True)

    def tick() -> None:
        now = time.time()
        poses, cmds = plant.step(now)
        for i, ns in enumerate(robots):
            writers[i].write(_odometry(ns, poses[i], cmds[i], now))

    log("INFO", name, f"{len(robots)} robots ({models}) at {cfg['rate']:g} Hz, domain "
        f"{cfg['domain_id']}")
    return spin(cfg["rate"], tick)
