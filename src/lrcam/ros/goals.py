"""``lrcam ros-goals``: a goal-reaching default controller for trying lrcam out (ROS 1).

For each robot it reads ``/<ns>/odom`` and publishes ``/<ns>/cmd_vel_default``: drive at v_max
and steer towards the current goal with the simulator's goal-reaching law
(:func:`lrcam.ros.kinematics.goal_command`); at a goal it moves on to the next one (or, after the
last, stops; with ``cycle`` it starts again). Goals are in the shared frame, so give the same
``origins`` as to the team node. Stale odometry (or none yet): a zero command.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import rospy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry

from lrcam.ros import settings, topic
from lrcam.ros.kinematics import compose, goal_command, yaw_from_quaternion
from lrcam.ros.loop import exit_code_on_shutdown, spin_at


class GoalNode:
    def __init__(self, cfg: dict[str, Any], v_max: float, w_max: float) -> None:
        self.cfg = cfg
        self.robots: list[str] = list(cfg["robots"])
        self.goals = [cfg["goals"][ns] for ns in self.robots]
        self.next = [0] * len(self.robots)
        self.done = [False] * len(self.robots)
        self.v_max, self.w_max = v_max, w_max
        self.origins = [cfg["origins"].get(ns, (0.0, 0.0, 0.0)) for ns in self.robots]
        self.poses: list[tuple[float, float, float] | None] = [None] * len(self.robots)
        self.times = [0.0] * len(self.robots)
        self.lock = threading.Lock()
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
            pose = compose(self.origins[i], (float(p.position.x), float(p.position.y),
                                             yaw_from_quaternion(q.x, q.y, q.z, q.w)))
            if not all(math.isfinite(c) for c in pose):
                raise ValueError(f"pose is not finite: {pose}")
        except Exception as err:
            rospy.logwarn_throttle(5.0, f"{self.robots[i]}: odometry ignored: {err}")
            return
        with self.lock:
            self.poses[i], self.times[i] = pose, rospy.get_time()

    def tick(self) -> None:
        now = rospy.get_time()
        cfg = self.cfg
        with self.lock:
            if self.stopping:
                return
            for i, ns in enumerate(self.robots):
                v = w = 0.0
                pose = self.poses[i]
                if pose is not None and now - self.times[i] <= cfg["odom_timeout"]:
                    while not self.done[i]:
                        goal = self.goals[i][self.next[i]]
                        v, w, reached = goal_command(pose, goal, self.v_max, self.w_max,
                                                     cfg["gain"], cfg["tolerance"])
                        if not reached:
                            break
                        rospy.loginfo(f"{ns}: reached goal {self.next[i]} at "
                                      f"({goal[0]:g}, {goal[1]:g})")
                        self.next[i] += 1
                        if self.next[i] == len(self.goals[i]):
                            self.next[i] = 0
                            self.done[i] = not cfg["cycle"]
                        if len(self.goals[i]) == 1 and cfg["cycle"]:
                            break  # a single goal, cycled: hold there
                twist = Twist()
                twist.linear.x, twist.angular.z = v, w
                self.pubs[i].publish(twist)

    def shutdown(self) -> None:
        with self.lock:
            self.stopping = True
            for pub in self.pubs:
                pub.publish(Twist())
        time.sleep(0.2)


def run(flags: dict[str, Any], ros_args: list[str], name: str = "lrcam_goals") -> int:
    from lrcam.config import load_profile

    rospy.init_node(name, argv=[name, *ros_args])
    exit_code = exit_code_on_shutdown()
    cfg = settings.resolve(settings.GOALS, flags,
                           lambda n: rospy.get_param("~" + n, settings.MISSING))
    if not cfg["goals"]:
        raise ValueError("no goals: give --goals tb3_0=X,Y;tb3_1=X,Y (or the ~goals parameter)")
    if cfg["robots"] is None:
        cfg["robots"] = tuple(cfg["goals"])
    missing = [ns for ns in cfg["robots"] if ns not in cfg["goals"]]
    if missing:
        raise ValueError(f"robot {missing[0]!r} has no goal")
    settings.check_per_robot(cfg["goals"], cfg["robots"], "goals")
    settings.check_per_robot(cfg["origins"], cfg["robots"], "origins")
    profile = load_profile(cfg["profile"], cfg["v_max"], cfg["w_max"])
    node = GoalNode(cfg, profile.v_max, profile.w_max)
    rospy.on_shutdown(node.shutdown)
    rospy.loginfo(f"lrcam_goals: {', '.join(node.robots)} -> /<ns>/{cfg['cmd_topic']}")
    spin_at(cfg["rate"], node.tick)
    return exit_code()
