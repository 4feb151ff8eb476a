"""The fixed-rate loop every lrcam ROS node runs, and the exit code it ends with."""

from __future__ import annotations

from collections.abc import Callable

import rospy

from lrcam.ros import shutdown_exit_code


def exit_code_on_shutdown() -> Callable[[], int]:
    """Start noting why ROS shuts down (call right after ``rospy.init_node``); the function
    returned gives the node's exit code for it (:func:`lrcam.ros.shutdown_exit_code`: 130 after
    Ctrl-C). rospy's own SIGINT handler shuts the node down and swallows the interrupt, so
    without this a node stopped by Ctrl-C would exit 0."""
    reasons: list[str] = []

    def note(reason: str) -> None:
        reasons.append(reason)

    rospy.core.add_preshutdown_hook(note)
    return lambda: shutdown_exit_code(reasons[0] if reasons else "")


def spin_at(rate_hz: float, tick: Callable[[], None]) -> None:
    """Call ``tick`` at ``rate_hz`` until ROS shuts down."""
    rate = rospy.Rate(rate_hz)
    while not rospy.is_shutdown():
        tick()
        try:
            rate.sleep()
        except rospy.ROSTimeMovedBackwardsException:
            continue  # simulated time was reset
        except rospy.ROSInterruptException:
            break
