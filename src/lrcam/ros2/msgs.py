"""The ROS 2 messages lrcam uses, as Cyclone DDS IDL types: ROS 2's DDS type names
(``pkg::msg::dds_::Type_``) and final extensibility, so the binding encodes them as plain XCDR1
(what ROS 2's middlewares send). The binding does all the encoding. See docs/ros.md."""

# No `from __future__ import annotations`: the binding resolves the field types at run time.

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cyclonedds.idl.annotations as annotate
import cyclonedds.idl.types as t
from cyclonedds.idl import IdlStruct

if TYPE_CHECKING:
    Covariance = list[float]
else:
    Covariance = t.array[t.float64, 36]  # row-major 6x6


def _zeros36() -> list[float]:
    return [0.0] * 36


@dataclass
@annotate.final
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: t.int32 = 0
    nanosec: t.uint32 = 0


@dataclass
@annotate.final
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
@annotate.final
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
@annotate.final
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
@annotate.final
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0
    w: t.float64 = 1.0


@dataclass
@annotate.final
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
@annotate.final
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose = field(default_factory=Pose)
    covariance: Covariance = field(default_factory=_zeros36)


@dataclass
@annotate.final
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
@annotate.final
class TwistStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    header: Header = field(default_factory=Header)
    twist: Twist = field(default_factory=Twist)


@dataclass
@annotate.final
class TwistWithCovariance(IdlStruct,
                          typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist = field(default_factory=Twist)
    covariance: Covariance = field(default_factory=_zeros36)


@dataclass
@annotate.final
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


@dataclass
@annotate.final
class Bool(IdlStruct, typename="std_msgs::msg::dds_::Bool_"):
    data: bool = False


@dataclass
@annotate.final
class Float32(IdlStruct, typename="std_msgs::msg::dds_::Float32_"):
    data: t.float32 = 0.0


@dataclass
@annotate.final
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str = ""


def stamp(seconds: float) -> Time:
    """builtin_interfaces/Time of a time in seconds since the epoch."""
    ns = int(round(seconds * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def seconds(time: Time) -> float:
    """A builtin_interfaces/Time in seconds; NaN when its nanoseconds are out of range."""
    if not 0 <= time.nanosec < 1_000_000_000:
        return math.nan
    return time.sec + 1e-9 * time.nanosec


def twist(v: float, w: float) -> Twist:
    """A Twist with ``linear.x = v`` and ``angular.z = w``."""
    return Twist(linear=Vector3(x=float(v)), angular=Vector3(z=float(w)))


def command(kind: type, v: float, w: float, now: float, frame_id: str = "") -> Twist | TwistStamped:
    """A velocity command as a Twist or a TwistStamped (stamped ``now``)."""
    if kind is TwistStamped:
        return TwistStamped(header=Header(stamp=stamp(now), frame_id=frame_id), twist=twist(v, w))
    return twist(v, w)


def velocity(msg: Twist | TwistStamped) -> tuple[float, float]:
    """(linear.x, angular.z) of a Twist or TwistStamped."""
    tw = msg.twist if isinstance(msg, TwistStamped) else msg
    return float(tw.linear.x), float(tw.angular.z)
