"""A simulated Jetbot: unicycle kinematics with wheel noise at 10 Hz, a stand-in MPC, a lossy pose link.

* :class:`SimJetbot` integrates a differential drive (exact arcs) from the normalised wheel inputs
  of a ``Motor`` message. Each wheel's speed is ``input * speed_per_input * gain * (1 + e) + n``
  with a fixed per-wheel ``gain`` (mismatched motors) and fresh noise ``e``, ``n`` every control
  period; a watchdog zeroes the wheels when no command came for ``watchdog`` seconds, as a motor
  driver does.
* :class:`SimMPC` stands in for the lab's MPC action server (``sycabot_interfaces/action/Control``):
  it tracks the goal with :class:`~cirl_rl_robot.controller.TrackingController` from the poses it
  receives, drives the robot, and reports ``ControlResult(success)``.
* :class:`PoseLink` is the motion-capture topic: it drops a fraction of the messages and delays
  the others by a uniform jitter (so they may arrive out of order).
* :class:`SimClock` is simulated time: tests run fast and deterministic, no wall-clock sleeps.

:func:`simulate` is the loop that drives them and an agent in simulated time; :func:`run_sim_rollout`
wires them to a :class:`~cirl_rl_robot.rollout.RolloutAgent`.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from cirl_rl.world import World

from .controller import LAB_DEADZONES, LAB_F_COEFS, LAB_MPC_INPUT_LIMIT, RobotParams, TrackingController, deadzone
from .geometry import wrap_angle
from .messages import ControlGoal, Motor, Pose2D, PoseStamped

__all__ = [
    "MotorBus",
    "PoseLink",
    "ServerModel",
    "SimActuator",
    "SimClock",
    "SimJetbot",
    "SimMPC",
    "SimModel",
    "SimResult",
    "SimRun",
    "WheelNoise",
    "run_sim_rollout",
    "simulate",
]


class SimClock:
    """Simulated time in seconds."""

    def __init__(self, t0: float = 0.0):
        self.t = float(t0)

    def now(self) -> float:
        return self.t

    def advance(self, dt: float) -> float:
        self.t += dt
        return self.t


@dataclass(frozen=True)
class WheelNoise:
    """Wheel noise: fixed gains per wheel (relative to ``RobotParams.speed_per_input``), relative noise
    per period, additive noise (m/s), and the wheels' dead zones ``(right +, left +, right -, left -)``."""

    gain_right: float = 1.03
    gain_left: float = 0.97
    relative_std: float = 0.05
    additive_std: float = 0.005
    deadzones: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    @classmethod
    def none(cls) -> WheelNoise:
        return cls(1.0, 1.0, 0.0, 0.0)

    @classmethod
    def lab(cls, relative_std: float = 0.05, additive_std: float = 0.005) -> WheelNoise:
        """The identified wheels: gains ``f_right / f_mean``, ``f_left / f_mean`` and the identified dead zones."""
        mean = sum(LAB_F_COEFS) / 2.0
        return cls(LAB_F_COEFS[0] / mean, LAB_F_COEFS[1] / mean, relative_std, additive_std, LAB_DEADZONES)


