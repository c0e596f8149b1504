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

The robot, the mocap link and the clock are ``sim_robot.py``, the MPC server, the Motor topic and the lab's
models ``sim_lab.py``; this module holds the loops and re-exports those names.
"""


from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cirl_rl.model.world import World

from .controller import RobotParams
from .messages import Motor
from .sim_lab import MotorBus, ServerModel, SimActuator, SimModel, SimMPC
from .sim_robot import PoseLink, SimClock, SimJetbot, WheelNoise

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
    "SimRig",
    "SimRun",
    "WheelNoise",
    "make_rig",
    "run_sim_rollout",
    "simulate",
]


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


@dataclass
class SimRig:
    """The simulated lab of one run (:func:`make_rig`): clock, robot, Motor topic, mocap link, the policy's rng."""

    clock: SimClock
    robot: SimJetbot
    bus: MotorBus
    link: PoseLink
    rng_policy: np.random.Generator


def make_rig(model: SimModel, x: float, y: float, yaw: float, params: RobotParams, noise: WheelNoise,
             drop: float, jitter: float, seed: int) -> SimRig:
    """The robot at ``(x, y, yaw)`` in ``model``'s lab; ``seed`` seeds the wheels, the link, the policy and the bus."""
    ss = np.random.SeedSequence(seed)
    r_robot, r_link, r_policy, r_bus = (np.random.default_rng(s) for s in ss.spawn(4))
    robot = SimJetbot(x, y, yaw, params=params, noise=noise, rng=r_robot, watchdog=model.watchdog)
    return SimRig(SimClock(0.0), robot, MotorBus(model, r_bus), PoseLink(drop=drop, jitter=jitter, rng=r_link),
                  r_policy)


