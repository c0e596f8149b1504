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

:func:`run_sim_rollout` wires them to a :class:`~cirl_rl_robot.rollout.RolloutAgent`.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cirl_rl.world import World

from .controller import RobotParams, TrackingController
from .geometry import wrap_angle
from .messages import ControlGoal, ControlResult, Motor, Pose2D, PoseStamped

__all__ = [
    "PoseLink",
    "SimActuator",
    "SimClock",
    "SimJetbot",
    "SimMPC",
    "SimResult",
    "WheelNoise",
    "run_sim_rollout",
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
    """Wheel noise: fixed gains per wheel, relative noise per period, additive noise (m/s)."""

    gain_right: float = 1.03
    gain_left: float = 0.97
    relative_std: float = 0.05
    additive_std: float = 0.005

    @classmethod
    def none(cls) -> WheelNoise:
        return cls(1.0, 1.0, 0.0, 0.0)


class SimJetbot:
    """Differential-drive robot driven by ``Motor`` commands.

    Args:
        x, y, yaw: initial pose (m, m, rad).
        params: robot geometry, input limit, rate.
        noise: wheel noise.
        rng: random generator (seeded by the caller for determinism).
        watchdog: seconds without a command after which the wheels stop.
    """

    def __init__(self, x: float, y: float, yaw: float = 0.0, params: RobotParams = RobotParams(),
                 noise: WheelNoise = WheelNoise(), rng: np.random.Generator | None = None, watchdog: float = 0.5):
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
        if now - self.last_command > self.watchdog:
            return 0.0, 0.0
        if now >= self._next_noise:
            k, n = self.params.speed_per_input, self.noise
            er, el = self.rng.normal(0.0, 1.0, 2) if (n.relative_std or n.additive_std) else (0.0, 0.0)
            ar, al = self.rng.normal(0.0, 1.0, 2) if n.additive_std else (0.0, 0.0)
            vr = self.motor.right * k * n.gain_right * (1.0 + n.relative_std * er) + n.additive_std * ar
            vl = self.motor.left * k * n.gain_left * (1.0 + n.relative_std * el) + n.additive_std * al
            if self.motor.is_zero:
                vr = vl = 0.0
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


class SimMPC:
    """Stand-in for the MPC action server: one goal at a time, tracked from the received poses."""

    def __init__(self, robot: SimJetbot, controller: TrackingController | None = None):
        self.robot = robot
        self.controller = controller or TrackingController(robot.params)
        self.pose: PoseStamped | None = None
        self.result: ControlResult | None = None
        self.goals = 0

    def send_goal(self, goal: ControlGoal, now: float) -> None:
        self.controller.start(goal, now)
        self.result = None
        self.goals += 1

    def cancel(self, now: float) -> None:
        self.controller.cancel()
        self.robot.command(Motor(), now)

    def on_pose(self, msg: PoseStamped) -> None:
        if self.pose is None or msg.stamp >= self.pose.stamp:
            self.pose = msg

    def tick(self, now: float) -> ControlResult | None:
        """One control period; returns the result when the goal has just finished."""
        if not self.controller.active:
            return None
        p = self.pose
        if p is None:
            return None
        motor = self.controller.update(p.x, p.y, p.yaw, now, stamp=p.stamp)
        self.robot.command(motor, now)
        if not self.controller.active:
            self.result = ControlResult(self.controller.status == "succeeded")
            return self.result
        return None


class SimActuator:
    """The rollout's actuator port wired to the simulated robot and MPC."""

    def __init__(self, robot: SimJetbot, mpc: SimMPC, clock: SimClock):
        self.robot, self.mpc, self.clock = robot, mpc, clock
        self.references: list[Pose2D] = []
        self.wheel_commands = 0
        self.cancels = 0

    def send_goal(self, goal: ControlGoal) -> None:
        self.mpc.send_goal(goal, self.clock.now())

    def cancel_goal(self) -> None:
        self.cancels += 1
        self.mpc.cancel(self.clock.now())

    def send_wheels(self, motor: Motor) -> None:
        self.wheel_commands += 1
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


def run_sim_rollout(world: World, probs, start_cell: tuple[int, int], config=None, *, yaw: float = 0.0,
                    params: RobotParams = RobotParams(), noise: WheelNoise = WheelNoise(), drop: float = 0.0,
                    jitter: float = 0.0, seed: int = 0, out_path: str | Path | None = None,
                    meta: dict | None = None, max_sim_time: float | None = None, physics_hz: float = 100.0,
                    pose_hz: float | None = None,
                    hook: Callable[[float, Any, SimJetbot, PoseLink], None] | None = None) -> SimResult:
    """Roll a policy out on the simulated Jetbot, in simulated time.

    Args:
        world: the world (cells, exits, constraints).
        probs: ``[S, A]`` policy.
        start_cell: ``(i, j)`` where the robot is placed (at the cell centre, heading ``yaw``).
        config: :class:`~cirl_rl_robot.rollout.RolloutConfig` (mode, greedy, step limit, safety).
        params, noise: robot and wheel noise.
        drop, jitter: fraction of pose messages lost and their maximal delay (s).
        seed: seeds the wheel noise, the link and the policy sampling.
        out_path: the trajectory file, rewritten atomically after every step.
        meta: extra metadata stored with the trajectory.
        max_sim_time: hard stop of the simulation (s); default from the step limit.
        physics_hz: integration rate; pose_hz: mocap rate (default the controller rate, 10 Hz).
        hook: called as ``hook(t, agent, robot, link)`` every control period, before the agent's tick
            (tests inject stop requests, pose outages and teleports with it).

    Returns:
        :class:`SimResult`; ``result.agent.recorder`` holds the recorded trajectory.
    """
    from .rollout import RolloutAgent, RolloutConfig  # local: rollout imports nothing from sim

    config = config or RolloutConfig()
    ss = np.random.SeedSequence(seed)
    r_robot, r_link, r_policy = (np.random.default_rng(s) for s in ss.spawn(3))
    x, y = world.cell_to_metres(*start_cell)
    clock = SimClock(0.0)
    robot = SimJetbot(x, y, yaw, params=params, noise=noise, rng=r_robot)
    mpc = SimMPC(robot)
    link = PoseLink(drop=drop, jitter=jitter, rng=r_link)
    act = SimActuator(robot, mpc, clock)
    agent = RolloutAgent(world, probs, act, config, t_start=0.0, rng=r_policy, out_path=out_path,
                         meta={"robot": "simulated Jetbot", "sim": {"drop": drop, "jitter": jitter, "seed": seed,
                                                                    "noise": noise.__dict__,
                                                                    "start_cell": list(start_cell)},
                               **(meta or {})})
    dt = 1.0 / physics_hz
    n_ctrl = max(1, int(round(physics_hz / params.rate_hz)))
    n_pose = max(1, int(round(physics_hz / (pose_hz or params.rate_hz))))
    per_step = config.timing.t_arrive + config.move_timeout + 2.0
    t_max = max_sim_time if max_sim_time is not None else config.safety.startup_timeout + per_step * (config.max_steps + 1)
    trace = []
    k = 0
    try:
        while not agent.done:
            k += 1
            now = clock.advance(dt)
            robot.step(dt, now - dt)
            if k % n_pose == 0:
                link.send(robot.pose_message(now), now)
                trace.append((now, robot.x, robot.y, robot.yaw))
            for msg in link.deliver(now):
                mpc.on_pose(msg)
                agent.on_pose(msg, now)
            if k % n_ctrl == 0:
                if config.mode == "mpc":
                    res = mpc.tick(now)
                    if res is not None:
                        agent.on_move_result(res.success, now)
                if hook is not None:
                    hook(now, agent, robot, link)
                agent.tick(now)
            if now > t_max and not agent.done:
                agent.interrupt(f"simulation time limit {t_max:g} s reached", now)
    except BaseException as e:  # Ctrl-C or a bug: keep what was recorded, flagged truncated
        if not agent.done:
            agent.interrupt(f"{type(e).__name__}: {e}", clock.now())
        raise
    return SimResult(agent=agent, robot=robot, link=link, true_trace=np.asarray(trace).reshape(-1, 4),
                     path=agent.recorder.path, sim_time=clock.now(),
                     extras={"goals": mpc.goals, "wheel_commands": act.wheel_commands, "cancels": act.cancels,
                             "references": len(act.references)})
