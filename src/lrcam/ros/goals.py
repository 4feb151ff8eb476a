"""``lrcam ros-goals``: a goal-reaching default controller for trying lrcam out (ROS 1).

For each robot it reads ``/<ns>/odom`` and publishes ``/<ns>/cmd_vel_default``: drive at v_max
and steer towards the current goal with the simulator's goal-reaching law
(:func:`lrcam.ros.kinematics.goal_command`); at a goal it moves on to the next one (or, after the
last, stops; with ``cycle`` it starts again). Goals are in the shared frame, so give the same
``origins`` as to the team node. Stale odometry (or none yet): a zero command.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from typing import Any

import rospy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry

from lrcam.ros import settings, topic
from lrcam.ros.loop import exit_code_on_shutdown, spin_at
from lrcam.ros.robots import GoalFollower


class GoalNode:
    def __init__(self, cfg: dict[str, Any], v_max: Sequence[float], w_max: Sequence[float]
                 ) -> None:
        self.follower = GoalFollower(cfg, v_max, w_max)
        self.robots = self.follower.robots
        self.lock = threading.Lock()  # orders the ticks' publishing before the shutdown's zeros
        self.stopping = False
        self.pubs = [rospy.Publisher(topic(ns, cfg["cmd_topic"]), Twist, queue_size=1)
                     for ns in self.robots]
        self.subs = [rospy.Subscriber(topic(ns, cfg["odom_topic"]), Odometry, self._on_odom,
                                      callback_args=i, queue_size=1)
                     for i, ns in enumerate(self.robots)]

    def _on_odom(self, msg: Any, i: int) -> None:
        try:
            p = msg.pose.pose
            q = p.orientation
            self.follower.set_pose(i, p.position.x, p.position.y, (q.x, q.y, q.z, q.w),
                                   rospy.get_time())
        except Exception as err:
            rospy.logwarn_throttle(5.0, f"{self.robots[i]}: odometry ignored: {err}")

    def tick(self) -> None:
        with self.lock:
            if self.stopping:
                return
            commands, reached = self.follower.commands(rospy.get_time())
            for pub, (v, w) in zip(self.pubs, commands, strict=True):
                twist = Twist()
                twist.linear.x, twist.angular.z = v, w
                pub.publish(twist)
        for text in reached:
            rospy.loginfo(text)

    def shutdown(self) -> None:
        with self.lock:
            self.stopping = True
            for pub in self.pubs:
                pub.publish(Twist())
        time.sleep(0.2)


def run(flags: dict[str, Any], ros_args: list[str], name: str = "lrcam_goals") -> int:
    from lrcam.ros.robots import team_limits

    rospy.init_node(name, argv=[name, *ros_args])
    exit_code = exit_code_on_shutdown()
    cfg = settings.finish_goals(settings.resolve(
        settings.GOALS, flags, lambda n: rospy.get_param("~" + n, settings.MISSING)))
    v_max, w_max, _ = team_limits(cfg, len(cfg["robots"]))
    node = GoalNode(cfg, v_max, w_max)
    rospy.on_shutdown(node.shutdown)
    rospy.loginfo(f"lrcam_goals: {', '.join(node.robots)} -> /<ns>/{cfg['cmd_topic']}")
    spin_at(cfg["rate"], node.tick)
    return exit_code()
