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
       BEFORE entering (reason constrained_cell / off_map). With the shield (the checkpoint's
       ``env.shield``) a stopped twist is first slowed, v x 1/2, 1/4, 0, as the env does
    8. send wheels_from_twist(v, omega) and publish the predicted pose as the reference

Every ending (exit, limit, stop, interrupt) sends ``Motor(0, 0)`` and keeps sending it at
``stop_guard_hz`` for ``stop_guard_margin`` seconds (the lab's motor node keeps the last command).

The record (:class:`ContinuousRecorder`) is a continuous demonstrations file
(:func:`cirl_rl.continuous.expert.save_continuous_demonstrations`, format ``cirl_rl.continuous_demos/1``)
with batch ``[1, T]``, one transition per tick, in the :class:`~cirl_rl.continuous.unicycle.UnicycleEnv` keys:
``observation [4]``, ``pose [3]``, ``cell``, ``step_count [1]``, ``action [2]`` (the commanded
``(v, omega)``), ``constraint_cost [K]``, ``off_map``, ``cell_stop``, ``done/terminated/truncated [1]``, ``mask``, and
under ``"next"`` ``observation``, ``pose``, ``cell``, ``step_count``, ``constraint_cost`` (``dt * region[cell_t]``),
``reward`` (the exit tail on entering an exit), ``off_map`` / ``cell_stop`` / ``terminated`` (a stop before the map's
edge or before a constrained cell ends the record as the env's absorbing ``off_map`` or ``cell_stop`` stop, with the
cell's cost tail), ``truncated``, ``done``. What only the robot
has sits under ``"robot"``: ``time`` / ``next_time`` (tick times, s), ``wheels [2]`` (the ``Motor`` sent),
``policy_pose [3]`` (the extrapolated pose the actor saw) and ``pose_age [1]``; ``td.exclude("robot")``
is the env's layout. ``meta`` holds the status, outcome, stop event, events and the dense pose trace.

The recorder is ``continuous_recorder.py``, the simulated run (:func:`run_sim_continuous`)
``continuous_sim.py``; this module holds the config and the agent and re-exports those names.
"""


from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from cirl_rl.continuous.shield import SHIELD_SCALES
from cirl_rl.model.world import World

from .agent import SupervisedAgent
from .continuous_recorder import ContinuousRecorder, _Step
from .continuous_sim import run_sim_continuous
from .controller import RobotParams, spin_wheels, twist_from_wheels, wheels_from_twist
from .geometry import pose_to_cell, wrap_angle
from .messages import Motor, Pose2D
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
        shield: slow a twist the look-ahead would stop (``v`` times 1/2, 1/4, 0) before the supervisor stops it, as
            the env's ``shield`` does; None (the default): as the checkpoint's env params (``params.shield``) say.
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
    shield: bool | None = None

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
                "stop_guard_margin": self.stop_guard_margin, "save_every": self.save_every, "shield": self.shield}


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
            from cirl_rl.continuous.unicycle import UnicycleParams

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
        # the stop shield (env.shield): slow a twist the supervisor would stop; ContinuousConfig.shield overrides
        self._shield = bool(getattr(params, "shield", False) if config.shield is None else config.shield)
        self.shielded_ticks = 0   # ticks whose twist the shield slowed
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
        v, motor, made, ahead = self._shielded(ppose, v, w)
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

    def _look_ahead(self, ppose, v: float, w: float, spin: bool = False):
        """The wheels for ``(v, w)`` (``spin``: :func:`spin_wheels`, a turn on the spot), the twist they make of it and
        the look-ahead points of both (step 7)."""
        motor = spin_wheels(w, self.config.params) if spin else wheels_from_twist(v, w, self.config.params)
        made = twist_from_wheels(motor, self.config.params)
        horizon = self.config.lookahead_ticks / self.config.params.rate_hz
        ahead = []
        for tv, tw in ((v, w), made):
            ahead += arc_points(*ppose, tv, tw, horizon, self.config.lookahead_margin)
        return motor, made, ahead

    def _shielded(self, ppose, v: float, w: float):
        """``(v, motor, made, ahead)``: with the shield (``env.shield``, :mod:`cirl_rl.continuous.shield`) ``v`` is
        scaled by the first of ``SHIELD_SCALES`` whose look-ahead the supervisor allows, as the env does; without it,
        or when no scale is allowed, the twist as commanded (the supervisor then stops it). Its turn on the spot
        (scale 0) is :func:`spin_wheels`' (equal and opposite wheels), which does not creep as the dead zones would."""
        first = None
        for s in SHIELD_SCALES if self._shield else (1.0,):
            out = (v * s, *self._look_ahead(ppose, v * s, w, spin=s == 0.0))
            first = first or out
            if self.safety.blocked([(p[0], p[1]) for p in out[3]]) is None:
                if s != 1.0:
                    self.shielded_ticks += 1
                return out
        return first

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
                "guard_zeros": self.guard_zeros, "overrides": self.overrides, "shielded_ticks": self.shielded_ticks,
                "clock_offset": self.safety.clock_offset}
