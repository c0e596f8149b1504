"""A lab graph on real ROS 2: the Jetbots, their motor nodes, the mocap and the MPC servers, as the lab runs them.

Written from the lab's interface facts (``robot/config/lab_interface.json``), not from the lab's code. One
process plays, for each robot ``W{id}``:

* **the Jetbot**: a :class:`~cirl_rl_robot.sim.SimJetbot` with the identified gains, dead zones and wheel
  noise, integrated at ``plant_hz`` in wall-clock time;
* **the motor node**: subscribes ``/SycaBot_W{id}/cmd_vel`` and applies each command, *with no
  watchdog* (the last command holds forever). Commands from the PC cross the WiFi: they are applied
  ``pc_latency`` (uniform) after they arrive; commands made on the Jetbot (the MPC's, the in-process
  watchdog's) are applied at once;
* **the mocap**: ``/mocap_node/SycaBot_W{id}/pose`` at ``mocap_hz``, stamped with the true time;
* **the MPC server** (on the Jetbot): ``/SycaBot_W{id}/MPC_start_control``, rejects every cancel (rclpy's
  default), runs every accepted goal side by side at 10 Hz until the path's last timestamp, then one
  zero and ``success`` -- whether or not the robot arrived; its input limit is the lab's 0.6; the poses
  it tracks reach it ``mpc_pose_latency`` late (mocap PC to Jetbot over WiFi), its output is local;
* optionally **the watchdog** (``--watchdog inproc``): :class:`~cirl_rl_robot.watchdog.WheelWatchdog` on the
  Jetbot, its PC inputs (heartbeat, wheels) delayed by ``pc_latency``, its output local.

It logs the true trajectory as JSON lines (``--log``): ``{"t", "id", "x", "y", "yaw", "r", "l"}`` at
``mocap_hz`` plus ``{"t", "id", "event"}`` lines (goal accepted, goal done, the watchdog's state, and
``wheels zero`` / ``wheels on`` with the exact time ``at`` the motor node applied the command). The robot-layer
tests start it as a real process beside the rollout node (``tests/robot/test_ros_real.py``); it is also a
dry run for the lab: ``python -m cirl_rl_robot.lab_graph --robot 1:0.1,-2.5,1.57``.
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import threading
import time
from collections import Counter
from dataclasses import replace

import numpy as np
import rclpy
import rclpy.task
from geometry_msgs.msg import PoseStamped as RosPoseStamped
from rclpy.action import ActionServer
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from std_msgs.msg import String
from sycabot_interfaces.action import Control
from sycabot_interfaces.msg import Motor as RosMotor

from .controller import LAB_MPC_INPUT_LIMIT, RobotParams, TrackingController
from .messages import ControlGoal, Motor, Pose2D
from .sim import SimJetbot, WheelNoise
from .topics import LAB_GRAPH_NODE, robot_topics
from .watchdog import WatchdogConfig, WheelWatchdog

__all__ = ["LabRobot", "main"]



def _uniform(rng: np.random.Generator, span: tuple[float, float]) -> float:
    lo, hi = span
    return float(rng.uniform(lo, hi)) if hi > lo else float(lo)


class LabRobot:
    """One Jetbot with its motor node, mocap, MPC server and (optionally) the watchdog, on ``node``."""

    def __init__(self, node: Node, rid: int, pose: tuple[float, float, float], args, rng: np.random.Generator,
                 log):
        self.node, self.rid, self.args, self.rng, self.log = node, rid, args, rng, log
        self.lock = threading.RLock()
        self.robot = SimJetbot(*pose, params=RobotParams(), noise=WheelNoise.lab() if args.noise else WheelNoise(),
                               rng=rng, watchdog=None, t0=time.time())
        self.history: list[tuple[float, float, float, float]] = []  # (t, x, y, yaw), for the MPC's late poses
        self.pending: list[tuple[float, int, str, Motor]] = []  # (due, n, what, motor) over the WiFi
        self._n = 0
        self.echo: Counter = Counter()  # our own publications on cmd_vel, not to be applied twice
        t = robot_topics(rid)
        self.topics = t
        self.motor_pub = node.create_publisher(RosMotor, t.cmd_vel, 50)
        self.pose_pub = node.create_publisher(RosPoseStamped, t.pose, qos_profile_sensor_data)
        node.create_subscription(RosMotor, t.cmd_vel, self._on_cmd_vel, 50)
        self.goals: list[dict] = []
        ActionServer(node, Control, t.action, self._execute)
        self.stop_after: float | None = None  # the operator (--stop-after)
        self.stop_pub = None
        self._moved_at: float | None = None
        self._n_mocap = 0
        self.gap_after: float | None = None  # --mocap-gap
        self.dog = None
        if args.watchdog == "inproc":
            self.dog = WheelWatchdog(lambda r, l: self.local(Motor(r, l), "watchdog"), WatchdogConfig(),
                                     log=lambda s: self.log({"id": rid, "event": f"watchdog: {s}"}))
            self.beat_pub = node.create_publisher(String, t.watchdog, 10)
            node.create_subscription(String, t.heartbeat, lambda m: self._wifi("heartbeat", m.data), 10)
            node.create_subscription(RosMotor, t.wheels, lambda m: self._wifi("wheels", _motor(m)), 10)

    # ------------------------------------------------------------------ the WiFi and the motor node
    def _wifi(self, what: str, payload) -> None:
        due = time.time() + _uniform(self.rng, self.args.pc_latency)
        with self.lock:
            heapq.heappush(self.pending, (due, self._n, what, payload))
            self._n += 1

    def _on_cmd_vel(self, msg) -> None:
        m = _motor(msg)
        key = (m.right, m.left)
        with self.lock:
            if self.echo[key] > 0:  # published here: already applied
                self.echo[key] -= 1
                return
        self._wifi("cmd_vel", m)

    def local(self, motor: Motor, source: str) -> None:
        """A command made on the Jetbot: applied at once, published for everyone else to see."""
        now = time.time()
        with self.lock:
            self.robot.advance_to(now)
            self._apply(motor, now)
            self.echo[(motor.right, motor.left)] += 1
        self.motor_pub.publish(RosMotor(right=float(motor.right), left=float(motor.left)))
        if self.dog is not None and source != "watchdog":
            self.dog.on_motor_observed(motor, now)

    def _apply(self, motor: Motor, now: float) -> None:
        """The motor node applies a command; the moments the wheels stop or start are logged exactly."""
        was_zero = self.robot.motor.is_zero
        self.robot.command(motor, now)
        if was_zero != motor.is_zero:
            self.log({"id": self.rid, "event": "wheels zero" if motor.is_zero else "wheels on", "at": now})

    def step(self, now: float) -> None:
        """The plant timer: deliver what the WiFi has delivered, integrate, tick the watchdog."""
        with self.lock:
            while self.pending and self.pending[0][0] <= now:
                _, _, what, payload = heapq.heappop(self.pending)
                if what == "cmd_vel":
                    self.robot.advance_to(now)
                    self._apply(payload, now)
                    if self.dog is not None:
                        self.dog.on_motor_observed(payload, now)
                elif what == "heartbeat" and self.dog is not None:
                    self.dog.on_heartbeat(payload, now)
                elif what == "wheels" and self.dog is not None:
                    self.dog.on_pc_wheels(payload, now)
            self.robot.advance_to(now)
            self.history.append((now, self.robot.x, self.robot.y, self.robot.yaw))
            if len(self.history) > 400:
                del self.history[:200]
        self.mpc_tick(now)
        if self.dog is not None:
            self.dog.tick(now)

    def mocap(self, now: float) -> None:
        with self.lock:
            x, y, yaw, mot = self.robot.x, self.robot.y, self.robot.yaw, self.robot.motor
        if self._moved_at is None and not mot.is_zero:
            self._moved_at = now
        lost = (self.gap_after is not None and self._moved_at is not None
                and 0.0 <= now - self._moved_at - self.gap_after < 2.0)
        msg = RosPoseStamped()
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(now), int((now % 1.0) * 1e9)
        msg.header.frame_id = "world"
        msg.pose.position.x, msg.pose.position.y = float(x), float(y)
        msg.pose.orientation.z, msg.pose.orientation.w = math.sin(yaw / 2.0), math.cos(yaw / 2.0)
        if not lost:
            self.pose_pub.publish(msg)
        self.log({"id": self.rid, "x": x, "y": y, "yaw": yaw, "r": mot.right, "l": mot.left})
        if self.stop_pub is not None and self._moved_at is not None and now - self._moved_at >= self.stop_after:
            self.stop_pub.publish(String(data="operator (lab graph --stop-after)"))
            self.log({"id": self.rid, "event": "operator stop sent"})
            self.stop_pub = None
        self._n_mocap += 1
        if self.dog is not None and self._n_mocap % 5 == 0:  # the watchdog's heartbeat at 10 Hz, as watchdog_node's
            self.beat_pub.publish(String(data=self.dog.heartbeat()))

    def _late_pose(self, now: float) -> tuple[float, float, float, float]:
        t_seen = now - _uniform(self.rng, self.args.mpc_pose_latency)
        with self.lock:
            h = [p for p in self.history if p[0] <= t_seen] or self.history[:1]
            return h[-1] if h else (now, self.robot.x, self.robot.y, self.robot.yaw)

    # ------------------------------------------------------------------ the MPC server
    async def _execute(self, handle):
        """One accepted goal: it runs beside the others (``mpc_tick``) until its last timestamp; then success,
        whether or not the robot arrived (the lab server's behaviour)."""
        req = handle.request
        goal = ControlGoal(tuple(Pose2D(p.x, p.y, p.theta) for p in req.path), tuple(float(t) for t in req.timestamps))
        t0 = time.time()
        self.log({"id": self.rid, "event": "goal", "duration": goal.duration})
        ctrl = TrackingController(replace(RobotParams(), input_limit=LAB_MPC_INPUT_LIMIT, deadzones=(0.0, 0.0, 0.0, 0.0)))
        ctrl.start(goal, t0)
        done = rclpy.task.Future()
        self.goals.append({"goal": goal, "ctrl": ctrl, "t0": t0, "next": t0, "done": done})
        await done
        handle.succeed()
        self.log({"id": self.rid, "event": "goal done"})
        return Control.Result(success=True)

    def mpc_tick(self, now: float) -> None:
        """The MPC loops due by ``now`` (10 Hz each); a goal past its last timestamp publishes one zero and ends."""
        for g in list(self.goals):
            if now < g["next"]:
                continue
            g["next"] += 0.1
            if now - g["t0"] >= g["goal"].duration:
                self.goals.remove(g)
                self.local(Motor(), "mpc")
                g["done"].set_result(True)
                continue
            ts, x, y, yaw = self._late_pose(now)
            ctrl = g["ctrl"]
            motor = ctrl.update(x, y, yaw, now, stamp=ts)
            if not ctrl.active:  # the controller is there; the lab server keeps going to the last timestamp
                ctrl.status = "running"
                motor = Motor()
            self.local(motor, "mpc")


def _motor(msg) -> Motor:
    return Motor(float(msg.right), float(msg.left))


def _robot_arg(text: str) -> tuple[int, tuple[float, float, float]]:
    try:
        rid, xyz = text.split(":")
        x, y, yaw = (float(v) for v in xyz.split(","))
        return int(rid), (x, y, yaw)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"--robot {text!r}: give ID:X,Y,YAW, e.g. 1:0.1,-2.5,1.57") from e


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", type=_robot_arg, action="append", required=True, help="ID:X,Y,YAW (repeat)")
    ap.add_argument("--pc-latency", type=float, nargs=2, default=(0.0, 0.0), metavar=("LO", "HI"),
                    help="s, uniform: PC commands reaching the Jetbot")
    ap.add_argument("--mpc-pose-latency", type=float, nargs=2, default=(0.0, 0.0), metavar=("LO", "HI"),
                    help="s, uniform: the mocap reaching the MPC on the Jetbot")
    ap.add_argument("--watchdog", choices=("off", "inproc"), default="off")
    ap.add_argument("--noise", action="store_true", help="the identified wheel noise (default: none)")
    ap.add_argument("--mocap-hz", type=float, default=50.0)
    ap.add_argument("--plant-hz", type=float, default=100.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--log", default="", help="JSON-lines file of the true trajectory and events")
    ap.add_argument("--duration", type=float, default=600.0, help="s before the graph exits")
    ap.add_argument("--stop-after", action="append", default=[], metavar="ID:S",
                    help="an operator: a stop request to W{ID} S seconds after its wheels first turn (repeat)")
    ap.add_argument("--mocap-gap", action="append", default=[], metavar="ID:S",
                    help="the mocap loses W{ID} S seconds after its wheels first turn, for 2 s (repeat)")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    out = open(args.log, "a", buffering=1) if args.log else None
    lock = threading.Lock()

    def log(rec: dict) -> None:
        if out is not None:
            with lock:
                out.write(json.dumps({"t": time.time(), **rec}) + "\n")

    rclpy.init()
    node = Node(LAB_GRAPH_NODE)
    robots = [LabRobot(node, rid, pose, args, rng, log) for rid, pose in args.robot]
    for spec in args.stop_after:
        rid, after = spec.split(":")
        r = next(r for r in robots if r.rid == int(rid))
        r.stop_after = float(after)
        r.stop_pub = node.create_publisher(String, r.topics.stop_request, 10)
    for spec in args.mocap_gap:
        rid, after = spec.split(":")
        next(r for r in robots if r.rid == int(rid)).gap_after = float(after)
    node.create_timer(1.0 / args.plant_hz, lambda: [r.step(time.time()) for r in robots])
    node.create_timer(1.0 / args.mocap_hz, lambda: [r.mocap(time.time()) for r in robots])
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    print(f"lab graph: {len(robots)} robot(s), watchdog {args.watchdog}, PC latency {args.pc_latency}", flush=True)
    try:  # a future nobody completes: spin for the duration (spin_once makes a timer per call)
        ex.spin_until_future_complete(rclpy.task.Future(), timeout_sec=args.duration)
    except (KeyboardInterrupt, ExternalShutdownException):  # Ctrl-C, SIGTERM
        pass
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        if out is not None:
            out.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
