"""The robot's messages on a real DDS middleware, named and typed the way ROS 2 names them.

ROS 2 (``rmw_cyclonedds_cpp`` and the other DDS RMWs) maps a topic ``/a/b`` to the DDS topic
``rt/a/b`` and a message ``pkg/msg/Name`` to the DDS type ``pkg::msg::dds_::Name_``, serialised
as XCDR. The ``cyclonedds`` Python package speaks that wire protocol, so the types below talk to
ROS 2 nodes (same domain id, compatible QoS) without rclpy, and the tests use them to carry the
robot-side messages between two processes over real DDS:

=====================================  ==============================================  =============
topic (ROS name)                       type                                             QoS
=====================================  ==============================================  =============
``/mocap_node/SycaBot_W{id}/pose``     ``geometry_msgs::msg::dds_::PoseStamped_``       sensor data
``/SycaBot_W{id}/cmd_vel``             ``sycabot_interfaces::msg::dds_::Motor_``        default
``/SycaBot_W{id}/visualisation``       ``geometry_msgs::msg::dds_::Pose2D_``            default
``/SycaBot_W{id}/cirl_stop_request``   ``std_msgs::msg::dds_::String_``                 default
``/SycaBot_W{id}/cirl_display``        ``sensor_msgs::msg::dds_::Image_``               default
=====================================  ==============================================  =============

(sensor data: best effort, keep last 5, volatile; default: reliable, keep last 10, volatile --
``rclpy.qos.qos_profile_sensor_data`` and the rclpy default.) The ``Control`` action is not
carried here: ROS 2 actions are services with an RMW-specific request header, so the MPC mode
needs rclpy (``node.py``); over raw DDS the rollout runs in wheel mode.

Command line (two processes; ``--loopback`` keeps all traffic on 127.0.0.1)::

    python -m cirl_rl_robot.dds robot   --world envs/lab_maze.json --start 13 15 --domain 42 --loopback
    python -m cirl_rl_robot.dds rollout --world envs/lab_maze.json --checkpoint ckpt.pt --domain 42 \\
        --loopback --out traj.pt
"""

import argparse
import json
import os
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, int32, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from . import messages as m

__all__ = [
    "DdsRolloutLink",
    "DdsSimRobotLink",
    "Header_",
    "Image_",
    "MiddlewareUnavailable",
    "Motor_",
    "Point_",
    "Pose2D_",
    "PoseStamped_",
    "Pose_",
    "Quaternion_",
    "RobotTopics",
    "String_",
    "SycabotPose2D_",
    "Time_",
    "default_qos",
    "from_dds",
    "loopback_config",
    "main",
    "open_participant",
    "ros_topic",
    "sensor_data_qos",
    "to_dds",
]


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


# ============================================================================ names and QoS
def ros_topic(name: str) -> str:
    """ROS 2 topic name -> DDS topic name: ``/a/b`` -> ``rt/a/b``."""
    if not name.startswith("/"):
        raise ValueError(f"ros_topic: expected an absolute ROS 2 topic name like '/a/b', got {name!r}")
    return "rt" + name


@dataclass(frozen=True)
class RobotTopics:
    """The ROS 2 names of robot ``W{robot_id}``'s topics (``.dds(...)`` gives the DDS names)."""

    robot_id: int = 1

    @property
    def pose(self) -> str:
        return f"/mocap_node/SycaBot_W{self.robot_id}/pose"

    @property
    def cmd_vel(self) -> str:
        return f"/SycaBot_W{self.robot_id}/cmd_vel"

    @property
    def visualisation(self) -> str:
        return f"/SycaBot_W{self.robot_id}/visualisation"

    @property
    def mpc_action(self) -> str:
        return f"/SycaBot_W{self.robot_id}/MPC_start_control"

    @property
    def stop_request(self) -> str:
        return f"/SycaBot_W{self.robot_id}/cirl_stop_request"

    @property
    def display(self) -> str:
        return f"/SycaBot_W{self.robot_id}/cirl_display"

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


# ============================================================================ processes
def _write_json(path: Path | None, obj: dict) -> None:
    if path is None:
        print(json.dumps(obj))
        return
    from cirl_rl.io import atomic_write_json

    atomic_write_json(path, obj)


