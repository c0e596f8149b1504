"""The supervisor-facing part of a robot agent: pose intake, stop requests, the stop guard, the ending.

:class:`SupervisedAgent` is the base of :class:`~cirl_rl_robot.rollout.RolloutAgent` (one-cell moves) and
:class:`~cirl_rl_robot.continuous.ContinuousAgent` (a continuous actor in wheel mode). It holds what the
drivers (the rclpy node, raw DDS, the simulator) call the same way on both::

    agent.on_pose(msg, received_at)            # every PoseStamped: recorded, the pose rules run at once
    agent.on_motor_observed(motor, now, src)   # every Motor seen on cmd_vel
    agent.request_stop(why, now)               # the stop service / topic
    agent.trip(reason, why, now)               # a driver's own stop rule
    agent.interrupt(why, now)                  # shutdown: stop, keep the record, flag it truncated
    agent.guard(now)                           # at stop_guard_hz: Motor(0, 0) while a stop is enforced

Every stop goes through :meth:`SupervisedAgent._stopped`: halt the robot, keep the stop event, log it,
let the subclass settle its unfinished step (:meth:`SupervisedAgent._on_stop`), finish. After a halt the
agent *halts* until ``stop_guard_margin`` after the running goal's last timestamp (or after the halt):
:meth:`SupervisedAgent.guard` publishes ``Motor(0, 0)`` and :meth:`SupervisedAgent.on_motor_observed`
answers each non-zero command of someone else at once with ``Motor(0, 0)``.

A subclass sets ``DONE`` (its phase enum's final member) and ``phase``, makes ``self.recorder`` (with
``add_pose`` and ``finish``), and implements ``_halt_robot`` (calling :meth:`SupervisedAgent._hold_stop`)
and ``_on_stop``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from cirl_rl.model.world import World

from .messages import Motor, PoseStamped
from .safety import SafetyMonitor, StopEvent, StopReason, TimedPose

__all__ = ["SupervisedAgent"]


class SupervisedAgent:
    """The shared supervisor-facing behaviour of the robot agents. See the module docstring.

    Args:
        world: the world (grid, exits, constraints).
        actuator: the robot port (``send_wheels`` at least).
        config: the agent's config (``safety``, ``stop_guard_margin``).
        t_start: start time of the start-up timeout; None: from ``start``.
        bag: a :class:`~cirl_rl_robot.bag.RolloutBag` (``pose``, ``motor``, ``event``) or None.
    """

    DONE: ClassVar[Any]  # the phase enum's final member

    def __init__(self, world: World, actuator: Any, config: Any, t_start: float | None, bag: Any = None):
        self.world, self.actuator, self.config = world, actuator, config
        self.safety = SafetyMonitor(world, config.safety, t_start)
        self.bag = bag
        self._exit = world.exit_mask()
        self.pose: TimedPose | None = None
        self.outcome: str | None = None
        self.stop_event: StopEvent | None = None
        self.step = 0
        self.events: list[tuple[float, str]] = []
        self.poses_received = 0
        self.stale_messages = 0
        self.policy_updates = 0
        self.halt_until = -np.inf
        self.halt_started: float | None = None
        self.guard_zeros = 0
        self.overrides = 0
        self.cancel_accepted: bool | None = None
        self._goal_end = -np.inf  # the running goal's last timestamp (MPC goals only)

    @property
    def done(self) -> bool:
        return self.phase is self.DONE

    def _event(self, now: float, text: str) -> None:
        self.events.append((now, text))
        if self.bag is not None:
            self.bag.event(text, now)

    # ------------------------------------------------------------------ inputs
    def on_pose(self, msg: PoseStamped, received_at: float) -> None:
        """A pose message arrived. Older-than-newest messages (reordered by the network) are ignored;
        the pose rules run at once."""
        self.poses_received += 1
        if self.pose is not None and msg.stamp <= self.pose.stamp:
            self.stale_messages += 1
            return
        self.pose = TimedPose(msg, float(received_at))
        self.safety.observe(self.pose)
        if self.bag is not None:
            self.bag.pose(msg, received_at)
        try:
            self.recorder.add_pose(msg.stamp, msg.x, msg.y, msg.yaw)
        except ValueError:
            pass  # a degenerate quaternion; the safety check at the next tick stops the robot
        if not self.done:
            ev = self.safety.check(self.pose, received_at)
            if ev is not None:
                self._stopped(ev, received_at)

    def on_motor_observed(self, motor: Motor, now: float, source: str = "") -> None:
        """A ``Motor`` message seen on ``cmd_vel`` (the node subscribes to it). Recorded; while
        halting, any non-zero command is answered with ``Motor(0, 0)`` at once."""
        if self.bag is not None:
            self.bag.motor(motor, now)
        if not motor.is_zero and self.halting(now):
            self.overrides += 1
            self._port(now, "zero Motor", self.actuator.send_wheels, Motor())

    def request_stop(self, detail: str, now: float) -> None:
        """A stop request (service, topic). Stops at once."""
        if self.done:
            return
        ev = self.safety.request_stop(detail, now)
        if ev is not None:
            self._stopped(ev, now)

    def trip(self, reason: StopReason, detail: str, now: float) -> None:
        """Stop for ``reason`` (a driver's own rule, e.g. ``no_server``)."""
        if self.done:
            return
        ev = self.safety.trip(reason, detail, now)
        if ev is not None:
            self._stopped(ev, now)

    def interrupt(self, detail: str, now: float) -> None:
        """Shutdown (Ctrl-C, node destroyed, simulation limit): stop, keep the record, flag it truncated."""
        if self.done:
            return
        ev = self.safety.trip(StopReason.INTERRUPTED, detail, now)
        if ev is not None:
            self._stopped(ev, now)
        else:  # already stopped by safety and not yet DONE cannot happen; be defensive
            self._finish("interrupted", now)

    def _supervise(self, now: float) -> bool:
        """The start of a tick: False when done, or when the pose rules (``SafetyMonitor.check``) or a stop
        request or trip from a callback stop the agent now; True when the tick may go on."""
        if self.done:
            return False
        ev = self.safety.check(self.pose, now)
        if ev is not None:
            self._stopped(ev, now)
            return False
        if self.safety.stopped:  # tripped in a callback
            self._stopped(self.safety.event, now)
            return False
        return True

    # ------------------------------------------------------------------ the stop guard
    def halting(self, now: float) -> bool:
        """True while a stop is being enforced (until the last goal's end plus the margin)."""
        return self.halt_started is not None and now <= self.halt_until

    def finished(self, now: float) -> bool:
        """Done and no longer halting: a driver keeps calling :meth:`guard` until this is True."""
        return self.done and not self.halting(now)

    def guard(self, now: float) -> None:
        """Call at ``stop_guard_hz``: while halting, publish ``Motor(0, 0)``."""
        if self.halting(now):
            self._port(now, "zero Motor", self.actuator.send_wheels, Motor())
            self.guard_zeros += 1

    # ------------------------------------------------------------------ endings
    def _port(self, now: float, what: str, fn, *args):
        """Call the actuator; a failure (e.g. the ROS context already gone) is logged, never raised, so that
        the stop still finishes the recording."""
        try:
            return fn(*args)
        except Exception as e:
            self._event(now, f"{what} failed: {type(e).__name__}: {e}")
            return None

    def _hold_stop(self, now: float) -> None:
        """Send ``Motor(0, 0)`` and enforce the stop until the running goal's end (the server may keep
        publishing until then) plus ``stop_guard_margin``."""
        self._port(now, "zero Motor", self.actuator.send_wheels, Motor())
        self.halt_started = now
        self.halt_until = max(self.halt_until, self._goal_end, now) + self.config.stop_guard_margin

    def _halt_robot(self, now: float) -> None:
        """Stop the robot now; ends with :meth:`_hold_stop`."""
        raise NotImplementedError

    def _on_stop(self, ev: StopEvent, now: float) -> None:
        """Hook of :meth:`_stopped`: settle the step the stop cut short (before the ending is recorded)."""

    def _stopped(self, ev: StopEvent, now: float) -> None:
        if self.done:
            return
        self._halt_robot(now)
        self.stop_event = ev
        self._event(now, f"stop: {ev.reason.value}: {ev.detail}")
        self._on_stop(ev, now)
        self._finish("interrupted" if ev.reason is StopReason.INTERRUPTED else "stopped", now, halt=False)

    def _finish(self, outcome: str, now: float, halt: bool = True) -> None:
        if halt and not self.done:
            self._halt_robot(now)
        self.phase = self.DONE
        self.outcome = outcome
        self._event(now, f"finished: {outcome}")
        self.recorder.finish(outcome, stop=None if self.stop_event is None else self.stop_event.to_dict(),
                             events=[[float(t), e] for t, e in self.events],
                             poses_received=self.poses_received, out_of_order_poses=self.stale_messages,
                             policy_updates=self.policy_updates, end_time=float(now))
