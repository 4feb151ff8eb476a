"""The team node's static obstacles: a scene-style file (``obstacles``) and the map on
``map_topic`` (a ``nav_msgs/OccupancyGrid``, latched in ROS 1, transient-local in ROS 2), for
both nodes. No ROS import: messages are read by their fields, which rospy and rclpy share.

The map's occupied cells become wall segments (:func:`lrcam.occupancy.occupancy_segments`) in
the map's frame, which must be the team's shared frame (Nav2's ``map`` frame, with each robot's
odometry placed in it by ``origins``). A new map replaces the last one. A map that has not come
``MAP_WAIT_S`` after start is said once in the log; a malformed one is said and ignored. Either
way the node keeps filtering the robots against each other (and the file's obstacles).
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from lrcam.occupancy import occupancy_segments
from lrcam.ros.kinematics import yaw_from_quaternion

# How long after start a missing map is said in the log [s].
MAP_WAIT_S = 5.0


class MapInput:
    """The map of one team node (``team``: a :class:`lrcam.ros.team.TeamFilter`)."""

    def __init__(self, team: Any, topic: str, threshold: int, start: float) -> None:
        self.team, self.topic, self.threshold = team, topic, threshold
        self.start, self.received, self.said_missing = start, False, False
        self.worker: threading.Thread | None = None

    def take(self, msg: Any) -> tuple[bool, str]:
        """A map message in: (ok, the log line)."""
        info = msg.info
        o = info.origin
        try:
            yaw = yaw_from_quaternion(o.orientation.x, o.orientation.y, o.orientation.z,
                                      o.orientation.w)
            seg = occupancy_segments(np.asarray(msg.data), int(info.width), int(info.height),
                                     float(info.resolution),
                                     (float(o.position.x), float(o.position.y), yaw),
                                     self.threshold)
        except ValueError as err:
            return False, f"map on {self.topic} ignored: {err}"
        # Off the caller's thread: a map of a new size compiles the layer anew (seconds), and
        # the control ticks go on with the last obstacles meanwhile.
        self.worker = threading.Thread(target=self.team.set_obstacles, args=("map", seg),
                                       name="lrcam-map", daemon=True)
        self.worker.start()
        self.received = True
        return True, (f"map on {self.topic}: {info.width} x {info.height} cells of "
                      f"{info.resolution:g} m, {len(seg)} wall segments")

    def join(self, timeout: float | None = None) -> None:
        """Wait until the last map is in use."""
        if self.worker is not None:
            self.worker.join(timeout)

    def missing(self, now: float) -> str | None:
        """The warning, once, when no map has come ``MAP_WAIT_S`` after start."""
        if self.received or self.said_missing or now - self.start < MAP_WAIT_S:
            return None
        self.said_missing = True
        return (f"no map on {self.topic} after {MAP_WAIT_S:g} s: the robots are kept apart, "
                "not off the walls, until one comes")
