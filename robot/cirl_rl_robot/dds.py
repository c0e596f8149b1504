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

The DDS types and conversions are ``dds_types.py``, the names, QoS and the two ends ``dds_links.py``;
this module holds the processes and re-exports those names.
"""

import argparse
import json
import os
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from . import messages as m
from .dds_links import (
    DdsRolloutLink,
    DdsSimRobotLink,
    MiddlewareUnavailable,
    RobotTopics,
    default_qos,
    loopback_config,
    open_participant,
    ros_topic,
    sensor_data_qos,
)
from .dds_types import (
    Header_,
    Image_,
    Motor_,
    Point_,
    Pose2D_,
    Pose_,
    PoseStamped_,
    Quaternion_,
    String_,
    SycabotPose2D_,
    Time_,
    from_dds,
    image_sample,
    to_dds,
)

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
    "image_sample",
    "loopback_config",
    "main",
    "open_participant",
    "ros_topic",
    "sensor_data_qos",
    "to_dds",
]


# ============================================================================ processes
def _write_json(path: Path | None, obj: dict) -> None:
    if path is None:
        print(json.dumps(obj))
        return
    from cirl_rl import atomic_write_json

    atomic_write_json(path, obj)


def run_sim_robot(a) -> int:
    """The simulated Jetbot with its motion capture, in real time, until SIGTERM/SIGINT or ``--duration``."""
    from cirl_rl.model.world import load_world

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
    from cirl_rl.model.world import load_world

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
