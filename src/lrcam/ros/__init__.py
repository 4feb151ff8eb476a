"""ROS 1 integration: the lrcam team node, a goal-reaching default controller and simulated robots.

Only the modules that talk to ROS (:mod:`lrcam.ros.node`, :mod:`lrcam.ros.goals`,
:mod:`lrcam.ros.sim`) import rospy; :mod:`lrcam.ros.team` (the fault rules and the control tick),
:mod:`lrcam.ros.kinematics`, :mod:`lrcam.ros.robots` and :mod:`lrcam.ros.settings` are plain
Python, shared with the ROS 2 nodes (:mod:`lrcam.ros2`). See docs/ros.md.
"""

from __future__ import annotations

import signal

INSTALL_HINT = ("run `make ros-deps` (installs Debian's python3-rospy and friends and makes them "
                "importable from the venv)")


class RosUnavailable(ValueError):
    """rospy or the message packages cannot be imported."""


def require_rospy() -> None:
    """Raise :class:`RosUnavailable` (one line, with the fix) unless rospy and the message
    packages the nodes use can be imported."""
    try:
        import geometry_msgs.msg  # noqa: F401
        import nav_msgs.msg  # noqa: F401
        import rospy  # noqa: F401
        import std_msgs.msg  # noqa: F401
    except ImportError as err:
        raise RosUnavailable(f"ROS 1 is not importable ({err}): {INSTALL_HINT}") from None


def topic(namespace: str, name: str) -> str:
    """The absolute topic ``/<namespace>/<name>``."""
    return "/" + namespace.strip("/") + "/" + name.strip("/")


def shutdown_exit_code(reason: str) -> int:
    """The exit code of a node that ROS shut down for ``reason`` (rospy's words, as its shutdown
    hooks receive them): 130 after SIGINT (Ctrl-C, and what roslaunch sends first), 143 after
    SIGTERM (128 + the signal, as a shell reports it), 0 for any other reason (``rosnode kill``,
    a new node of the same name)."""
    if reason in (f"signal-{int(signal.SIGINT)}", "keyboard interrupt"):
        return 128 + int(signal.SIGINT)
    if reason == f"signal-{int(signal.SIGTERM)}":
        return 128 + int(signal.SIGTERM)
    return 0
