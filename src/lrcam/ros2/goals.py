"""``lrcam ros2-goals``: the goal-reaching default controller on ROS 2
(:class:`lrcam.ros.robots.GoalFollower`): reads ``/<ns>/odom``, writes ``/<ns>/cmd_vel_default``
(Twist, or TwistStamped) every tick, and zeros on shutdown."""

from __future__ import annotations

import time
from functools import partial
from typing import Any

from lrcam.ros.robots import GoalFollower, team_limits
from lrcam.ros2 import msgs
from lrcam.ros2.wire import Wire, log, spin


def run(cfg: dict[str, Any], name: str) -> int:
    v_max, w_max, _ = team_limits(cfg, len(cfg["robots"]))
    follower = GoalFollower(cfg, v_max, w_max)
    robots = follower.robots
    wire = Wire(cfg["domain_id"])
    cmd_type = msgs.TwistStamped if cfg["cmd_stamped"] else msgs.Twist
    writers = [wire.writer(ns, cfg["cmd_topic"], cmd_type) for ns in robots]

    def on_odom(i: int, msg: Any, now: float) -> None:
        try:
            if isinstance(msg, Exception):
                raise msg
            p = msg.pose.pose
            q = p.orientation
            follower.set_pose(i, p.position.x, p.position.y, (q.x, q.y, q.z, q.w), now)
        except Exception as err:
            log("WARN", name, f"{robots[i]}: odometry ignored: {err}")

    for i, ns in enumerate(robots):
        wire.reader(ns, cfg["odom_topic"], msgs.Odometry, partial(on_odom, i))

    def send(commands: list[tuple[float, float]]) -> None:
        now = time.time()
        for w, ns, (v, om) in zip(writers, robots, commands, strict=True):
            w.write(msgs.command(cmd_type, v, om, now, f"{ns}/base_footprint"))

    def tick() -> None:
        commands, reached = follower.commands(time.time())
        send(commands)
        for text in reached:
            log("INFO", name, text)

    log("INFO", name, f"{', '.join(robots)} -> /<ns>/{cfg['cmd_topic']}, domain "
        f"{cfg['domain_id']}")
    try:
        return spin(cfg["rate"], tick)
    finally:
        send([(0.0, 0.0)] * len(robots))
        wire.flush(1.0)