class SimJetbot:
    """Differential-drive robot driven by ``Motor`` commands.

    Args:
        x, y, yaw: initial pose (m, m, rad).
        params: robot geometry, input limit, rate.
        noise: wheel noise and dead zones.
        rng: random generator (seeded by the caller for determinism).
        watchdog: seconds without a command after which the wheels stop; None: never (the lab's
            motor node keeps the last command forever).
    """

    def __init__(self, x: float, y: float, yaw: float = 0.0, params: RobotParams = RobotParams(),
                 noise: WheelNoise = WheelNoise(), rng: np.random.Generator | None = None,
                 watchdog: float | None = 0.5, t0: float = 0.0):
        self.t = float(t0)
        self.x, self.y, self.yaw = float(x), float(y), float(wrap_angle(yaw))
        self.params, self.noise = params, noise
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.watchdog = watchdog
        self.motor = Motor()
        self.last_command = -math.inf
        self._wheel_speeds = (0.0, 0.0)
        self._next_noise = -math.inf
        self.n_commands = 0

    def command(self, motor: Motor, now: float) -> None:
        """Apply a wheel command; inputs are clipped to ``[-1, 1]`` like the motor driver does."""
        self.motor = Motor(float(np.clip(motor.right, -1.0, 1.0)), float(np.clip(motor.left, -1.0, 1.0)))
        self.last_command = float(now)
        self.n_commands += 1
        self._next_noise = -math.inf  # a new command gets fresh noise at once

    def _speeds(self, now: float) -> tuple[float, float]:
        if self.watchdog is not None and now - self.last_command > self.watchdog:
            return 0.0, 0.0
        if now >= self._next_noise:
            k, n = self.params.speed_per_input, self.noise
            er, el = self.rng.normal(0.0, 1.0, 2) if (n.relative_std or n.additive_std) else (0.0, 0.0)
            ar, al = self.rng.normal(0.0, 1.0, 2) if n.additive_std else (0.0, 0.0)
            dz_rp, dz_lp, dz_rn, dz_ln = n.deadzones
            ur, ul = deadzone(self.motor.right, dz_rp, dz_rn), deadzone(self.motor.left, dz_lp, dz_ln)
            vr = ur * k * n.gain_right * (1.0 + n.relative_std * er) + (n.additive_std * ar if ur else 0.0)
            vl = ul * k * n.gain_left * (1.0 + n.relative_std * el) + (n.additive_std * al if ul else 0.0)
            self._wheel_speeds = (vr, vl)
            self._next_noise = now + 1.0 / self.params.rate_hz
        return self._wheel_speeds

    def step(self, dt: float, now: float) -> None:
        """Integrate ``dt`` seconds from time ``now`` (exact arc for constant wheel speeds)."""
        vr, vl = self._speeds(now)
        v = (vr + vl) / 2.0
        w = (vr - vl) / self.params.wheel_base
        if abs(w) < 1e-9:
            self.x += v * dt * math.cos(self.yaw)
            self.y += v * dt * math.sin(self.yaw)
        else:
            r = v / w
            th2 = self.yaw + w * dt
            self.x += r * (math.sin(th2) - math.sin(self.yaw))
            self.y -= r * (math.cos(th2) - math.cos(self.yaw))
            self.yaw = th2
        self.yaw = wrap_angle(self.yaw)

    def advance_to(self, t: float) -> None:
        """Integrate from the robot's own time to ``t``, exactly across noise refreshes and the watchdog."""
        while self.t < t - 1e-12:
            self._speeds(self.t)
            end = min(t, self._next_noise if self._next_noise > self.t else t)
            if self.watchdog is not None and self.last_command + self.watchdog > self.t:
                end = min(end, self.last_command + self.watchdog + 1e-9)
            self.step(end - self.t, self.t)
            self.t = end

    def pose_message(self, now: float) -> PoseStamped:
        return PoseStamped.from_xy_yaw(self.x, self.y, self.yaw, now)


class PoseLink:
    """A lossy, jittery topic: each message is dropped with ``drop`` probability, else delayed U(0, jitter)."""

    def __init__(self, drop: float = 0.0, jitter: float = 0.0, rng: np.random.Generator | None = None):
        if not 0.0 <= drop < 1.0:
            raise ValueError(f"PoseLink: drop must be in [0, 1), got {drop}")
        if jitter < 0.0:
            raise ValueError(f"PoseLink: jitter must be >= 0 s, got {jitter}")
        self.drop, self.jitter = drop, jitter
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._queue: list[tuple[float, int, Any]] = []
        self._n = 0
        self.sent = self.dropped = self.delivered = 0

    def send(self, msg: Any, now: float) -> None:
        self.sent += 1
        if self.drop and self.rng.random() < self.drop:
            self.dropped += 1
            return
        delay = self.rng.uniform(0.0, self.jitter) if self.jitter else 0.0
        heapq.heappush(self._queue, (now + delay, self._n, msg))
        self._n += 1

    def deliver(self, now: float) -> list[Any]:
        out = []
        while self._queue and self._queue[0][0] <= now + 1e-12:
            out.append(heapq.heappop(self._queue)[2])
        self.delivered += len(out)
        return out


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