class _SimLoop:
    """The state of one :func:`simulate` run and its physics step."""

    def __init__(self, agent, world: World, robot: SimJetbot, clock: SimClock, bus: MotorBus, link: PoseLink,
                 physics_hz: float, ctrl_hz: float, pose_hz: float | None, guard_hz: float,
                 travel_from: Callable[[Any], bool], hook, mpc: SimMPC | None, goal_ids: list[int] | None,
                 mocap_offset: float, watchdog: Any):
        self.agent, self.world, self.robot, self.clock, self.bus, self.link = agent, world, robot, clock, bus, link
        self.travel_from, self.hook, self.mpc, self.goal_ids = travel_from, hook, mpc, goal_ids
        self.mocap_offset, self.watchdog = mocap_offset, watchdog
        self.dt = 1.0 / physics_hz
        self.n_ctrl = max(1, int(round(physics_hz / ctrl_hz)))
        self.n_pose = max(1, int(round(physics_hz / (pose_hz or ctrl_hz))))
        self.n_guard = max(1, int(round(physics_hz / guard_hz)))
        self.stop_mask = np.zeros(world.n_states, dtype=bool)
        if world.constraint_ids:
            self.stop_mask = world.constraint_masks().any(-1)
        self.run = SimRun(trace=[], entered=[], stop_at=None, travel=0.0)

    def deliver_motor(self, until: float) -> None:
        bus, robot = self.bus, self.robot
        while bus.next_time() <= until:
            te, target, motor, source = bus.pop()
            robot.advance_to(te)
            self.clock.t = max(self.clock.t, te)
            if target == "robot":
                robot.command(motor, te)
            elif target == "watchdog":
                self.watchdog.on_motor_observed(motor, te)
            elif target == "heartbeat":
                self.watchdog.on_heartbeat(motor, te)  # the payload is the heartbeat's text
            else:
                self.agent.on_motor_observed(motor, te, source)

    def look(self) -> None:
        run, robot, world = self.run, self.robot, self.world
        if run.stop_at is None and self.travel_from(self.agent):
            run.stop_at = (robot.x, robot.y)
        if run.stop_at is not None:
            run.travel = max(run.travel, math.hypot(robot.x - run.stop_at[0], robot.y - run.stop_at[1]))
        cell = world.metres_to_cell(robot.x, robot.y)
        if (cell is None or self.stop_mask[world.state_index(*cell)]) and (not run.entered or run.entered[-1] != cell):
            run.entered.append(cell)

    def step(self, k: int) -> float:
        """Physics step ``k``: the Motor messages due, the robot, the mocap, the controllers, the guard."""
        agent, mpc, robot = self.agent, self.mpc, self.robot
        t_next = k * self.dt
        self.deliver_motor(t_next)
        robot.advance_to(t_next)
        now = self.clock.t = t_next
        self.look()
        if k % self.n_pose == 0:
            self.link.send(robot.pose_message(now - self.mocap_offset), now)
            self.run.trace.append((now, robot.x, robot.y, robot.yaw))
        for msg in self.link.deliver(now):
            if mpc is not None:
                mpc.on_pose(msg)
            agent.on_pose(msg, now)
        if k % self.n_ctrl == 0:
            self.control(now)
        elif mpc is not None and mpc.active:
            mpc.tick(now)
        if k % self.n_guard == 0:
            self.guard(now, k)
        self.look()
        return now

    def control(self, now: float) -> None:
        agent, mpc = self.agent, self.mpc
        if mpc is not None:
            for gid, ok in mpc.tick(now):
                if self.goal_ids and gid == self.goal_ids[-1]:
                    agent.on_move_result(ok, now)
        if not agent.done:
            if self.hook is not None:
                self.hook(now, agent, self.robot, self.link)
            agent.tick(now)

    def guard(self, now: float, k: int) -> None:
        agent = self.agent
        agent.guard(now)
        if self.watchdog is not None:
            if k % (5 * self.n_guard) == 0:  # the node's heartbeat, 20 Hz
                halted = agent.done or agent.halt_started is not None
                self.bus.heartbeat(f"{'halt' if halted else 'drive'} sim", now)
            self.watchdog.tick(now)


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
    loop = _SimLoop(agent, world, robot, clock, bus, link, physics_hz, ctrl_hz, pose_hz, guard_hz, travel_from,
                    hook, mpc, goal_ids, mocap_offset, watchdog)
    t_end: float | None = None
    k = 0
    try:
        while True:
            k += 1
            now = loop.step(k)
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
    return loop.run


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
    rig = make_rig(model, *world.cell_to_metres(*start_cell), yaw, params, noise or model.noise, drop, jitter, seed)
    mpc = SimMPC(rig.robot, rig.bus, model.server, params=params)
    act = SimActuator(rig.robot, mpc, rig.clock, rig.bus)
    dog = None
    if model.jetbot_watchdog:
        from .watchdog import WheelWatchdog

        dog = WheelWatchdog(lambda r, l: rig.bus.publish(Motor(r, l), rig.clock.now(), "watchdog"))
    agent = RolloutAgent(world, probs, act, config, t_start=0.0, rng=rig.rng_policy, out_path=out_path, bag=bag,
                         meta={"robot": "simulated Jetbot", "sim": {"drop": drop, "jitter": jitter, "seed": seed,
                                                                    "model": model.to_dict(),
                                                                    "start_cell": list(start_cell)},
                               **(meta or {})})
    per_step = config.timing.t_arrive + config.move_timeout + 2.0
    t_max = max_sim_time if max_sim_time is not None else config.safety.startup_timeout + per_step * (config.max_steps + 1)
    run = simulate(agent, world, rig.robot, rig.clock, rig.bus, rig.link, physics_hz=physics_hz,
                   ctrl_hz=params.rate_hz, pose_hz=pose_hz, guard_hz=config.stop_guard_hz, t_max=t_max, tail=tail,
                   travel_from=lambda a: a.stop_event is not None, hook=hook, mpc=mpc, goal_ids=act.goal_ids,
                   mocap_offset=mocap_offset, watchdog=dog)
    return SimResult(agent=agent, robot=rig.robot, link=rig.link, true_trace=np.asarray(run.trace).reshape(-1, 4),
                     path=agent.recorder.path, sim_time=rig.clock.now(),
                     extras=_rollout_extras(run, agent, act, mpc, model, dog))


def _rollout_extras(run: SimRun, agent, act: SimActuator, mpc: SimMPC, model: SimModel, dog) -> dict:
    return {"goals": mpc.goals, "wheel_commands": act.wheel_commands, "cancels": act.cancels,
            "cancels_rejected": mpc.cancels_rejected, "references": len(act.references),
            "travel_after_stop_m": None if run.stop_at is None else float(run.travel),
            "entered_constrained_cells": [None if c is None else list(c) for c in run.entered],
            "guard_zeros": agent.guard_zeros, "overrides": agent.overrides,
            "model": model.name,
            "watchdog_zeros": None if dog is None else dog.zeros,
            "watchdog_overrides": None if dog is None else dog.overrides}
