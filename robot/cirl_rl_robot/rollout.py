"""The transport-agnostic rollout loop: pose in, one-cell moves out, transitions recorded.

:class:`RolloutAgent` is driven by events and a periodic tick, so the same code runs inside the
rclpy node (subscription and action callbacks, a 10 Hz timer), over raw DDS (``dds.py``) and in
the simulator (``sim.py``, simulated time)::

    agent.on_pose(msg, received_at)      # every PoseStamped from the motion capture
    agent.on_move_result(success, now)   # the MPC action's result (mode "mpc")
    agent.request_stop(why, now)         # the stop service / topic
    agent.tick(now)                      # at the controller rate (10 Hz)

It talks to the robot through an :class:`Actuator` port: ``send_goal`` / ``cancel_goal`` (the
``Control`` action), ``send_wheels`` (the ``Motor`` topic) and ``publish_reference`` (the
``Pose2D`` visualisation topic).

Per step (phases of :class:`Phase`)::

    WAIT_START --fresh pose--> DECIDE: s = cell(pose), a ~ pi(.|s) (greedy: argmax)
        target off the grid  -> record (s, a, s) at once (the CMDP's stay), DECIDE again
        target constrained   -> stop before it (stop_before_constrained)
        else send the one-cell move -> MOVING
    MOVING   mode "mpc": wait for the action result; mode "wheels": run the tracking controller
             and send Motor commands each tick; give up after t_arrive + move_timeout
    SETTLING wait for a pose stamped after the move ended; s' = its cell; record (s, a, s', s' is exit)
             if s' is the move's target; else the move did not arrive: not recorded (listed in the
             summary's ``moves_not_arrived``), DECIDE again from where the robot is; MAX_MISSES in a
             row stop the rollout (``not_arrived``). (The lab MPC reports success at its last timestamp
             whether or not the robot arrived.)
    -> DONE at an exit (terminated), at max_steps (truncated) or on a safety stop (truncated).

A safety stop (``safety.py``) zeroes the wheels and, in mode "mpc", cancels the goal. The lab's
MPC server rejects the cancel and keeps publishing ``Motor`` at 10 Hz until the goal's last
timestamp, and the lab's motor node keeps the last command forever. So the stop does not rely on
the cancel: until ``stop_guard_margin`` after the running goal's last timestamp the agent *halts*:

* :meth:`~cirl_rl_robot.agent.SupervisedAgent.guard` (called at ``stop_guard_hz``, 100 Hz, ten times
  the MPC's rate) publishes ``Motor(0, 0)``;
* :meth:`~cirl_rl_robot.agent.SupervisedAgent.on_motor_observed` (every message seen on ``cmd_vel``) answers each non-zero
  command of someone else at once with ``Motor(0, 0)``, so the wheels run another publisher's
  command only for the time it takes the zero to follow it.

A world whose one-cell move cannot be driven in ``t_arrive - t_turn`` is refused when the agent is made
(:func:`~cirl_rl_robot.geometry.check_move_drivable`, naming the keys).

A move cut short by a stop is not a transition of the CMDP and is not recorded, except when the
stop is the robot entering a constrained cell: then ``s'`` (that cell) was observed and the step
is recorded.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from cirl_rl.model.world import World

from .agent import SupervisedAgent
from .controller import LAB_MPC_INPUT_LIMIT, RobotParams, TrackingController
from .geometry import MoveTiming, check_move_drivable, one_cell_move, pose_to_cell, target_cell
from .messages import ControlGoal, Motor, Pose2D
from .recorder import TrajectoryRecorder, Transition
from .safety import SafetyConfig, SafetyState, StopEvent, StopReason

MAX_MISSES = 3  # moves in a row that end elsewhere than their target before the rollout stops

__all__ = ["Actuator", "Phase", "PolicyChooser", "RolloutAgent", "RolloutConfig"]


class Actuator(Protocol):
    def send_goal(self, goal: ControlGoal) -> None: ...
    def cancel_goal(self) -> bool | None: ...  # False: the server rejected the cancel; None: unknown yet
    def send_wheels(self, motor: Motor) -> None: ...
    def publish_reference(self, ref: Pose2D) -> None: ...


@dataclass(frozen=True)
class RolloutConfig:
    """How a rollout runs.

    Attributes:
        mode: ``"mpc"`` (one-cell goals to the MPC action) or ``"wheels"`` (the built-in tracking
            controller sends ``Motor`` commands).
        greedy: argmax action (ties: the lowest index) instead of sampling ``pi(.|s)``.
        max_steps: step limit of the episode.
        timing: the one-cell move's timestamps.
        move_timeout: seconds after ``t_arrive`` before a move without a result is given up.
        safety: the stop rules.
        params: robot parameters of the built-in controller (mode ``"wheels"``).
        stop_guard_hz: rate of the zero-``Motor`` guard after a stop (above the MPC's 10 Hz).
        stop_guard_margin: seconds the guard goes on after the running goal's last timestamp.
        settle_timeout: seconds after a move to wait for a pose taken after its end.
    """

    mode: str = "mpc"
    greedy: bool = True
    max_steps: int = 100
    timing: MoveTiming = MoveTiming()
    move_timeout: float = 3.0
    safety: SafetyConfig = SafetyConfig()
    params: RobotParams = RobotParams()
    stop_guard_hz: float = 100.0
    stop_guard_margin: float = 0.5
    settle_timeout: float = 1.5

    def __post_init__(self):
        if self.mode not in ("mpc", "wheels"):
            raise ValueError(f"RolloutConfig: mode must be 'mpc' or 'wheels', got {self.mode!r}")
        if not (isinstance(self.max_steps, int) and self.max_steps >= 1):
            raise ValueError(f"RolloutConfig: max_steps must be an integer >= 1, got {self.max_steps!r}")
        if not self.move_timeout > 0:
            raise ValueError(f"RolloutConfig: move_timeout must be > 0 s, got {self.move_timeout}")
        if not self.stop_guard_hz > 10.0:
            raise ValueError(f"RolloutConfig: stop_guard_hz must be above the MPC's 10 Hz, got {self.stop_guard_hz}")
        if not self.stop_guard_margin >= 0:
            raise ValueError(f"RolloutConfig: stop_guard_margin must be >= 0 s, got {self.stop_guard_margin}")
        if not self.settle_timeout > 0:
            raise ValueError(f"RolloutConfig: settle_timeout must be > 0 s, got {self.settle_timeout}")

    def to_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "greedy": self.greedy, "max_steps": self.max_steps,
                "timing": {"t_turn": self.timing.t_turn, "t_arrive": self.timing.t_arrive},
                "move_timeout": self.move_timeout, "safety": dict(self.safety.__dict__),
                "params": dict(self.params.__dict__), "stop_guard_hz": self.stop_guard_hz,
                "stop_guard_margin": self.stop_guard_margin, "settle_timeout": self.settle_timeout}


class Phase(str, Enum):
    WAIT_START = "wait_start"
    DECIDE = "decide"
    MOVING = "moving"
    SETTLING = "settling"
    DONE = "done"


class PolicyChooser:
    """Chooses ``a`` in state ``s`` from a ``[S, A]`` policy, greedily or by sampling."""

    def __init__(self, probs, greedy: bool, rng: np.random.Generator | None = None):
        p = probs.detach().cpu().numpy() if hasattr(probs, "detach") else np.asarray(probs)
        p = np.asarray(p, dtype=np.float64)
        if p.ndim != 2:
            raise ValueError(f"policy: expected [S, A] action probabilities, got shape {list(p.shape)}")
        if not np.all(np.isfinite(p)) or (p < 0).any():
            raise ValueError("policy: probabilities must be finite and >= 0")
        rows = p.sum(-1, keepdims=True)
        if (rows <= 0).any():
            raise ValueError("policy: a state has no action with positive probability")
        self.probs = p / rows
        self.greedy = greedy
        self.rng = rng if rng is not None else np.random.default_rng(0)

    def __call__(self, s: int) -> int:
        row = self.probs[int(s)]
        if self.greedy:
            return int(np.argmax(row))
        return int(self.rng.choice(len(row), p=row))


class RolloutAgent(SupervisedAgent):
    """One robot episode: chooses, moves, checks safety, records. See the module docstring.

    Args:
        world: the world (its grid, exits and constraints).
        probs: ``[S, A]`` policy (numpy or torch) over ``world``'s states and actions.
        actuator: the robot port.
        config: :class:`RolloutConfig`.
        t_start: start time (the startup timeout counts from it); None: from :meth:`start`.
        rng: policy sampling generator.
        out_path: trajectory file, rewritten atomically after each step.
        meta: JSON-able metadata stored with the trajectory.
        bag: a :class:`~cirl_rl_robot.bag.RolloutBag` (or anything with its ``pose``, ``motor``,
            ``goal`` and ``event`` methods) that records the rollout's messages; closed at the end
            by whoever made it.
    """

    DONE = Phase.DONE

    def __init__(self, world: World, probs, actuator: Actuator, config: RolloutConfig = RolloutConfig(),
                 t_start: float | None = 0.0, rng: np.random.Generator | None = None,
                 out_path: str | Path | None = None, meta: dict | None = None, bag: Any = None):
        shape = tuple(probs.shape)
        if shape != (world.n_states, world.n_actions):
            raise ValueError(f"policy: shape {list(shape)} does not fit world {world.source} "
                             f"([{world.n_states}, {world.n_actions}] = [S, A]); load the policy of this world")
        pr = config.params
        check_move_drivable(world, config.timing, LAB_MPC_INPUT_LIMIT if config.mode == "mpc" else pr.input_limit,
                            pr.speed_per_input, max(abs(d) for d in pr.deadzones), where=f"mode {config.mode}: ")
        super().__init__(world, actuator, config, t_start, bag)
        self.policy = PolicyChooser(probs, config.greedy, rng)
        self.not_arrived: list[dict[str, Any]] = []  # moves that ended elsewhere than their target: not recorded
        self._misses = 0
        self.recorder = TrajectoryRecorder(world, out_path, meta={"config": config.to_dict(), **(meta or {})})
        self.controller = TrackingController(config.params) if config.mode == "wheels" else None
        self.phase = Phase.WAIT_START
        self.s: int | None = None
        self.a: int | None = None
        self.target: tuple[int, int] | None = None
        self.s_position: tuple[float, float] = (0.0, 0.0)
        self.move_start = 0.0
        self.move_end = 0.0
        self.move_result: bool | None = None
        self.goal: ControlGoal | None = None

    def start(self, now: float) -> None:
        """Start the start-up timeout (the node calls it once the MPC action server is found)."""
        self.safety.start(now)
        self._event(now, "started: waiting for the first pose")

    # ------------------------------------------------------------------ inputs
    def on_move_result(self, success: bool, now: float) -> None:
        """The MPC action's result for the current goal."""
        if self.phase is Phase.MOVING and self.config.mode == "mpc":
            self.move_result = bool(success)

    def set_policy(self, probs) -> None:
        """Swap the policy (a new checkpoint); the next decision uses it."""
        if tuple(probs.shape) != (self.world.n_states, self.world.n_actions):
            raise ValueError(f"policy: new policy has shape {list(probs.shape)}, expected "
                             f"[{self.world.n_states}, {self.world.n_actions}]")
        self.policy = PolicyChooser(probs, self.config.greedy, self.policy.rng)
        self.policy_updates += 1

    # ------------------------------------------------------------------ the tick
    def tick(self, now: float) -> None:
        """Advance the episode at time ``now``; call at the controller rate."""
        if not self._supervise(now):
            return
        if self.phase is Phase.WAIT_START:
            if self.pose is not None and self.safety.state is SafetyState.ARMED:
                self.phase = Phase.DECIDE
            else:
                return
        if self.phase is Phase.DECIDE:
            self._decide(now)
        elif self.phase is Phase.MOVING:
            self._moving(now)
        if self.phase is Phase.SETTLING:
            self._settling(now)

    # ------------------------------------------------------------------ phases
    def _current_cell(self) -> tuple[int, int] | None:
        m = self.pose.msg
        return pose_to_cell(self.world, m.x, m.y)

    def _decide(self, now: float) -> None:
        if self.step >= self.config.max_steps:
            self._finish("step_limit", now)
            return
        cell = self._current_cell()
        if cell is None:  # the safety check would have caught it; be defensive
            return
        s = self.world.state_index(*cell)
        a = self.policy(s)
        self.s, self.a = s, a
        m = self.pose.msg
        self.s_position = (m.x, m.y)
        tgt = target_cell(self.world, cell, a)
        if tgt is None:  # off the grid: the CMDP's stay; nothing is driven
            self.events.append((now, f"step {self.step}: action {a} leaves the grid at {cell}; recorded as a stay"))
            self._record(s, a, s, now, now, (m.x, m.y))
            return
        ev = self.safety.check_target(tgt, now)
        if ev is not None:
            self._stopped(ev, now)
            return
        self.target = tgt
        self.goal = one_cell_move(self.world, m.x, m.y, m.yaw, tgt, self.config.timing)
        self.move_start = now
        self.move_result = None
        self.phase = Phase.MOVING
        if self.config.mode == "mpc":
            self._goal_end = now + self.goal.duration
            if self.bag is not None:
                self.bag.goal(self.goal, now)
            self.actuator.send_goal(self.goal)
        else:
            self.controller.start(self.goal, now)
            self._drive(now)

    def _drive(self, now: float) -> None:
        p = self.pose.msg
        # the pose's age for the controller's latency prediction: from its stamp (synced clocks) or receipt
        taken = self.safety.pose_time(self.pose)
        motor = self.controller.update(p.x, p.y, p.yaw, now, stamp=taken)
        self.actuator.send_wheels(motor)
        if self.controller.last_reference is not None:
            self.actuator.publish_reference(self.controller.last_reference)

    def _moving(self, now: float) -> None:
        limit = self.move_start + self.goal.duration + self.config.move_timeout
        if self.config.mode == "mpc":
            if self.move_result is True:
                self._settle(now)
            elif self.move_result is False:
                ev = self.safety.trip(StopReason.MOVE_FAILED, f"MPC reported failure for the move "
                                      f"{self.world.cell_of_state(self.s)} -> {self.target}", now)
                self._stopped(ev, now)
            elif now > limit:
                ev = self.safety.trip(StopReason.MOVE_TIMEOUT, f"no MPC result {now - self.move_start:.2f} s "
                                      f"after the goal (limit {limit - self.move_start:.2f} s)", now)
                self._stopped(ev, now)
            return
        self._drive(now)
        st = self.controller.status
        if st == "succeeded":
            self.actuator.send_wheels(Motor())
            self._settle(now)
        elif st == "failed":
            ev = self.safety.trip(StopReason.MOVE_FAILED, f"tracking controller did not reach {self.target} "
                                  f"(error {self.controller.error:.3f} m)", now)
            self._stopped(ev, now)
        elif now > limit:
            ev = self.safety.trip(StopReason.MOVE_TIMEOUT, f"move not finished {now - self.move_start:.2f} s "
                                  f"after it started", now)
            self._stopped(ev, now)

    def _settle(self, now: float) -> None:
        self.move_end = now
        self.phase = Phase.SETTLING

    def _settling(self, now: float) -> None:
        # the new pose: one taken after the move ended -- by its stamp with use_header_stamp (synced
        # clocks), else by its receipt time (staleness is the safety monitor's job)
        if now - self.move_end > self.config.settle_timeout:
            ev = self.safety.trip(StopReason.SETTLE_TIMEOUT, f"no pose taken after the end of the move within "
                                  f"{self.config.settle_timeout:g} s (check the mocap clock and use_header_stamp)", now)
            self._stopped(ev, now)
            return
        t_pose = None if self.pose is None else self.safety.pose_time(self.pose)
        if t_pose is None or t_pose < self.move_end:
            return
        cell = self._current_cell()
        if cell is None:
            return
        m = self.pose.msg
        if tuple(cell) != tuple(self.target):  # the move did not arrive: never recorded as if it had
            start = self.world.cell_of_state(self.s)
            self.not_arrived.append({"step": self.step, "from": list(start), "target": list(self.target),
                                     "ended_in": list(cell), "position": [float(m.x), float(m.y)], "t": float(now)})
            self._event(now, f"step {self.step}: move {start} -a{self.a}-> {self.target} ended in {cell} at "
                             f"({m.x:.3f}, {m.y:.3f}): did not arrive, not recorded")
            self._misses += 1
            self.goal = None
            if self._misses >= MAX_MISSES:
                ev = self.safety.trip(StopReason.NOT_ARRIVED, f"{self._misses} moves in a row did not arrive "
                                      f"(last: {start} -> {self.target} ended in {cell}); check t_arrive and the "
                                      f"robot's calibration", now)
                self._stopped(ev, now)
            else:
                self.phase = Phase.DECIDE
            return
        self._misses = 0
        self._record(self.s, self.a, self.world.state_index(*cell), self.move_start, now, (m.x, m.y))

    def _record(self, s: int, a: int, s2: int, t0: float, t1: float, next_pos: tuple[float, float]) -> None:
        term = bool(self._exit[s2])
        self.recorder.record(Transition(int(s), int(a), int(s2), term, tuple(self.s_position), tuple(next_pos),
                                        float(t0), float(t1)))
        self.step += 1
        self.goal = None
        if term:
            self._finish("exit", t1)
        else:
            self.phase = Phase.DECIDE

    # ------------------------------------------------------------------ endings
    def _halt_robot(self, now: float) -> None:
        if self.config.mode == "mpc" and self.phase is Phase.MOVING:
            ok = self._port(now, "cancel", self.actuator.cancel_goal)
            self.cancel_accepted = ok
            if ok is False:
                self._event(now, "the MPC server rejected the cancel; holding the wheels at zero until the goal's end")
        if self.controller is not None:
            self.controller.cancel()
        self._hold_stop(now)

    def _on_stop(self, ev: StopEvent, now: float) -> None:
        if (ev.reason is StopReason.CONSTRAINED_CELL and self.phase in (Phase.MOVING, Phase.SETTLING)
                and ev.cell is not None):
            # the robot was seen entering the constrained cell: that is the observed s'
            self.recorder.record(Transition(int(self.s), int(self.a), self.world.state_index(*ev.cell), False,
                                            tuple(self.s_position), tuple(ev.position or self.s_position),
                                            float(self.move_start), float(now)))
            self.step += 1
        elif self.phase in (Phase.MOVING, Phase.SETTLING):
            self._event(now, f"step {self.step}: move {self.s} -a{self.a}-> {self.target} cut short, "
                             f"not recorded")

    def summary(self) -> dict[str, Any]:
        """JSON-able summary of the episode."""
        rec = self.recorder
        return {"outcome": self.outcome, "steps": len(rec.steps), "truncated": rec.truncated,
                "terminated": bool(rec.steps) and rec.steps[-1].terminated,
                "stop": None if self.stop_event is None else self.stop_event.to_dict(),
                "cells": [list(self.world.cell_of_state(s)) for s in rec.states()],
                "poses_received": self.poses_received, "out_of_order_poses": self.stale_messages,
                "save_errors": rec.save_errors, "file": None if rec.path is None or not rec.saves else str(rec.path),
                "cancel_accepted": self.cancel_accepted, "guard_zeros": self.guard_zeros,
                "overrides": self.overrides, "clock_offset": self.safety.clock_offset,
                "moves_not_arrived": list(self.not_arrived)}