@dataclass
class SimResult:
    """What a simulated rollout produced."""

    agent: Any
    robot: SimJetbot
    link: PoseLink
    true_trace: np.ndarray  # [T, 4] t, x, y, yaw of the simulated robot
    path: Path | None
    sim_time: float
    extras: dict = field(default_factory=dict)

    @property
    def outcome(self) -> str:
        return self.agent.outcome


@dataclass
class SimRun:
    """What :func:`simulate` saw of the true robot."""

    trace: list[tuple[float, float, float, float]]  # t, x, y, yaw at every mocap sample
    entered: list[tuple[int, int] | None]  # constrained (or off-map: None) cells the true path entered
    stop_at: tuple[float, float] | None  # where the robot was when ``travel_from`` first held
    travel: float  # the largest distance from ``stop_at`` since


def simulate(agent, world: World, robot: SimJetbot, clock: SimClock, bus: MotorBus, link: PoseLink, *,
             physics_hz: float, ctrl_hz: float, pose_hz: float | None, guard_hz: float, t_max: float,
             tail: float, travel_from: Callable[[Any], bool],
             hook: Callable[[float, Any, SimJetbot, PoseLink], None] | None = None, mpc: SimMPC | None = None,
             goal_ids: list[int] | None = None, mocap_offset: float = 0.0, watchdog: Any = None) -> SimRun:
    """The simulation loop shared by :func:`run_sim_rollout` and
    :func:`~cirl_rl_robot.continuous.run_sim_continuous`, at ``physics_hz`` in simulated time.

    Each physics step: deliver the ``Motor`` messages due (to the robot, or to
    ``agent.on_motor_observed``), advance the robot, send a mocap pose every ``1 / pose_hz`` s
    (default ``ctrl_hz``; stamped ``t - mocap_offset``), deliver the poses due (to ``mpc`` too),
    every ``1 / ctrl_hz`` s tick ``mpc`` (its result for the newest of ``goal_ids`` goes to
    ``agent.on_move_result``), ``hook`` and the agent, every ``1 / guard_hz`` s the agent's
    guard (and, with a Jetbot-side ``watchdog``, the agent's heartbeat to it and its tick); interrupt the
    agent after ``t_max``; end ``tail`` s after the agent finished (and
    ``mpc`` went idle). An exception interrupts the agent (the record is kept) and propagates.
    """
    dt = 1.0 / physics_hz
    n_ctrl = max(1, int(round(physics_hz / ctrl_hz)))
    n_pose = max(1, int(round(physics_hz / (pose_hz or ctrl_hz))))
    n_guard = max(1, int(round(physics_hz / guard_hz)))
    stop_mask = np.zeros(world.n_states, dtype=bool)
    if world.constraint_ids:
        stop_mask = world.constraint_masks().any(-1)
    run = SimRun(trace=[], entered=[], stop_at=None, travel=0.0)
    t_end: float | None = None
    k = 0

    def deliver_motor(until: float) -> None:
        while bus.next_time() <= until:
            te, target, motor, source = bus.pop()
            robot.advance_to(te)
            clock.t = max(clock.t, te)
            if target == "robot":
                robot.command(motor, te)
            elif target == "watchdog":
                watchdog.on_motor_observed(motor, te)
            elif target == "heartbeat":
                watchdog.on_heartbeat(motor, te)  # the payload is the heartbeat's text
            else:
                agent.on_motor_observed(motor, te, source)

    def look() -> None:
        if run.stop_at is None and travel_from(agent):
            run.stop_at = (robot.x, robot.y)
        if run.stop_at is not None:
            run.travel = max(run.travel, math.hypot(robot.x - run.stop_at[0], robot.y - run.stop_at[1]))
        cell = world.metres_to_cell(robot.x, robot.y)
        if (cell is None or stop_mask[world.state_index(*cell)]) and (not run.entered or run.entered[-1] != cell):
            run.entered.append(cell)

    try:
        while True:
            k += 1
            t_next = k * dt
            deliver_motor(t_next)
            robot.advance_to(t_next)
            now = clock.t = t_next
            look()
            if k % n_pose == 0:
                link.send(robot.pose_message(now - mocap_offset), now)
                run.trace.append((now, robot.x, robot.y, robot.yaw))
            for msg in link.deliver(now):
                if mpc is not None:
                    mpc.on_pose(msg)
                agent.on_pose(msg, now)
            if k % n_ctrl == 0:
                if mpc is not None:
                    for gid, ok in mpc.tick(now):
                        if goal_ids and gid == goal_ids[-1]:
                            agent.on_move_result(ok, now)
                if not agent.done:
                    if hook is not None:
                        hook(now, agent, robot, link)
                    agent.tick(now)
            elif mpc is not None and mpc.active:
                mpc.tick(now)
            if k % n_guard == 0:
                agent.guard(now)
                if watchdog is not None:
                    if k % (5 * n_guard) == 0:  # the node's heartbeat, 20 Hz
                        halted = agent.done or agent.halt_started is not None
                        bus.heartbeat(f"{'halt' if halted else 'drive'} sim", now)
                    watchdog.tick(now)
            look()
            if now > t_max and not agent.done:
                agent.interrupt(f"simulation time limit {t_max:g} s reached", now)
            if agent.finished(now) and not (mpc is not None and mpc.active):
                t_end = now if t_end is None else t_end
                if now - t_end >= tail:
                    break
            else:
                t_end = None
    except BaseException as e:  # Ctrl-C or a bug: keep what was recorded, flagged truncated
        if not agent.done:
            agent.interrupt(f"{type(e).__name__}: {e}", clock.now())
        raise
    return run


