"""The robot's topics on raw Cyclone DDS: ROS 2 names, the rclpy QoS profiles, participants and the two ends.

A topic ``/a/b`` is the DDS topic ``rt/a/b`` (:func:`ros_topic`); :class:`DdsRolloutLink` is the rollout
side (an :class:`~cirl_rl_robot.rollout.Actuator` in wheel mode), :class:`DdsSimRobotLink` the simulated
Jetbot's. The types are ``dds_types.py``; the processes ``dds.py``. Needs the ``cyclonedds`` package.
"""

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from . import messages as m
from .dds_types import Motor_, Pose2D_, PoseStamped_, String_, from_dds, to_dds
from .topics import RobotTopics as _RobotTopics

__all__ = ["DdsRolloutLink", "DdsSimRobotLink", "MiddlewareUnavailable", "RobotTopics", "default_qos",
           "loopback_config", "open_participant", "ros_topic", "sensor_data_qos"]


# ============================================================================ names and QoS
def ros_topic(name: str) -> str:
    """ROS 2 topic name -> DDS topic name: ``/a/b`` -> ``rt/a/b``."""
    if not name.startswith("/"):
        raise ValueError(f"ros_topic: expected an absolute ROS 2 topic name like '/a/b', got {name!r}")
    return "rt" + name


class RobotTopics(_RobotTopics):
    """The ROS 2 names of robot ``W{robot_id}``'s topics (``topics.py``'s), with the raw-DDS links' own
    spellings ``visualisation`` and ``mpc_action``; ``.dds(...)`` gives the DDS names."""

    def __init__(self, robot_id: int = 1):
        super().__init__(robot_id)

    @property
    def visualisation(self) -> str:
        return self.reference

    @property
    def mpc_action(self) -> str:
        return self.action

    @staticmethod
    def dds(name: str) -> str:
        return ros_topic(name)


def sensor_data_qos() -> Qos:
    """``rclpy.qos.qos_profile_sensor_data``: best effort, keep last 5, volatile."""
    return Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5), Policy.Durability.Volatile)


def default_qos() -> Qos:
    """The rclpy default profile: reliable, keep last 10, volatile."""
    return Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.History.KeepLast(10),
               Policy.Durability.Volatile)


def loopback_config() -> str:
    """Cyclone DDS configuration that keeps all traffic on 127.0.0.1 (unicast discovery, no multicast)."""
    return ("<CycloneDDS><Domain><General><Interfaces><NetworkInterface address=\"127.0.0.1\"/></Interfaces>"
            "<AllowMulticast>false</AllowMulticast></General><Discovery><Peers><Peer address=\"127.0.0.1\"/>"
            "</Peers><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>30</MaxAutoParticipantIndex>"
            "</Discovery></Domain></CycloneDDS>")


class MiddlewareUnavailable(RuntimeError):
    """Cyclone DDS could not create a participant (no usable network interface, ports, ...)."""


_DOMAINS: dict = {}


def open_participant(domain_id: int, loopback: bool = False) -> DomainParticipant:
    """A participant on ``domain_id``; with ``loopback`` the domain is configured for 127.0.0.1 only."""
    try:
        if loopback and domain_id not in _DOMAINS:
            _DOMAINS[domain_id] = Domain(domain_id, loopback_config())
        return DomainParticipant(domain_id)
    except Exception as e:  # DDSException and friends
        raise MiddlewareUnavailable(f"cyclonedds cannot create a participant on domain {domain_id}"
                                    f"{' (loopback)' if loopback else ''}: {type(e).__name__}: {e}") from e


# ============================================================================ the two ends
class DdsRolloutLink:
    """Rollout side: reads poses and stop requests, writes wheel commands and the reference point.

    It is the rollout's :class:`~cirl_rl_robot.rollout.Actuator` in mode ``"wheels"``.
    """

    def __init__(self, participant: DomainParticipant, topics: RobotTopics):
        dp, T = participant, RobotTopics.dds
        self.participant = dp
        self.pose_reader = DataReader(dp, Topic(dp, T(topics.pose), PoseStamped_), qos=sensor_data_qos())
        self.stop_reader = DataReader(dp, Topic(dp, T(topics.stop_request), String_), qos=default_qos())
        self.motor_writer = DataWriter(dp, Topic(dp, T(topics.cmd_vel), Motor_), qos=default_qos())
        self.ref_writer = DataWriter(dp, Topic(dp, T(topics.visualisation), Pose2D_), qos=default_qos())
        self.sent_motor = self.sent_ref = self.received_pose = 0

    def take_poses(self) -> list[m.PoseStamped]:
        out = [from_dds(s) for s in self.pose_reader.take(N=64) if isinstance(s, PoseStamped_)]
        self.received_pose += len(out)
        return out

    def take_stop_requests(self) -> list[str]:
        return [s.data for s in self.stop_reader.take(N=16) if isinstance(s, String_)]

    def send_wheels(self, motor: m.Motor) -> None:
        self.motor_writer.write(to_dds(motor))
        self.sent_motor += 1

    def publish_reference(self, ref: m.Pose2D) -> None:
        self.ref_writer.write(to_dds(ref))
        self.sent_ref += 1

    def send_goal(self, goal) -> None:
        raise NotImplementedError("the Control action is not carried over raw DDS; use mode 'wheels' here or the "
                                  "rclpy node (node.py) for the MPC")

    def cancel_goal(self) -> None:
        raise NotImplementedError("the Control action is not carried over raw DDS")

    def matched(self) -> dict:
        return {"pose": len(self.pose_reader.get_matched_publications()),
                "cmd_vel": len(self.motor_writer.get_matched_subscriptions())}


class DdsSimRobotLink:
    """Robot side (the simulated Jetbot with its mocap): writes poses, reads wheel commands and references."""

    def __init__(self, participant: DomainParticipant, topics: RobotTopics):
        dp, T = participant, RobotTopics.dds
        self.participant = dp
        self.pose_writer = DataWriter(dp, Topic(dp, T(topics.pose), PoseStamped_), qos=sensor_data_qos())
        self.motor_reader = DataReader(dp, Topic(dp, T(topics.cmd_vel), Motor_), qos=default_qos())
        self.ref_reader = DataReader(dp, Topic(dp, T(topics.visualisation), Pose2D_), qos=default_qos())
        self.stop_writer = DataWriter(dp, Topic(dp, T(topics.stop_request), String_), qos=default_qos())
        self.received_motor = self.received_ref = self.sent_pose = 0
        self.last_ref: m.Pose2D | None = None

    def publish_pose(self, msg: m.PoseStamped) -> None:
        self.pose_writer.write(to_dds(msg))
        self.sent_pose += 1

    def take_motor(self) -> m.Motor | None:
        # InvalidSample entries (a writer went away) carry no data
        samples = [s for s in self.motor_reader.take(N=64) if isinstance(s, Motor_)]
        self.received_motor += len(samples)
        return from_dds(samples[-1]) if samples else None

    def take_references(self) -> int:
        samples = [s for s in self.ref_reader.take(N=64) if isinstance(s, Pose2D_)]
        self.received_ref += len(samples)
        if samples:
            self.last_ref = from_dds(samples[-1])
        return len(samples)