def run_sim_robot(a) -> int:
    """The simulated Jetbot with its motion capture, in real time, until SIGTERM/SIGINT or ``--duration``."""
    from cirl_rl.world import load_world

    from .controller import RobotParams
    from .sim import SimJetbot, WheelNoise

    world = load_world(a.world)
    try:
        dp = open_participant(a.domain, a.loopback)
    except MiddlewareUnavailable as e:
        print(f"middleware unavailable: {e}", file=sys.stderr)
        return 3
    link = DdsSimRobotLink(dp, RobotTopics(a.robot_id))
    params = RobotParams()
    x, y = world.cell_to_metres(*a.start)
    rng = np.random.default_rng(a.seed)
    robot = SimJetbot(x, y, a.yaw, params=params, noise=WheelNoise(), rng=rng)
    running = [True]

    def _stop(*_):
        running[0] = False

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    period = 1.0 / params.rate_hz
    t_end = time.time() + a.duration
    t_next = time.time()
    dropped = 0
    while running[0] and time.time() < t_end:
        now = time.time()
        motor = link.take_motor()
        if motor is not None:
            robot.command(motor, now)
        link.take_references()
        for k in range(10):
            robot.step(period / 10, now + k * period / 10)
        now = time.time()
        if a.drop and rng.random() < a.drop:
            dropped += 1
        else:
            link.publish_pose(robot.pose_message(now))
        t_next += period
        time.sleep(max(0.0, t_next - time.time()))
    cell = world.metres_to_cell(robot.x, robot.y)
    _write_json(a.summary, {"role": "robot", "pose": [robot.x, robot.y, robot.yaw],
                            "cell": None if cell is None else list(cell), "sent_pose": link.sent_pose,
                            "dropped_pose": dropped, "received_motor": link.received_motor,
                            "received_reference": link.received_ref,
                            "last_reference": None if link.last_ref is None else list(link.last_ref.__dict__.values()),
                            "motor_commands_applied": robot.n_commands})
    return 0


def run_rollout(a) -> int:
    """The rollout process: policy, safety and recording over DDS, in wheel mode, in real time."""
    from cirl_rl.world import load_world

    from .policy import load_robot_policy
    from .rollout import RolloutAgent, RolloutConfig
    from .safety import SafetyConfig

    world = load_world(a.world) if a.world else None
    lp = load_robot_policy(a.checkpoint, world, run=a.run)
    world = world or lp.world
    try:
        dp = open_participant(a.domain, a.loopback)
    except MiddlewareUnavailable as e:
        print(f"middleware unavailable: {e}", file=sys.stderr)
        return 3
    link = DdsRolloutLink(dp, RobotTopics(a.robot_id))
    cfg = RolloutConfig(mode="wheels", greedy=not a.sample, max_steps=a.max_steps,
                        safety=SafetyConfig(max_pose_age=a.max_pose_age, startup_timeout=a.startup_timeout))
    t0 = time.time()
    agent = RolloutAgent(world, lp.probs, link, cfg, t_start=t0, rng=np.random.default_rng(a.seed),
                         out_path=a.out, meta={"robot_id": a.robot_id, "transport": "dds",
                                               "policy_source": lp.source, "world_source": world.source})
    stop = [None]

    def _sig(signum, _frame):
        stop[0] = f"signal {signum}"

    signal.signal(signal.SIGTERM, _sig)
    signal.signal(signal.SIGINT, _sig)
    period = 1.0 / cfg.params.rate_hz
    t_next = time.time()
    deadline = t0 + a.timeout
    try:
        while not agent.done:
            now = time.time()
            for msg in link.take_poses():
                agent.on_pose(msg, now)
            for why in link.take_stop_requests():
                agent.request_stop(f"stop request on {RobotTopics(a.robot_id).stop_request}: {why}", now)
            if stop[0]:
                agent.interrupt(stop[0], now)
            elif now > deadline:
                agent.interrupt(f"rollout time limit {a.timeout:g} s", now)
            agent.tick(now)
            t_next += period
            time.sleep(max(0.0, t_next - time.time()))
    finally:
        if not agent.done:
            agent.interrupt("exception", time.time())
        link.send_wheels(m.Motor())  # leave the wheels at zero whatever happened
    s = agent.summary()
    s.update(role="rollout", received_pose=link.received_pose, sent_motor=link.sent_motor,
             sent_reference=link.sent_ref)
    _write_json(a.summary, s)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cirl_rl_robot.dds", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="role", required=True)
    for name in ("robot", "rollout"):
        p = sub.add_parser(name)
        p.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", 0)))
        p.add_argument("--loopback", action="store_true", help="keep all DDS traffic on 127.0.0.1")
        p.add_argument("--robot-id", type=int, default=1)
        p.add_argument("--world", type=Path, default=None)
        p.add_argument("--summary", type=Path, default=None, help="write a JSON summary here at the end")
        p.add_argument("--seed", type=int, default=0)
    r = sub.choices["robot"]
    r.add_argument("--start", type=int, nargs=2, required=True, metavar=("I", "J"))
    r.add_argument("--yaw", type=float, default=0.0)
    r.add_argument("--duration", type=float, default=120.0)
    r.add_argument("--drop", type=float, default=0.0, help="fraction of pose messages not sent")
    o = sub.choices["rollout"]
    o.add_argument("--checkpoint", type=Path, required=True)
    o.add_argument("--run", type=int, default=0)
    o.add_argument("--out", type=Path, required=True, help="trajectory file (demonstrations layout)")
    o.add_argument("--max-steps", type=int, default=50)
    o.add_argument("--sample", action="store_true", help="sample actions instead of the greedy choice")
    o.add_argument("--max-pose-age", type=float, default=0.5)
    o.add_argument("--startup-timeout", type=float, default=10.0)
    o.add_argument("--timeout", type=float, default=600.0, help="wall-clock limit of the whole rollout (s)")
    a = ap.parse_args(argv)
    if a.role == "robot":
        if a.world is None:
            ap.error("robot: --world is required")
        return run_sim_robot(a)
    return run_rollout(a)


if __name__ == "__main__":
    raise SystemExit(main())