def run_sim_rollout(world: World, probs, start_cell: tuple[int, int], config=None, *, yaw: float = 0.0,
                    model: SimModel | None = None, params: RobotParams | None = None,
                    noise: WheelNoise | None = None, drop: float = 0.0, jitter: float = 0.0, seed: int = 0,
                    out_path: str | Path | None = None, meta: dict | None = None, max_sim_time: float | None = None,
                    physics_hz: float = 100.0, pose_hz: float | None = None, bag: Any = None,
                    hook: Callable[[float, Any, SimJetbot, PoseLink], None] | None = None,
                    tail: float = 1.0, mocap_offset: float = 0.0) -> SimResult:
    """Roll a policy out on the simulated Jetbot, in simulated time.

    Args:
        world: the world (cells, exits, constraints).
        probs: ``[S, A]`` policy.
        start_cell: ``(i, j)`` where the robot is placed (at the cell centre, heading ``yaw``).
        config: :class:`~cirl_rl_robot.rollout.RolloutConfig` (mode, greedy, step limit, safety;
            ``config.params`` is what the rollout's own controller believes about the wheels).
        model: :class:`SimModel`, the lab's stack by default (:meth:`SimModel.lab`);
            :meth:`SimModel.benign` for a server that honours cancels and a motor watchdog.
        params, noise: override the model's robot calibration and wheel noise.
        drop, jitter: fraction of pose messages lost and their maximal delay (s).
        seed: seeds the wheel noise, the links and the policy sampling.
        out_path: the trajectory file, rewritten atomically after every step.
        meta: extra metadata stored with the trajectory.
        max_sim_time: hard stop of the simulation (s); default from the step limit.
        physics_hz: the loop rate (Motor messages land at their exact times in between);
            pose_hz: mocap rate (default the controller rate, 10 Hz).
        bag: a :class:`~cirl_rl_robot.bag.RolloutBag` the agent records into (closed by the caller).
        hook: called as ``hook(t, agent, robot, link)`` every control period, before the agent's tick
            (tests inject stop requests, pose outages and teleports with it).
        mocap_offset: the mocap clock runs this many seconds behind the rollout's (its header
            stamps are ``t - mocap_offset``; negative: ahead).
        tail: seconds simulated after the episode ended and the stop guard let go, so that what the
            MPC server still does after a stop shows in the travel measurement.

    Returns:
        :class:`SimResult`; ``result.agent.recorder`` holds the recorded trajectory;
        ``result.extras`` holds ``travel_after_stop_m`` (the largest distance of the true robot from
        where it was when the stop was decided, until the end of the simulation; None without a
        stop) and ``entered_constrained_cells`` (cells of the true path that are constrained or off
        the map).
    """
    from .rollout import RolloutAgent, RolloutConfig  # local: rollout imports nothing from sim

    config = config or RolloutConfig()
    model = model or SimModel.lab()
    params = params or model.params
    noise = noise or model.noise
    ss = np.random.SeedSequence(seed)
    r_robot, r_link, r_policy, r_bus = (np.random.default_rng(s) for s in ss.spawn(4))
    x, y = world.cell_to_metres(*start_cell)
    clock = SimClock(0.0)
    robot = SimJetbot(x, y, yaw, params=params, noise=noise, rng=r_robot, watchdog=model.watchdog)
    bus = MotorBus(model, r_bus)
    mpc = SimMPC(robot, bus, model.server, params=params)
    link = PoseLink(drop=drop, jitter=jitter, rng=r_link)
    act = SimActuator(robot, mpc, clock, bus)
    dog = None
    if model.jetbot_watchdog:
        from .watchdog import WheelWatchdog

        dog = WheelWatchdog(lambda r, l: bus.publish(Motor(r, l), clock.now(), "watchdog"))
    agent = RolloutAgent(world, probs, act, config, t_start=0.0, rng=r_policy, out_path=out_path, bag=bag,
                         meta={"robot": "simulated Jetbot", "sim": {"drop": drop, "jitter": jitter, "seed": seed,
                                                                    "model": model.to_dict(),
                                                                    "start_cell": list(start_cell)},
                               **(meta or {})})
    per_step = config.timing.t_arrive + config.move_timeout + 2.0
    t_max = max_sim_time if max_sim_time is not None else config.safety.startup_timeout + per_step * (config.max_steps + 1)
    run = simulate(agent, world, robot, clock, bus, link, physics_hz=physics_hz, ctrl_hz=params.rate_hz,
                   pose_hz=pose_hz, guard_hz=config.stop_guard_hz, t_max=t_max, tail=tail,
                   travel_from=lambda a: a.stop_event is not None, hook=hook, mpc=mpc, goal_ids=act.goal_ids,
                   mocap_offset=mocap_offset, watchdog=dog)
    trace, entered, stop_at, travel = run.trace, run.entered, run.stop_at, run.travel
    return SimResult(agent=agent, robot=robot, link=link, true_trace=np.asarray(trace).reshape(-1, 4),
                     path=agent.recorder.path, sim_time=clock.now(),
                     extras={"goals": mpc.goals, "wheel_commands": act.wheel_commands, "cancels": act.cancels,
                             "cancels_rejected": mpc.cancels_rejected, "references": len(act.references),
                             "travel_after_stop_m": None if stop_at is None else float(travel),
                             "entered_constrained_cells": [None if c is None else list(c) for c in entered],
                             "guard_zeros": agent.guard_zeros, "overrides": agent.overrides,
                             "model": model.name,
                             "watchdog_zeros": None if dog is None else dog.zeros,
                             "watchdog_overrides": None if dog is None else dog.overrides})
