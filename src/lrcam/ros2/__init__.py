"""ROS 2 integration over DDS (Cyclone DDS's Python binding, no rclpy): the lrcam team node, a
goal-reaching default controller and simulated robots, on ROS 2's wire.

Only :mod:`lrcam.ros2.msgs`, :mod:`lrcam.ros2.wire` and the nodes import cyclonedds; the fault
rules, kinematics and settings are those of :mod:`lrcam.ros`. See docs/ros.md.
"""

from __future__ import annotations

from lrcam.io import package_path

INSTALL_HINT = "pip install 'lrcam[ros2]' (the cyclonedds wheel, Cyclone DDS inside)"
# ROS 2's topic names on DDS: "rt/" + the fully qualified name without its leading '/'.
TOPIC_PREFIX = "rt/"
# A Cyclone DDS configuration that keeps discovery on this machine (loopback, no multicast).
LOOPBACK_CONFIG = package_path("ros2", "cyclonedds-loopback.xml")


class Ros2Unavailable(ValueError):
    """The cyclonedds binding cannot be imported."""


def require_cyclonedds() -> None:
    """Raise :class:`Ros2Unavailable` (one line, with the fix) unless cyclonedds imports."""
    try:
        import cyclonedds.domain  # noqa: F401
        import cyclonedds.idl  # noqa: F401
    except ImportError as err:
        raise Ros2Unavailable(f"ROS 2 needs Cyclone DDS ({err}): {INSTALL_HINT}") from None


def dds_topic(namespace: str, name: str) -> str:
    """The DDS topic of the ROS 2 topic ``/<namespace>/<name>``: ``rt/<namespace>/<name>``."""
    return TOPIC_PREFIX + namespace.strip("/") + "/" + name.strip("/")
