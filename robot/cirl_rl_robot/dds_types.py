"""The robot's ROS 2 messages as Cyclone DDS ``IdlStruct`` types, named the way ROS 2 names them, and conversions.

A message ``pkg/msg/Name`` is the DDS type ``pkg::msg::dds_::Name_``, serialised as XCDR; :func:`to_dds` and
:func:`from_dds` convert between these samples and the ``messages`` dataclasses. The topics and the two
ends are ``dds_links.py``; the processes ``dds.py``. Needs the ``cyclonedds`` package.
"""

from dataclasses import dataclass

import numpy as np
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, int32, sequence, uint8, uint32

from . import messages as m

__all__ = ["Header_", "Image_", "Motor_", "Point_", "Pose2D_", "PoseStamped_", "Pose_", "Quaternion_", "String_",
           "SycabotPose2D_", "Time_", "from_dds", "image_sample", "to_dds"]


# ============================================================================ types
@dataclass
class Time_(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header_(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time_
    frame_id: str


@dataclass
class Point_(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Quaternion_(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Pose_(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point_
    orientation: Quaternion_


@dataclass
class PoseStamped_(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header_
    pose: Pose_


@dataclass
class Pose2D_(IdlStruct, typename="geometry_msgs::msg::dds_::Pose2D_"):
    x: float64
    y: float64
    theta: float64


@dataclass
class SycabotPose2D_(IdlStruct, typename="sycabot_interfaces::msg::dds_::Pose2D_"):
    x: float64
    y: float64
    theta: float64


@dataclass
class Motor_(IdlStruct, typename="sycabot_interfaces::msg::dds_::Motor_"):
    right: float64
    left: float64


@dataclass
class String_(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str


@dataclass
class Image_(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    header: Header_
    height: uint32
    width: uint32
    encoding: str
    is_bigendian: uint8
    step: uint32
    data: sequence[uint8]


# ============================================================================ conversions
def to_dds(msg):
    """A ``messages`` dataclass -> its DDS sample."""
    if isinstance(msg, m.PoseStamped):
        h, p = msg.header, msg.pose
        return PoseStamped_(Header_(Time_(h.stamp.sec, h.stamp.nanosec), h.frame_id),
                            Pose_(Point_(p.position.x, p.position.y, p.position.z),
                                  Quaternion_(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)))
    if isinstance(msg, m.Pose2D):
        return Pose2D_(msg.x, msg.y, msg.theta)
    if isinstance(msg, m.Motor):
        return Motor_(right=msg.right, left=msg.left)
    raise TypeError(f"to_dds: no DDS type for {type(msg).__name__}")


def from_dds(sample):
    """A DDS sample -> its ``messages`` dataclass."""
    if isinstance(sample, PoseStamped_):
        h, p = sample.header, sample.pose
        return m.PoseStamped(m.Header(m.Time(h.stamp.sec, h.stamp.nanosec), h.frame_id),
                             m.Pose(m.Point(p.position.x, p.position.y, p.position.z),
                                    m.Quaternion(p.orientation.x, p.orientation.y, p.orientation.z,
                                                 p.orientation.w)))
    if isinstance(sample, (Pose2D_, SycabotPose2D_)):
        return m.Pose2D(sample.x, sample.y, sample.theta)
    if isinstance(sample, Motor_):
        return m.Motor(right=sample.right, left=sample.left)
    raise TypeError(f"from_dds: no message for {type(sample).__name__}")


def image_sample(rgb: np.ndarray, stamp: float, frame_id: str = "projector") -> Image_:
    from .display import image_message_fields

    f = image_message_fields(rgb)
    t = m.Time.from_seconds(stamp)
    return Image_(Header_(Time_(t.sec, t.nanosec), frame_id), f["height"], f["width"], f["encoding"],
                  f["is_bigendian"], f["step"], list(f["data"]))
