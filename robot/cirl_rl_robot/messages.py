"""Plain dataclasses with the shapes of the ROS 2 messages the robot layer exchanges.

They mirror, field for field, the interfaces of ``robot/config/lab_interface.json`` (the project's copy of the lab's facts):

* ``geometry_msgs/msg/PoseStamped`` (the motion-capture pose): ``header`` (``stamp``
  ``{sec, nanosec}``, ``frame_id``) and ``pose`` (``position {x, y, z}``,
  ``orientation {x, y, z, w}``);
* ``sycabot_interfaces/msg/Pose2D`` / ``geometry_msgs/msg/Pose2D``: ``x, y, theta``;
* ``sycabot_interfaces/msg/Motor``: ``right, left``, normalised wheel inputs in ``[-1, 1]``;
* ``sycabot_interfaces/action/Control``: goal ``Pose2D[] path, float64[] timestamps`` (seconds
  from the goal's start), result ``bool success``, no feedback.

The core logic (geometry, safety, controller, rollout, simulator) speaks only these, so the same
code runs behind rclpy (``node.py``), behind raw DDS (``dds.py``) and in the simulator
(``sim.py``). Nothing here imports ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = [
    "ControlGoal",
    "ControlResult",
    "Header",
    "Motor",
    "Point",
    "Pose",
    "Pose2D",
    "PoseStamped",
    "Quaternion",
    "Time",
    "quaternion_from_yaw",
    "yaw_from_quaternion",
]


@dataclass(frozen=True)
class Time:
    """``builtin_interfaces/msg/Time``: ``int32 sec, uint32 nanosec``."""

    sec: int = 0
    nanosec: int = 0

    @classmethod
    def from_seconds(cls, t: float) -> Time:
        sec = math.floor(t)
        nanosec = int(round((t - sec) * 1e9))
        if nanosec >= 1_000_000_000:
            sec, nanosec = sec + 1, nanosec - 1_000_000_000
        return cls(int(sec), int(nanosec))

    def to_seconds(self) -> float:
        return self.sec + self.nanosec * 1e-9


@dataclass(frozen=True)
class Header:
    """``std_msgs/msg/Header``: ``stamp``, ``frame_id``."""

    stamp: Time = field(default_factory=Time)
    frame_id: str = "world"


@dataclass(frozen=True)
class Point:
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


@dataclass(frozen=True)
class Quaternion:
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    w: float = 1.0


@dataclass(frozen=True)
class Pose:
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass(frozen=True)
class PoseStamped:
    """``geometry_msgs/msg/PoseStamped``, as the motion-capture node publishes it."""

    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)

    @classmethod
    def from_xy_yaw(cls, x: float, y: float, yaw: float, t: float, frame_id: str = "world") -> PoseStamped:
        return cls(Header(Time.from_seconds(t), frame_id),
                   Pose(Point(float(x), float(y), 0.0), quaternion_from_yaw(yaw)))

    @property
    def stamp(self) -> float:
        """Header stamp in seconds."""
        return self.header.stamp.to_seconds()

    @property
    def x(self) -> float:
        return self.pose.position.x

    @property
    def y(self) -> float:
        return self.pose.position.y

    @property
    def yaw(self) -> float:
        """Heading about z, radians in ``(-pi, pi]``, from the orientation quaternion."""
        q = self.pose.orientation
        return yaw_from_quaternion(q.x, q.y, q.z, q.w)


@dataclass(frozen=True)
class Pose2D:
    """``sycabot_interfaces/msg/Pose2D`` (and ``geometry_msgs/msg/Pose2D``): ``x, y, theta``."""

    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0


@dataclass(frozen=True)
class Motor:
    """``sycabot_interfaces/msg/Motor``: normalised wheel inputs in ``[-1, 1]``."""

    right: float = 0.0
    left: float = 0.0

    @property
    def is_zero(self) -> bool:
        return self.right == 0.0 and self.left == 0.0


@dataclass(frozen=True)
class ControlGoal:
    """Goal of ``sycabot_interfaces/action/Control``: waypoints and their times (s from goal start)."""

    path: tuple[Pose2D, ...]
    timestamps: tuple[float, ...]

    def __post_init__(self):
        if len(self.path) != len(self.timestamps):
            raise ValueError(f"ControlGoal: {len(self.path)} waypoints but {len(self.timestamps)} timestamps; "
                             f"give one timestamp per waypoint")
        if any(b < a for a, b in zip(self.timestamps, self.timestamps[1:])):
            raise ValueError(f"ControlGoal: timestamps must not decrease, got {list(self.timestamps)}")

    @property
    def duration(self) -> float:
        return float(self.timestamps[-1]) if self.timestamps else 0.0


@dataclass(frozen=True)
class ControlResult:
    """Result of ``sycabot_interfaces/action/Control``: ``bool success``."""

    success: bool


def quaternion_from_yaw(yaw: float) -> Quaternion:
    """Rotation by ``yaw`` about z as a unit quaternion."""
    return Quaternion(0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Heading about z of a unit quaternion (the z-y-x Euler yaw), in ``(-pi, pi]``.

    Correct for any orientation (also a slightly tilted robot); a non-normalised quaternion is
    normalised first. A zero quaternion raises ``ValueError``.
    """
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 1e-12 or not math.isfinite(n):
        raise ValueError(f"orientation quaternion ({x}, {y}, {z}, {w}) has no direction; the pose message is invalid")
    x, y, z, w = x / n, y / n, z / n, w / n
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
