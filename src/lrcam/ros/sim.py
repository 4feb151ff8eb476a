"""``lrcam ros-sim``: simulated robots for tests and trying things out (ROS 1, no Gazebo).

Each robot is the unicycle of the simulator. A command on ``/<ns>/cmd_vel`` acts from the moment
it arrives (like a robot's motor controller; clipped to the profile's limits, and NaN/inf
commands are ignored); every 1/rate s (10 Hz) the node integrates every robot exactly along its
arc up to now and publishes ``/<ns>/odom`` (nav_msgs/Odometry, in the shared frame, stamped now).
No collisions: robots pass through each other, so a test can measure how close they came.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import rospy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry

from lrcam.ros import settings, topic
from lrcam.ros.kinematics import quaternion_from_yaw
from lrcam.ros.loop import exit_code_on_shutdown, spin_at
from lrcam.ros.robots import SimulatedRobots


class SimNode:
    def __init__(self, cfg: dict[str, Any], v_max: Sequence[float], w_max: Sequence[float]
                 ) -> None:
        self.robots: list[str] = list(cfg["robots"])
        self.cfg = cfg
        self.plant = SimulatedRobots(self.robots, cfg["poses"], v_max, w_max, rospy.get_time(),
                                     cfg["cmd_timeout"])
        self.pubs = [rospy.Publisher(topic(ns, cfg["odom_topic"]), Odometry, queue_size=10)
                     for ns in self.robots]
        self.subs = [rospy.Subscriber(topic(ns, cfg["cmd_topic"]), Twist, self._on_cmd,
                                      callback_args=i, queue_size=10)
                     for i, ns in enumerate(self.robots)]

    def _on_cmd(self, msg: Any, i: int) -> None:
        if not self.plant.command(i, msg.linear.x, msg.angular.z, rospy.get_time()):
            rospy.logwarn_throttle(2.0, f"{self.robots[i]}: ignoring non-finite command")

    def tick(self) -> None:
        now = rospy.get_time()
        poses, cmds = self.plant.step(now)
        stamp = rospy.Time.from_sec(now)
        for i, ns in enumerate(self.robots):
            msg = Odometry()
            msg.header.stamp = stamp
            msg.header.frame_id = f"{ns}/odom"
            msg.child_frame_id = f"{ns}/base_footprint"
            msg.pose.pose.position.x, msg.pose.pose.position.y = poses[i, 0], poses[i, 1]
            q = msg.pose.pose.orientation
            q.x, q.y, q.z, q.w = quaternion_from_yaw(poses[i, 2])
            msg.twist.twist.linear.x, msg.twist.twist.angular.z = cmds[i, 0], cmds[i, 1]
            self.pubs[i].publish(msg)


def run(flags: dict[str, Any], ros_args: list[str], name: str = "lrcam_sim") -> int:
    from lrcam.ros.robots import team_limits

    rospy.init_node(name, argv=[name, *ros_args])
    exit_code = exit_code_on_shutdown()
    cfg = settings.finish_sim(settings.resolve(
        settings.SIM, flags, lambda n: rospy.get_param("~" + n, settings.MISSING)))
    v_max, w_max, models = team_limits(cfg, len(cfg["robots"]))
    node = SimNode(cfg, v_max, w_max)
    rospy.loginfo(f"lrcam_sim: {len(node.robots)} robots ({models}) at {cfg['rate']:g} Hz")
    spin_at(cfg["rate"], node.tick)
    return exit_code()
