"""A continuous policy on the simulated Jetbot (:func:`run_sim_continuous`): wheel mode, in simulated time.

The loop is :func:`~cirl_rl_robot.sim.simulate`; the agent is :class:`~cirl_rl_robot.continuous.ContinuousAgent`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cirl_rl.model.world import World

from .controller import RobotParams
from .messages import Motor, Pose2D

__all__ = ["run_sim_continuous"]


class _WheelActuator:
    """The actuator port of wheel mode on the simulated Motor topic (no action server)."""

    def __init__(self, bus, clock):
        self.bus, self.clock = bus, clock
        self.wheel_commands = 0
        self.references: list[Pose2D] = []
        self.sent: list[tuple[float, Motor]] = []

    def send_goal(self, goal) -> None:  # pragma: no cover - wheel mode sends no goals
        raise RuntimeError("continuous policies run in wheel mode; no MPC goals")

    def cancel_goal(self) -> None:
        return None

    def send_wheels(self, motor: Motor) -> None:
        self.wheel_commands += 1
        self.sent.append((self.clock.now(), motor))
        self.bus.publish(motor, self.clock.now(), "rollout")

    def publish_reference(self, ref: Pose2D) -> None:
        self.references.append(ref)


def run_sim_continuous(world: World, policy, start: tuple[float, float], config=None, *,
                       yaw: float = 0.0, model=None, params: RobotParams | None = None, noise=None,
                       drop: float = 0.0, jitter: float = 0.0, seed: int = 0, out_path: str | Path | None = None,
                       meta: dict | None = None, max_sim_time: float | None = None, physics_hz: float = 100.0,
                       pose_hz: float | None = None, bag: Any = None, hook=None, tail: float = 1.0,
                       env_params: Any = None):
    """Roll a continuous policy out on the simulated Jetbot in wheel mode, in simulated time.

    The simulation is :func:`~cirl_rl_robot.sim.run_sim_rollout`'s loop, :func:`~cirl_rl_robot.sim.simulate`
    (the lab's wheels, noise, Motor latency, the lossy pose link; no MPC server: wheel mode does not use it).
    ``start`` is ``(x, y)`` in metres; ``config`` a :class:`~cirl_rl_robot.continuous.ContinuousConfig`.
    Returns a :class:`~cirl_rl_robot.sim.SimResult` whose ``extras`` hold ``travel_after_stop_m``,
    ``entered_constrained_cells`` (cells of the true path that are constrained or off the map) and
    ``wheels_after_end`` (the last wheel command the simulated robot ran).
    """
    from .continuous import ContinuousAgent, ContinuousConfig  # local: continuous re-exports this module
    from .sim import SimModel, SimResult, make_rig, simulate

    config = config or ContinuousConfig()
    model = model or SimModel.lab()
    params = params or model.params
    rig = make_rig(model, float(start[0]), float(start[1]), yaw, params, noise or model.noise, drop, jitter, seed)
    act = _WheelActuator(rig.bus, rig.clock)
    agent = ContinuousAgent(world, policy, act, config, t_start=0.0, params=env_params, out_path=out_path, bag=bag,
                            meta={"robot": "simulated Jetbot",
                                  "sim": {"drop": drop, "jitter": jitter, "seed": seed, "model": model.to_dict(),
                                          "start": [float(start[0]), float(start[1])], "yaw": float(yaw)},
                                  **(meta or {})})
    t_max = max_sim_time if max_sim_time is not None else (
        config.safety.startup_timeout + (config.max_steps + 10) / config.params.rate_hz
        + (config.max_time or 0.0))
    run = simulate(agent, world, rig.robot, rig.clock, rig.bus, rig.link, physics_hz=physics_hz,
                   ctrl_hz=config.params.rate_hz, pose_hz=pose_hz, guard_hz=config.stop_guard_hz, t_max=t_max,
                   tail=tail, travel_from=lambda a: a.done, hook=hook)
    robot, stopped = rig.robot, agent.stop_event is not None
    return SimResult(agent=agent, robot=robot, link=rig.link, true_trace=np.asarray(run.trace).reshape(-1, 4),
                     path=agent.recorder.path, sim_time=rig.clock.now(),
                     extras={"wheel_commands": act.wheel_commands, "references": len(act.references),
                             "travel_after_stop_m": float(run.travel) if stopped else None,
                             "travel_after_end_m": float(run.travel),
                             "entered_constrained_cells": [None if c is None else list(c) for c in run.entered],
                             "wheels_after_end": [robot.motor.right, robot.motor.left],
                             "guard_zeros": agent.guard_zeros, "overrides": agent.overrides, "model": model.name})
