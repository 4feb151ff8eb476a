"""Angles, the one home of wrapping them. Plain arithmetic: it serves JAX and numpy arrays and
Python floats alike, and imports nothing (the ROS layer's geometry stays free of JAX)."""

from __future__ import annotations

import math
from typing import TypeVar

T = TypeVar("T")


def wrap_angle(angle: T) -> T:
    """Wrap angles to [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi  # type: ignore[operator, return-value]
