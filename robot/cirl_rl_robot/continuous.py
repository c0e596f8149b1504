"""Continuous policies on the robot: the actor's ``(v, omega)`` drives the wheels, under the safety supervisor.

A SAC-CIRL checkpoint (``recipes/sac_cirl.py``, :func:`cirl_rl.continuous.policy_io.load_continuous_policy`)
maps a pose to a twist. :class:`ContinuousAgent` runs it on a robot in *wheel mode*: at every controller
tick (10 Hz, the env's ``dt``) it reads the newest pose, asks the actor for ``(v, omega)`` and publishes
:func:`~cirl_rl_robot.controller.wheels_from_twist` on the ``Motor`` topic. The MPC action server is not
used: it takes one-cell goals, which a continuous policy does not make.

Like :class:`~cirl_rl_robot.rollout.RolloutAgent` it is a :class:`~cirl_rl_robot.agent.SupervisedAgent`
(pose intake, stop requests, the stop guard, the ending), so the rclpy node, the simulator and tests drive
both the same way::

    agent.on_pose(msg, received_at)      # every PoseStamped from the motion capture
    agent.request_stop(why, now)         # the stop service / topic
    agent.tick(now)                      # at the controller rate (10 Hz)
    agent.guard(now)                     # at stop_guard_hz: Motor(0, 0) while a stop is enforced

Per tick (:meth:`ContinuousAgent.tick`)::

    1. the pose rules of SafetyMonitor.check: no pose / stale pose / off the map / invalid /
       the robot inside a constrained cell -> stop; a stop request or trip from a callback -> stop
    2. WAIT_START until the first fresh pose (SafetyState.ARMED)
    3. close the previous tick's transition with the newest pose (s_t, a_t, s_{t+1})
    4. the pose in an exit cell -> finish "exit"; step or time limit -> finish "step_limit" / "time_limit"
    5. extrapolate the pose from when it was taken to now with the twist the wheels are running
    6. (v, omega) = actor(pose), clipped to the env's box; non-finite -> stop (policy_error)
    7. look-ahead (SafetyMonitor.check_ahead): the arcs of the commanded twist and of the twist the
       wheels will make of it (saturation, dead-zone lift), ``lookahead_ticks`` ticks plus
       ``lookahead_margin`` metres ahead; a point in a constrained cell (or off the map) -> stop
       BEFORE entering (reason constrained_cell / off_map)
    8. send wheels_from_twist(v, omega) and publish the predicted pose as the reference

Every ending (exit, limit, stop, interrupt) sends ``Motor(0, 0)`` and keeps sending it at
``stop_guard_hz`` for ``stop_guard_margin`` seconds (the lab's motor node keeps the last command).

The record (:class:`ContinuousRecorder`) is a continuous demonstrations file
(:func:`cirl_rl.continuous.expert.save_continuous_demonstrations`, format ``cirl_rl.continuous_demos/1``)
with batch ``[1, T]``, one transition per tick, in the :class:`~cirl_rl.envs.unicycle.UnicycleEnv` keys:
``observation [4]``, ``pose [3]``, ``cell``, ``step_count [1]``, ``action [2]`` (the commanded
``(v, omega)``), ``constraint_cost [K]``, ``done/terminated/truncated [1]``, ``mask``, and under ``"next"``
``observation``, ``pose``, ``cell``, ``step_count``, ``constraint_cost`` (``dt * region[cell_t]``),
``reward`` (the exit tail on entering an exit), ``terminated``, ``truncated``, ``done``. What only the robot
has sits under ``"robot"``: ``time`` / ``next_time`` (tick times, s), ``wheels [2]`` (the ``Motor`` sent),
``policy_pose [3]`` (the extrapolated pose the actor saw) and ``pose_age [1]``; ``td.exclude("robot")``
is the env's layout. ``meta`` holds the status, outcome, stop event, events and the dense pose trace.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from cirl_rl.world import World

from .agent import SupervisedAgent
from .controller import RobotParams, twist_from_wheels, wheels_from_twist
from .geometry import pose_to_cell, wrap_angle
from .messages import Motor, Pose2D
from .recorder import QueuedSaves, SaveQueue, remove_leftovers
from .safety import SafetyConfig, SafetyState, StopEvent, StopReason

__all__ = ["ContinuousAgent", "ContinuousConfig", "ContinuousPhase", "ContinuousRecorder", "arc_points",
           "continuous_config_from_parameters", "run_sim_continuous"]


@dataclass(frozen=True)
class ContinuousConfig:
    """How a continuous rollout runs.

    Attributes:
        max_steps: tick limit (one tick = one transition, ``1 / params.rate_hz`` s).
        max_time: seconds after the first tick; None: no time limit.
        lookahead_ticks: ticks of the commanded twist the look-ahead predicts (>= 1).
        lookahead_margin: metres added along the heading beyond the predicted end point.
        predict: extrapolate the pose from when it was taken to ``now`` with the running twist.
        deterministic: the actor's mode (True) or a sample of it.
        safety: the stop rules (``stop_before_constrained`` switches the look-ahead's constrained check).
        params: the wheel mapping's robot parameters (``rate_hz`` is the tick rate).
        stop_guard_hz, stop_guard_margin: the zero-``Motor`` guard after an ending.
        save_every: rewrite the trajectory file every so many transitions (and at the end).
    """

    max_steps: int = 600
    max_time: float | None = None
    lookahead_ticks: int = 2
    lookahead_margin: float = 0.05
    predict: bool = True
    deterministic: bool = True
    safety: SafetyConfig = SafetyConfig()
    params: RobotParams = RobotParams()
    stop_guard_hz: float = 100.0
    stop_guard_margin: float = 0.5
    save_every: int = 10

    def __post_init__(self):
        if not (isinstance(self.max_steps, int) and self.max_steps >= 1):
            raise ValueError(f"ContinuousConfig: max_steps must be an integer >= 1, got {self.max_steps!r}")
        if self.max_time is not None and not self.max_time > 0:
            raise ValueError(f"ContinuousConfig: max_time must be None or > 0 s, got {self.max_time}")
        if not (isinstance(self.lookahead_ticks, int) and self.lookahead_ticks >= 1):
            raise ValueError(f"ContinuousConfig: lookahead_ticks must be an integer >= 1, got {self.lookahead_ticks!r}")
        if not self.lookahead_margin >= 0:
            raise ValueError(f"ContinuousConfig: lookahead_margin must be >= 0 m, got {self.lookahead_margin}")
        if not self.stop_guard_hz > 0:
            raise ValueError(f"ContinuousConfig: stop_guard_hz must be > 0, got {self.stop_guard_hz}")
        if not self.stop_guard_margin >= 0:
            raise ValueError(f"ContinuousConfig: stop_guard_margin must be >= 0 s, got {self.stop_guard_margin}")
        if not (isinstance(self.save_every, int) and self.save_every >= 1):
            raise ValueError(f"ContinuousConfig: save_every must be an integer >= 1, got {self.save_every!r}")

    @property
    def mode(self) -> str:  # the node and the summaries read it: continuous policies always drive the wheels
        return "wheels"

    @property
    def greedy(self) -> bool:
        return self.deterministic

    def to_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "policy": "continuous", "max_steps": self.max_steps, "max_time": self.max_time,
                "lookahead_ticks": self.lookahead_ticks, "lookahead_margin": self.lookahead_margin,
                "predict": self.predict, "deterministic": self.deterministic, "safety": dict(self.safety.__dict__),
                "params": dict(self.params.__dict__), "stop_guard_hz": self.stop_guard_hz,
                "stop_guard_margin": self.stop_guard_margin, "save_every": self.save_every}


def continuous_config_from_parameters(P: dict[str, Any]) -> ContinuousConfig:
    """The node's parameters (``node.PARAMETERS``) -> :class:`ContinuousConfig` (tested without rclpy)."""
    max_time = float(P.get("max_time", 0.0) or 0.0)
    return ContinuousConfig(
        max_steps=int(P["max_steps"]), max_time=max_time if max_time > 0 else None,
        lookahead_ticks=int(P.get("lookahead_ticks", 2)), lookahead_margin=float(P.get("lookahead_margin", 0.05)),
        deterministic=bool(P["greedy"]),
        safety=SafetyConfig(max_pose_age=float(P["max_pose_age"]), use_header_stamp=bool(P["use_header_stamp"]),
                            startup_timeout=float(P["startup_timeout"]),
                            stop_before_constrained=bool(P["stop_before_constrained"]),
                            max_clock_offset=float(P["max_clock_offset"])),
        params=RobotParams(rate_hz=float(P["rate_hz"])), stop_guard_hz=float(P["stop_guard_hz"]),
        stop_guard_margin=float(P["stop_guard_margin"]))


class ContinuousPhase(str, Enum):
    WAIT_START = "wait_start"
    RUNNING = "running"
    DONE = "done"


def arc_points(x: float, y: float, th: float, v: float, w: float, horizon: float, margin: float = 0.0,
               max_step: float = 0.02) -> list[tuple[float, float, float]]:
    """Poses along the exact arc of constant ``(v, w)`` over ``horizon`` s, at most ``max_step`` m apart,
    plus the end point moved ``margin`` m further along the final heading (in the direction of ``v``)."""
    dist = abs(v) * horizon
    n = max(1, int(math.ceil(dist / max_step)), int(math.ceil(abs(w) * horizon / 0.1)))
    out = []
    for k in range(1, n + 1):
        t = horizon * k / n
        if abs(w) < 1e-9:
            px, py, pth = x + v * t * math.cos(th), y + v * t * math.sin(th), th
        else:
            pth = th + w * t
            px = x + v / w * (math.sin(pth) - math.sin(th))
            py = y - v / w * (math.cos(pth) - math.cos(th))
        out.append((px, py, pth))
    if margin > 0 and v != 0.0:
        px, py, pth = out[-1]
        sgn = 1.0 if v > 0 else -1.0
        out.append((px + sgn * margin * math.cos(pth), py + sgn * margin * math.sin(pth), pth))
    return out


@dataclass(frozen=True)
class _Step:
    pose: tuple[float, float, float]
    policy_pose: tuple[float, float, float]
    action: tuple[float, float]
    wheels: tuple[float, float]
    time: float
    pose_age: float
    next_pose: tuple[float, float, float] | None = None
    next_time: float | None = None


class ContinuousRecorder(QueuedSaves):
    """One continuous episode's transitions as a ``[1, T]`` TensorDict (module docstring), saved atomically.

    Args:
        world: the world (cells, exits, constraints).
        params: the env's :class:`~cirl_rl.envs.unicycle.UnicycleParams` (``dt``, the discount); the file
            records them, so ``load_continuous_demonstrations(path, world, params)`` checks them.
        path: the file; None: memory only.
        meta: JSON-able metadata (``meta`` of the file).
    """

    def __init__(self, world: World, params: Any, path: str | Path | None = None, meta: dict | None = None):
        from cirl_rl.envs.unicycle import resolved_gamma

        self.world, self.params = world, params
        self.path = None if path is None else Path(path)
        if self.path is not None:
            remove_leftovers(self.path)
        self.meta: dict[str, Any] = {"status": "in_progress", "outcome": None, "truncated": True, "stop": None,
                                     **(meta or {})}
        self.steps: list[_Step] = []
        self.trace: list[list[float]] = []
        self.writes = SaveQueue()
        g = resolved_gamma(world, params)
        self._tail = g / (1.0 - g)
        self._exit = world.exit_mask()
        self._exit_reward = np.zeros(world.n_states)
        for c, r in zip(world.exits, world.exit_rewards):
            self._exit_reward[world.state_index(*c)] = float(r)
        K = len(world.constraint_ids)
        self._region = (world.constraint_masks().astype(np.float64) if K else np.zeros((world.n_states, 0)))

    @property
    def finished(self) -> bool:
        return self.meta["status"] == "finished"

    @property
    def truncated(self) -> bool:
        return bool(self.meta["truncated"])

    def add_pose(self, t: float, x: float, y: float, yaw: float) -> None:
        self.trace.append([float(t), float(x), float(y), float(yaw)])

    def record(self, step: _Step, save: bool = True) -> None:
        self.steps.append(step)
        if save:
            self.save()

    def finish(self, outcome: str, stop: dict | None = None, **extra: Any) -> None:
        terminated = bool(self.steps) and self._is_exit(self.steps[-1].next_pose)
        self.meta.update(status="finished", outcome=outcome, stop=stop, truncated=not terminated, **extra)
        self.save()

    def _cell(self, pose) -> int:
        c = self.world.metres_to_cell(pose[0], pose[1])
        return -1 if c is None else self.world.state_index(*c)

    def _is_exit(self, pose) -> bool:
        s = -1 if pose is None else self._cell(pose)
        return s >= 0 and bool(self._exit[s])

    def to_tensordict(self) -> TensorDict:
        from cirl_rl.envs.unicycle import observation_from_pose

        T, K, dt = len(self.steps), self._region.shape[1], float(self.params.dt)
        f32 = torch.float32

        def t(rows, dtype=f32, width=None):
            a = torch.tensor(rows, dtype=dtype)
            return a.reshape(1, T, *(() if width is None else (width,)))

        pose = t([s.pose for s in self.steps], width=3)
        pose1 = t([s.next_pose for s in self.steps], width=3)
        s0 = np.array([self._cell(s.pose) for s in self.steps], dtype=np.int64)
        s1 = np.array([self._cell(s.next_pose) for s in self.steps], dtype=np.int64)
        reg0 = self._region[np.clip(s0, 0, None)] * (s0 >= 0)[:, None] if T else np.zeros((0, K))
        reg1 = self._region[np.clip(s1, 0, None)] * (s1 >= 0)[:, None] if T else np.zeros((0, K))
        ex0 = np.array([s >= 0 and self._exit[s] for s in s0], dtype=bool)
        ex1 = np.array([s >= 0 and self._exit[s] for s in s1], dtype=bool)
        entered = ex1 & ~ex0
        cost = dt * reg0 + (entered * self._tail * dt)[:, None] * reg1
        reward = np.where(entered, self._tail * self._exit_reward[np.clip(s1, 0, None)], 0.0)
        prev_cost = np.concatenate([np.zeros((1, K)), cost[:-1]], 0) if T else np.zeros((0, K))
        term = torch.tensor(ex1, dtype=torch.bool).reshape(1, T, 1)
        trunc = torch.zeros(1, T, 1, dtype=torch.bool)
        if T and self.truncated and not bool(ex1[-1]):
            trunc[0, -1, 0] = True
        steps = torch.arange(T, dtype=torch.int64).reshape(1, T, 1)
        false = torch.zeros(1, T, 1, dtype=torch.bool)
        td = TensorDict({
            "observation": observation_from_pose(pose), "pose": pose,
            "cell": torch.tensor(s0).reshape(1, T), "step_count": steps,
            "action": t([s.action for s in self.steps], width=2),
            "constraint_cost": torch.tensor(prev_cost, dtype=f32).reshape(1, T, K),
            "done": false, "terminated": false.clone(), "truncated": false.clone(),
            "mask": torch.ones(1, T, dtype=torch.bool),
            "next": {"observation": observation_from_pose(pose1), "pose": pose1,
                     "cell": torch.tensor(s1).reshape(1, T), "step_count": steps + 1,
                     "constraint_cost": torch.tensor(cost, dtype=f32).reshape(1, T, K),
                     "reward": torch.tensor(reward, dtype=f32).reshape(1, T, 1),
                     "terminated": term, "truncated": trunc, "done": term | trunc},
            "robot": {"time": t([s.time for s in self.steps], torch.float64, 1),
                      "next_time": t([s.next_time for s in self.steps], torch.float64, 1),
                      "wheels": t([s.wheels for s in self.steps], width=2),
                      "policy_pose": t([s.policy_pose for s in self.steps], width=3),
                      "pose_age": t([s.pose_age for s in self.steps], width=1)},
        }, batch_size=[1, T])
        return td

    def save(self) -> Path | None:
        if self.path is None or not self.steps:  # no step: no file (a [1, 0] file cannot be loaded)
            return None
        from cirl_rl.continuous.expert import save_continuous_demonstrations

        td = self.to_tensordict()  # the snapshot, now; the writing may run in the background (SaveQueue)
        meta = dict(self.meta, n_steps=len(self.steps), trace=list(self.trace), source="robot")
        return self.writes.submit(lambda: save_continuous_demonstrations(self.path, td, self.world, self.params,
                                                                         meta=meta))


def _policy_fn(policy, deterministic: bool):
    if hasattr(policy, "act"):
        return lambda pose: policy.act(pose, deterministic=deterministic)
    if callable(policy):
        return policy
    raise TypeError(f"ContinuousAgent: policy must have .act(pose) or be callable, got {type(policy).__name__}")


class ContinuousAgent(SupervisedAgent):
    """One robot episode of a continuous policy in wheel mode. See the module docstring.

    Args:
        world: the world (grid, exits, constraints).
        policy: a :class:`~cirl_rl.continuous.policy_io.ContinuousPolicy` (or anything with
            ``act(pose[3], deterministic=...) -> (v, omega)``, or a callable ``pose -> (v, omega)``).
        actuator: the robot port (``send_wheels``, ``publish_reference``; the goal calls are not used).
        config: :class:`ContinuousConfig`.
        t_start: start time of the start-up timeout; None: from :meth:`start`.
        params: the env's ``UnicycleParams`` (action box, ``dt``); default ``policy.params``, else the env's
            defaults.
        out_path, meta, bag: the trajectory file, its metadata and a :class:`~cirl_rl_robot.bag.RolloutBag`.

    Raises:
        ValueError: the tick rate ``config.params.rate_hz`` is not ``1 / params.dt`` (the actor was trained
            at that step).
    """

    DONE = ContinuousPhase.DONE

    def __init__(self, world: World, policy, actuator, config: ContinuousConfig = ContinuousConfig(),
                 t_start: float | None = 0.0, params: Any = None, out_path: str | Path | None = None,
                 meta: dict | None = None, bag: Any = None):
        if params is None:
            params = getattr(policy, "params", None)
        if params is None:
            from cirl_rl.envs.unicycle import UnicycleParams

            params = UnicycleParams()
        if abs(params.dt * config.params.rate_hz - 1.0) > 1e-6:
            raise ValueError(f"continuous policy: trained with dt = {params.dt:g} s but the controller ticks at "
                             f"{config.params.rate_hz:g} Hz; set rate_hz to {1.0 / params.dt:g}")
        super().__init__(world, actuator, config, t_start, bag)
        self.env_params = params
        self.policy = policy
        self._act = _policy_fn(policy, config.deterministic)
        self.recorder = ContinuousRecorder(world, params, out_path,
                                           meta={"config": config.to_dict(), "env_params": params.to_dict(),
                                                 "source_policy": getattr(policy, "source", None), **(meta or {})})
        self._box = (float(params.v_max), float(params.omega_max))
        # action_repeat k: the actor was trained to decide every k ticks, so its twist is held for k ticks
        # (the supervisor still checks every tick)
        self._repeat = int(getattr(params, "action_repeat", 1) or 1)
        self._held: np.ndarray | None = None
        self._held_ticks = 0
        self.phase = ContinuousPhase.WAIT_START
        self.t_first: float | None = None
        self.pending: _Step | None = None
        self.running_twist = (0.0, 0.0)  # what the wheels make of the last command (v, omega)
        self.last_motor = Motor()

    # ------------------------------------------------------------------ driver interface
    def start(self, now: float) -> None:
        self.safety.start(now)
        self._event(now, "started: waiting for the first pose (continuous policy, wheel mode)")

    def _event(self, now: float, text: str) -> None:  # the events at float times
        self.events.append((float(now), text))
        if self.bag is not None:
            self.bag.event(text, now)

    def on_move_result(self, success: bool, now: float) -> None:  # no MPC goals in wheel mode
        return None

    def set_policy(self, policy) -> None:
        """Swap the actor (a new checkpoint); the next tick uses it."""
        self.policy = policy
        self._act = _policy_fn(policy, self.config.deterministic)
        self.policy_updates += 1

    # ------------------------------------------------------------------ the tick
    def _pose_tuple(self) -> tuple[float, float, float]:
        m = self.pose.msg
        return (float(m.x), float(m.y), float(m.yaw))

    def tick(self, now: float) -> None:
        """Advance the episode at ``now``; call at the controller rate."""
        if not self._supervise(now):
            return
        if self.phase is ContinuousPhase.WAIT_START:
            if self.pose is None or self.safety.state is not SafetyState.ARMED:
                return
            self.phase = ContinuousPhase.RUNNING
            self.t_first = float(now)
            self._event(now, "running")
        pose = self._pose_tuple()
        self._close_pending(now)
        cell = pose_to_cell(self.world, pose[0], pose[1])
        if cell is not None and self._exit[self.world.state_index(*cell)]:
            self._finish("exit", now)
            return
        if self.step >= self.config.max_steps:
            self._finish("step_limit", now)
            return
        if self.config.max_time is not None and now - self.t_first >= self.config.max_time:
            self._finish("time_limit", now)
            return
        age = max(0.0, now - self.safety.pose_time(self.pose))
        ppose = pose
        if self.config.predict and age > 0.0:
            v0, w0 = self.running_twist
            ppose = arc_points(*pose, v0, w0, min(age, 0.3))[-1]
            ppose = (ppose[0], ppose[1], wrap_angle(ppose[2]))
        if self._held is not None and self._held_ticks < self._repeat:
            a, self._held_ticks = self._held, self._held_ticks + 1
        else:
            try:
                a = np.asarray(self._act(np.asarray(ppose, dtype=np.float64)), dtype=np.float64).reshape(-1)
            except Exception as e:
                self.trip(StopReason.POLICY_ERROR, f"the actor failed: {type(e).__name__}: {e}", now)
                return
            self._held, self._held_ticks = a, 1
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            self.trip(StopReason.POLICY_ERROR, f"the actor returned {a.tolist()}, expected a finite (v, omega)", now)
            return
        v = float(np.clip(a[0], -self._box[0], self._box[0]))
        w = float(np.clip(a[1], -self._box[1], self._box[1]))
        motor = wheels_from_twist(v, w, self.config.params)
        made = twist_from_wheels(motor, self.config.params)
        horizon = self.config.lookahead_ticks / self.config.params.rate_hz
        ahead = []
        for tv, tw in ((v, w), made):
            ahead += arc_points(*ppose, tv, tw, horizon, self.config.lookahead_margin)
        ev = self.safety.check_ahead([(p[0], p[1]) for p in ahead], now, what=f"the actor's twist "
                                     f"(v {v:.3f} m/s, omega {w:.3f} rad/s) from ({ppose[0]:.3f}, {ppose[1]:.3f})")
        if ev is not None:
            self._stopped(ev, now)
            return
        self.pending = _Step(pose=pose, policy_pose=tuple(float(c) for c in ppose), action=(v, w),
                             wheels=(motor.right, motor.left), time=float(now), pose_age=float(age))
        self.last_motor = motor
        self.running_twist = made
        self._port(now, "Motor", self.actuator.send_wheels, motor)
        end = ahead[-1] if ahead else ppose
        self._port(now, "reference", self.actuator.publish_reference, Pose2D(end[0], end[1], wrap_angle(end[2])))

    def _close_pending(self, now: float) -> None:
        """Record the pending transition with the newest pose as its next pose (if one came since)."""
        st = self.pending
        if st is None or self.pose is None:
            return
        self.pending = None
        nxt = self._pose_tuple()
        self.step += 1
        self.recorder.record(_Step(st.pose, st.policy_pose, st.action, st.wheels, st.time, st.pose_age,
                                   next_pose=nxt, next_time=float(now)),
                             save=self.step % self.config.save_every == 0)

    # ------------------------------------------------------------------ endings
    def _halt_robot(self, now: float) -> None:
        self._hold_stop(now)
        self.last_motor = Motor()
        self.running_twist = (0.0, 0.0)

    def _on_stop(self, ev: StopEvent, now: float) -> None:
        self._close_pending(now)

    def summary(self) -> dict[str, Any]:
        rec = self.recorder
        cells: list[list[int]] = []
        poses = [rec.steps[0].pose] + [st.next_pose for st in rec.steps] if rec.steps else []
        for p in poses:
            c = self.world.metres_to_cell(p[0], p[1])
            if c is not None and (not cells or cells[-1] != list(c)):
                cells.append(list(c))
        last = rec.steps[-1] if rec.steps else None
        return {"outcome": self.outcome, "policy": "continuous", "mode": "wheels", "steps": len(rec.steps),
                "truncated": rec.truncated, "terminated": not rec.truncated,
                "stop": None if self.stop_event is None else self.stop_event.to_dict(), "cells": cells,
                "final_pose": None if self.pose is None else list(self._pose_tuple()),
                "last_wheels": [self.last_motor.right, self.last_motor.left],
                "last_action": None if last is None else list(last.action),
                "poses_received": self.poses_received, "out_of_order_poses": self.stale_messages,
                "save_errors": rec.save_errors, "file": None if rec.path is None or not rec.saves else str(rec.path),
                "guard_zeros": self.guard_zeros, "overrides": self.overrides,
                "clock_offset": self.safety.clock_offset}


# --------------------------------------------------------------------------- the simulator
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


def run_sim_continuous(world: World, policy, start: tuple[float, float], config: ContinuousConfig | None = None, *,
                       yaw: float = 0.0, model=None, params: RobotParams | None = None, noise=None,
                       drop: float = 0.0, jitter: float = 0.0, seed: int = 0, out_path: str | Path | None = None,
                       meta: dict | None = None, max_sim_time: float | None = None, physics_hz: float = 100.0,
                       pose_hz: float | None = None, bag: Any = None, hook=None, tail: float = 1.0,
                       env_params: Any = None):
    """Roll a continuous policy out on the simulated Jetbot in wheel mode, in simulated time.

    The simulation is :func:`~cirl_rl_robot.sim.run_sim_rollout`'s loop, :func:`~cirl_rl_robot.sim.simulate`
    (the lab's wheels, noise, Motor latency, the lossy pose link; no MPC server: wheel mode does not use it).
    ``start`` is ``(x, y)`` in metres.
    Returns a :class:`~cirl_rl_robot.sim.SimResult` whose ``extras`` hold ``travel_after_stop_m``,
    ``entered_constrained_cells`` (cells of the true path that are constrained or off the map) and
    ``wheels_after_end`` (the last wheel command the simulated robot ran).
    """
    from .sim import MotorBus, PoseLink, SimClock, SimJetbot, SimModel, SimResult, simulate

    config = config or ContinuousConfig()
    model = model or SimModel.lab()
    params = params or model.params
    noise = noise or model.noise
    ss = np.random.SeedSequence(seed)
    r_robot, r_link, _r_policy, r_bus = (np.random.default_rng(s) for s in ss.spawn(4))
    clock = SimClock(0.0)
    robot = SimJetbot(float(start[0]), float(start[1]), yaw, params=params, noise=noise, rng=r_robot,
                      watchdog=model.watchdog)
    bus = MotorBus(model, r_bus)
    link = PoseLink(drop=drop, jitter=jitter, rng=r_link)
    act = _WheelActuator(bus, clock)
    agent = ContinuousAgent(world, policy, act, config, t_start=0.0, params=env_params, out_path=out_path, bag=bag,
                            meta={"robot": "simulated Jetbot",
                                  "sim": {"drop": drop, "jitter": jitter, "seed": seed, "model": model.to_dict(),
                                          "start": [float(start[0]), float(start[1])], "yaw": float(yaw)},
                                  **(meta or {})})
    t_max = max_sim_time if max_sim_time is not None else (
        config.safety.startup_timeout + (config.max_steps + 10) / config.params.rate_hz
        + (config.max_time or 0.0))
    run = simulate(agent, world, robot, clock, bus, link, physics_hz=physics_hz, ctrl_hz=config.params.rate_hz,
                   pose_hz=pose_hz, guard_hz=config.stop_guard_hz, t_max=t_max, tail=tail,
                   travel_from=lambda a: a.done, hook=hook)
    trace, entered, travel = run.trace, run.entered, run.travel
    stopped = agent.stop_event is not None
    return SimResult(agent=agent, robot=robot, link=link, true_trace=np.asarray(trace).reshape(-1, 4),
                     path=agent.recorder.path, sim_time=clock.now(),
                     extras={"wheel_commands": act.wheel_commands, "references": len(act.references),
                             "travel_after_stop_m": float(travel) if stopped else None,
                             "travel_after_end_m": float(travel),
                             "entered_constrained_cells": [None if c is None else list(c) for c in entered],
                             "wheels_after_end": [robot.motor.right, robot.motor.left],
                             "guard_zeros": agent.guard_zeros, "overrides": agent.overrides, "model": model.name})
