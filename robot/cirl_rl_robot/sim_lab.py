"""The simulated lab around the Jetbot: the MPC action server, the ``Motor`` topic's latency, the lab's models.

* :class:`SimMPC` stands in for the lab's MPC action server (``sycabot_interfaces/action/Control``):
  it tracks the goal with :class:`~cirl_rl_robot.controller.TrackingController` from the poses it
  receives, drives the robot, and reports ``ControlResult(success)``; :class:`ServerModel` says how it
  behaves (the lab's: rejects cancels, runs every goal to its last timestamp, side by side).
* :class:`MotorBus` is the ``cmd_vel`` topic with the latency of where each sender runs.
* :class:`SimModel` is the whole simulated lab (calibration, motor driver, server, latencies):
  :meth:`SimModel.lab` as it is, :meth:`SimModel.benign` a well-behaved stand-in.
* :class:`SimActuator` is a rollout's actuator port wired to them.

The robot itself is ``sim_robot.py``; the loops are ``sim.py``.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, replace

import numpy as np

from .controller import LAB_MPC_INPUT_LIMIT, RobotParams, TrackingController
from .messages import ControlGoal, Motor, Pose2D, PoseStamped
from .sim_robot import SimClock, SimJetbot, WheelNoise

__all__ = ["MotorBus", "ServerModel", "SimActuator", "SimMPC", "SimModel"]


@dataclass(frozen=True)
class ServerModel:
    """How the (simulated) MPC action server behaves.

    Attributes:
        accepts_cancel: honours a cancel request (stops and zeroes the wheels). The lab server has
            no cancel callback, and rclpy rejects cancels by default: False.
        concurrent_goals: a new goal runs beside the running one (the lab server: rclpy executes
            every accepted goal, a reentrant callback group, each publishing its own commands);
            False: a new goal pre-empts (aborts) the running one.
        run_to_end: publish until the goal's last timestamp, then one zero and ``success`` (the
            lab server); False: finish once within the controller's tolerance (or fail after its
            settle timeout).
        input_limit: the server's wheel input limit (the lab MPC bounds its inputs at 0.6,
            ``sycabot_control/MPC.py``).
        publish_hz: the server's loop rate.
    """

    accepts_cancel: bool = False
    concurrent_goals: bool = True
    run_to_end: bool = True
    input_limit: float = LAB_MPC_INPUT_LIMIT
    publish_hz: float = 10.0
    expected_delay: float = 0.025  # s: the lab MPC predicts the pose this far ahead (its 'delay' parameter)


@dataclass(frozen=True)
class SimModel:
    """The simulated lab: robot calibration, motor driver, MPC server, Motor topic latency.

    :meth:`lab` (the default of :func:`run_sim_rollout`) models the lab's stack as it is
    (``robot/config/lab_interface.json``): identified wheel gains and dead zones, no motor
    watchdog (the motor node keeps the last command forever), an MPC server that rejects cancels,
    runs every goal to its last timestamp and runs goals side by side. :meth:`benign` is the
    well-behaved stand-in of earlier versions: the assumed calibration (3.3 rev/s, 1.03 / 0.97
    gains), a 0.5 s watchdog, a server that honours cancels and pre-empts.
    """

    params: RobotParams = RobotParams()
    noise: WheelNoise = None  # type: ignore[assignment]
    watchdog: float | None = None
    server: ServerModel = ServerModel()
    motor_latency: tuple[float, float] = (0.002, 0.008)  # s, uniform: the WiFi between the PC and the Jetbot
    observe_latency: tuple[float, float] = (0.0005, 0.0015)  # s, the rollout node seeing its own cmd_vel
    mpc_latency: tuple[float, float] = (0.0005, 0.002)  # s, the MPC's commands to the motor node (both on the Jetbot)
    jetbot_watchdog: bool = False  # the deployed stack: our watchdog (watchdog.py) on the Jetbot, beside the MPC
    name: str = "lab"

    def __post_init__(self):
        if self.noise is None:
            object.__setattr__(self, "noise", WheelNoise.lab())

    @classmethod
    def lab(cls, **overrides) -> SimModel:
        return cls(**overrides)

    @classmethod
    def benign(cls, **overrides) -> SimModel:
        kw = dict(params=RobotParams.assumed(), noise=WheelNoise(), watchdog=0.5,
                  server=ServerModel(accepts_cancel=True, concurrent_goals=False, run_to_end=False, input_limit=0.6),
                  motor_latency=(0.0, 0.0), observe_latency=(0.0, 0.0), mpc_latency=(0.0, 0.0), name="benign")
        kw.update(overrides)
        return cls(**kw)

    def to_dict(self) -> dict:
        return {"name": self.name, "params": dict(self.params.__dict__), "noise": dict(self.noise.__dict__),
                "watchdog": self.watchdog, "server": dict(self.server.__dict__),
                "motor_latency": list(self.motor_latency), "observe_latency": list(self.observe_latency),
                "mpc_latency": list(self.mpc_latency), "jetbot_watchdog": self.jetbot_watchdog}


class MotorBus:
    """The ``cmd_vel`` topic: each Motor reaches the robot after a random latency (messages may reorder),
    and the rollout node (which subscribes to it) after another. The latency depends on where the sender
    runs: the MPC runs on the Jetbot (``mpc_latency`` to the motor node, the WiFi's ``motor_latency`` to the
    PC); the rollout node on the PC (``motor_latency`` to the motor node, ``observe_latency`` to itself)."""

    def __init__(self, model: SimModel, rng: np.random.Generator):
        self.model, self.rng = model, rng
        self._q: list[tuple[float, int, str, Motor, str]] = []
        self._n = 0
        self.published: list[tuple[float, str, Motor]] = []

    def _lat(self, span: tuple[float, float]) -> float:
        lo, hi = span
        return float(self.rng.uniform(lo, hi)) if hi > lo else float(lo)

    def publish(self, motor: Motor, now: float, source: str) -> None:
        self.published.append((now, source, motor))
        m = self.model
        local = source in ("mpc", "watchdog")  # made on the Jetbot
        spans = ((("robot", m.mpc_latency), ("observer", m.motor_latency)) if local else
                 (("robot", m.motor_latency), ("observer", m.observe_latency)))
        if m.jetbot_watchdog and source != "watchdog":  # the watchdog sees cmd_vel on the Jetbot
            spans += (("watchdog", m.mpc_latency if local else m.motor_latency),)
        for target, span in spans:
            heapq.heappush(self._q, (now + self._lat(span), self._n, target, motor, source))
            self._n += 1

    def heartbeat(self, text: str, now: float) -> None:
        """The rollout node's heartbeat, over the WiFi to the Jetbot's watchdog."""
        heapq.heappush(self._q, (now + self._lat(self.model.motor_latency), self._n, "heartbeat", text, "rollout"))
        self._n += 1

    def next_time(self) -> float:
        return self._q[0][0] if self._q else math.inf

    def pop(self) -> tuple[float, str, Motor, str]:
        t, _, target, motor, source = heapq.heappop(self._q)
        return t, target, motor, source


class _Execution:
    """One goal running on the simulated server."""

    def __init__(self, gid: int, goal: ControlGoal, now: float, params: RobotParams, server: ServerModel):
        self.gid, self.goal, self.t0 = gid, goal, float(now)
        self.controller = TrackingController(params)
        self.controller.start(goal, now)
        self.next_t = float(now)
        self.period = 1.0 / server.publish_hz
        self.active = True


class SimMPC:
    """Stand-in for the MPC action server (``sycabot_interfaces/action/Control``), per :class:`ServerModel`.

    It tracks each goal with :class:`~cirl_rl_robot.controller.TrackingController` from the poses it
    receives (the server knows the identified gains but does not compensate dead zones) and
    publishes ``Motor`` at its loop rate on the bus.
    """

    def __init__(self, robot: SimJetbot, bus: MotorBus | None = None, server: ServerModel = ServerModel(),
                 params: RobotParams | None = None):
        self.robot, self.bus, self.server = robot, bus, server
        p = params or robot.params
        self.params = replace(p, input_limit=server.input_limit, deadzones=(0.0, 0.0, 0.0, 0.0))
        self.pose: PoseStamped | None = None
        self.executions: list[_Execution] = []
        self.goals = 0
        self.cancel_requests = 0
        self.cancels_rejected = 0
        self.results: list[tuple[int, bool, float]] = []

    @property
    def active(self) -> bool:
        return any(e.active for e in self.executions)

    @property
    def controller(self) -> TrackingController | None:  # the newest execution's (tests look at it)
        return self.executions[-1].controller if self.executions else None

    def _publish(self, motor: Motor, now: float) -> None:
        if self.bus is not None:
            self.bus.publish(motor, now, "mpc")
        else:
            self.robot.command(motor, now)

    def send_goal(self, goal: ControlGoal, now: float) -> int:
        self.goals += 1
        if not self.server.concurrent_goals:
            for e in self.executions:
                if e.active:
                    e.active = False
                    self.results.append((e.gid, False, now))  # aborted by the new goal
        self.executions.append(_Execution(self.goals, goal, now, self.params, self.server))
        return self.goals

    def cancel(self, now: float) -> bool:
        """A cancel request for all running goals; returns whether it was accepted."""
        self.cancel_requests += 1
        if not self.server.accepts_cancel:
            self.cancels_rejected += 1
            return False
        for e in self.executions:
            if e.active:
                e.active = False
                e.controller.cancel()
        self._publish(Motor(), now)
        return True

    def on_pose(self, msg: PoseStamped) -> None:
        if self.pose is None or msg.stamp >= self.pose.stamp:
            self.pose = msg

    def tick(self, now: float) -> list[tuple[int, bool]]:
        """Run the loops due by ``now``; returns ``(goal id, success)`` of the goals that just finished."""
        done = []
        p = self.pose
        for e in self.executions:
            while e.active and e.next_t <= now + 1e-9:
                t = e.next_t
                e.next_t += e.period
                if p is None:
                    continue
                c = e.controller
                # the lab MPC reads no stamps (a mocap clock offset does not reach it): it predicts a fixed delay
                motor = c.update(p.x, p.y, p.yaw, t, stamp=t - self.server.expected_delay)
                if self.server.run_to_end:
                    if t - e.t0 >= e.goal.duration:
                        e.active = False
                        self._publish(Motor(), t)
                        done.append((e.gid, True))
                        continue
                    if not c.active:  # the controller thinks it is there; the lab server keeps going
                        c.status = "running"
                        motor = Motor()
                elif not c.active:
                    e.active = False
                    self._publish(Motor(), t)
                    done.append((e.gid, c.status == "succeeded"))
                    continue
                self._publish(motor, t)
        self.executions = [e for e in self.executions if e.active]
        for gid, ok in done:
            self.results.append((gid, ok, now))
        return done


class SimActuator:
    """The rollout's actuator port wired to the simulated robot, MPC and Motor topic."""

    def __init__(self, robot: SimJetbot, mpc: SimMPC, clock: SimClock, bus: MotorBus | None = None):
        self.robot, self.mpc, self.clock, self.bus = robot, mpc, clock, bus
        self.references: list[Pose2D] = []
        self.wheel_commands = 0
        self.cancels = 0
        self.goal_ids: list[int] = []

    def send_goal(self, goal: ControlGoal) -> None:
        self.goal_ids.append(self.mpc.send_goal(goal, self.clock.now()))

    def cancel_goal(self) -> bool:
        self.cancels += 1
        return self.mpc.cancel(self.clock.now())

    def send_wheels(self, motor: Motor) -> None:
        self.wheel_commands += 1
        if self.bus is not None:
            self.bus.publish(motor, self.clock.now(), "rollout")
        else:
            self.robot.command(motor, self.clock.now())

    def publish_reference(self, ref: Pose2D) -> None:
        self.references.append(ref)
