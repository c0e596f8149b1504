"""The safety state machine: when the robot must stop, and why.

States (:class:`SafetyState`)::

    WAITING_FOR_POSE --first fresh, valid pose--> ARMED --any stop rule--> STOPPED
           |                                                        ^
           +------------------ no pose in startup_timeout ----------+

``STOPPED`` latches: the first :class:`StopEvent` is kept and later ones are ignored, so the
recorded reason is the cause, not a consequence. The rules (:class:`StopReason`):

* ``stale_pose``: the newest pose is older than ``max_pose_age`` (0.5 s by default), measured
  from its header stamp (``use_header_stamp=True``, the physically meaningful age, which needs
  synchronised clocks) or from the time it was received;
* ``no_pose``: no pose at all within ``startup_timeout`` of the start;
* ``off_map``: the pose lies outside the world's grid (or is not finite);
* ``invalid_pose``: the orientation quaternion is degenerate;
* ``constrained_cell``: the pose lies in a cell of a stop constraint (all constraints by
  default), or -- with ``stop_before_constrained`` -- the policy chose a move into one;
* ``stop_request``: someone asked (service, topic, Ctrl-C in a driver);
* ``move_failed`` / ``move_timeout``: the controller reported failure, or no result came in time;
* ``clock_offset``: with ``use_header_stamp``, the header stamps and the receive times of the
  last poses differ by more than ``max_clock_offset`` (the smallest over ``offset_window`` poses):
  the mocap clock and this one are not synchronised, and a stamp-based age would be wrong;
* ``no_server``: the MPC action server did not appear within the node's ``server_timeout``;
* ``settle_timeout``: after a move, no pose taken after its end arrived within ``settle_timeout``;
* ``interrupted``: the process is shutting down;
* ``policy_error``: a continuous policy's actor failed or returned a non-finite twist.

For continuous policies (``continuous.py``), :meth:`SafetyMonitor.check_ahead` applies the
``constrained_cell`` and ``off_map`` rules to the positions predicted from the commanded twist, so
the robot stops before it enters a constrained cell.

The start-up timeout counts from :meth:`SafetyMonitor.start` (the rollout node calls it once the
action server is found), not from the monitor's creation.

The monitor only decides. Whoever owns it (``rollout.RolloutAgent``) zeroes the wheels and
cancels the goal when it trips.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from cirl_rl.model.world import World

from .geometry import pose_to_cell
from .messages import PoseStamped

__all__ = ["SafetyConfig", "SafetyMonitor", "SafetyState", "StopEvent", "StopReason", "TimedPose"]


class SafetyState(str, Enum):
    WAITING_FOR_POSE = "waiting_for_pose"
    ARMED = "armed"
    STOPPED = "stopped"


class StopReason(str, Enum):
    STALE_POSE = "stale_pose"
    NO_POSE = "no_pose"
    OFF_MAP = "off_map"
    INVALID_POSE = "invalid_pose"
    CONSTRAINED_CELL = "constrained_cell"
    STOP_REQUEST = "stop_request"
    MOVE_FAILED = "move_failed"
    MOVE_TIMEOUT = "move_timeout"
    CLOCK_OFFSET = "clock_offset"
    NO_SERVER = "no_server"
    SETTLE_TIMEOUT = "settle_timeout"
    INTERRUPTED = "interrupted"
    POLICY_ERROR = "policy_error"
    NO_WATCHDOG = "no_watchdog"
    WATCHDOG_LOST = "watchdog_lost"
    NOT_ARRIVED = "not_arrived"


@dataclass(frozen=True)
class StopEvent:
    """Why and when the robot was stopped. ``cell`` and ``position`` are the last known ones."""

    reason: StopReason
    detail: str
    time: float
    cell: tuple[int, int] | None = None
    position: tuple[float, float] | None = None

    def to_dict(self) -> dict:
        return {"reason": self.reason.value, "detail": self.detail, "time": float(self.time),
                "cell": None if self.cell is None else list(self.cell),
                "position": None if self.position is None else [float(v) for v in self.position]}


@dataclass(frozen=True)
class TimedPose:
    """A pose message with the time it was received (seconds, same clock as ``now``)."""

    msg: PoseStamped
    received: float

    @property
    def stamp(self) -> float:
        return self.msg.stamp


@dataclass(frozen=True)
class SafetyConfig:
    """Stop rules' parameters.

    Attributes:
        max_pose_age: a pose older than this (s) is stale.
        use_header_stamp: age from the header stamp (True) or from the receive time (False).
        startup_timeout: seconds to wait for the first pose.
        stop_constraints: constraint ids whose cells stop the robot; None: all of the world's.
        stop_before_constrained: refuse a move whose target cell is constrained (stop before it).
        max_future_stamp: a stamp further than this in the future means unsynchronised clocks.
        max_clock_offset: with ``use_header_stamp``, a clock offset (the smallest ``received - stamp``
            over the last ``offset_window`` poses) beyond this (s) stops the robot; below it, stamps
            are corrected by the offset before ages are judged.
        offset_window: poses in the clock-offset estimate (at least 5 are needed to judge).
    """

    max_pose_age: float = 0.5
    use_header_stamp: bool = True
    startup_timeout: float = 5.0
    stop_constraints: tuple[str, ...] | None = None
    stop_before_constrained: bool = True
    max_future_stamp: float = 0.25
    max_clock_offset: float = 0.25
    offset_window: int = 20

    def __post_init__(self):
        if not self.max_pose_age > 0:
            raise ValueError(f"SafetyConfig: max_pose_age must be > 0 s, got {self.max_pose_age}")
        if not self.startup_timeout > 0:
            raise ValueError(f"SafetyConfig: startup_timeout must be > 0 s, got {self.startup_timeout}")


@dataclass
class SafetyMonitor:
    """Applies the stop rules; latches the first :class:`StopEvent`.

    Args:
        world: the world whose grid and constraints define "off the map" and "constrained".
        config: the rules' parameters.
        t_start: the time the monitor starts counting the startup timeout from.
    """

    world: World
    config: SafetyConfig = field(default_factory=SafetyConfig)
    t_start: float | None = 0.0

    def __post_init__(self):
        ids = self.world.constraint_ids
        stop_ids = ids if self.config.stop_constraints is None else tuple(self.config.stop_constraints)
        unknown = sorted(set(stop_ids) - set(ids))
        if unknown:
            raise ValueError(f"SafetyConfig.stop_constraints: {unknown} are not constraints of world "
                             f"{self.world.source}; its constraint ids are {list(ids)}")
        masks = self.world.constraint_masks()
        cols = [ids.index(c) for c in stop_ids]
        self._stop_mask = masks[:, cols].any(-1) if cols else np.zeros(self.world.n_states, dtype=bool)
        self._stop_ids = stop_ids
        self.state = SafetyState.WAITING_FOR_POSE
        self.event: StopEvent | None = None
        self.last_cell: tuple[int, int] | None = None
        self.last_position: tuple[float, float] | None = None
        self._offsets: list[float] = []
        self._offset_stamp: float | None = None

    def start(self, now: float) -> None:
        """Start the start-up timeout at ``now`` (once the robot's servers are there)."""
        if self.t_start is None:
            self.t_start = float(now)

    @property
    def clock_offset(self) -> float | None:
        """Smallest ``received - stamp`` (s) of the last poses: the clock offset plus the smallest
        latency (the fastest message), so jitter does not inflate it; None before 5 poses."""
        if len(self._offsets) < 5:
            return None
        return float(min(self._offsets))

    def pose_time(self, pose: TimedPose) -> float:
        """When the pose was taken, on this computer's clock: its stamp moved by the estimated clock
        offset (``use_header_stamp``), or its receipt time."""
        if not self.config.use_header_stamp:
            return pose.received
        return pose.stamp + (self.clock_offset or 0.0)

    def observe(self, pose: TimedPose) -> None:
        """Add a newly received pose to the clock-offset estimate."""
        if self._offset_stamp is not None and pose.stamp <= self._offset_stamp:
            return
        self._offset_stamp = pose.stamp
        self._offsets.append(pose.received - pose.stamp)
        del self._offsets[:-max(5, int(self.config.offset_window))]

    # ------------------------------------------------------------------ queries
    @property
    def stopped(self) -> bool:
        return self.state is SafetyState.STOPPED

    def is_stop_cell(self, cell: tuple[int, int]) -> bool:
        return bool(self._stop_mask[self.world.state_index(*cell)])

    def constraints_at(self, cell: tuple[int, int]) -> list[str]:
        s = self.world.state_index(*cell)
        return [c for c, m in zip(self.world.constraint_ids, self.world.constraint_masks()[s]) if m]

    def pose_age(self, pose: TimedPose, now: float) -> float:
        return now - self.pose_time(pose)

    # ------------------------------------------------------------------ transitions
    def trip(self, reason: StopReason, detail: str, now: float) -> StopEvent | None:
        """Stop with ``reason`` unless already stopped. Returns the new event, or None if latched."""
        if self.stopped:
            return None
        self.event = StopEvent(reason, detail, float(now), self.last_cell, self.last_position)
        self.state = SafetyState.STOPPED
        return self.event

    def request_stop(self, detail: str, now: float) -> StopEvent | None:
        return self.trip(StopReason.STOP_REQUEST, detail or "stop requested", now)

    def check(self, pose: TimedPose | None, now: float) -> StopEvent | None:
        """Apply the pose rules to the newest pose at time ``now``; returns the event if this call tripped."""
        if self.stopped:
            return None
        cfg = self.config
        started = self.t_start is not None
        if pose is None:
            if started and now - self.t_start > cfg.startup_timeout:
                return self.trip(StopReason.NO_POSE, f"no pose received within {cfg.startup_timeout:g} s of the start",
                                 now)
            return None
        m = pose.msg
        if not (math.isfinite(m.x) and math.isfinite(m.y)):
            return self.trip(StopReason.OFF_MAP, f"pose ({m.x}, {m.y}) is not finite", now)
        try:
            _ = m.yaw
        except ValueError as e:
            return self.trip(StopReason.INVALID_POSE, str(e), now)
        age = self.pose_age(pose, now)
        off = self.clock_offset if cfg.use_header_stamp else None
        if off is not None and abs(off) > cfg.max_clock_offset:
            return self.trip(StopReason.CLOCK_OFFSET,
                             f"pose header stamps are {abs(off):.3f} s {'behind' if off > 0 else 'ahead of'} this "
                             f"computer's clock (estimated from the last {len(self._offsets)} poses, limit "
                             f"{cfg.max_clock_offset:g} s): synchronise the mocap PC and this one (chrony), or set "
                             f"use_header_stamp:=false to judge staleness on receipt time", now)
        if age < -cfg.max_future_stamp:
            return self.trip(StopReason.STALE_POSE, f"pose stamp is {-age:.3f} s in the future: the mocap and "
                             f"rollout clocks are not synchronised (sync them, or set use_header_stamp=False)", now)
        cell = pose_to_cell(self.world, m.x, m.y)
        self.last_position = (m.x, m.y)
        if cell is None:
            x0, x1, y0, y1 = self.world.bounds
            return self.trip(StopReason.OFF_MAP, f"pose ({m.x:.3f}, {m.y:.3f}) m is off the map "
                             f"x in [{x0:g}, {x1:g}], y in [{y0:g}, {y1:g}]", now)
        self.last_cell = cell
        if self.is_stop_cell(cell):
            return self.trip(StopReason.CONSTRAINED_CELL, f"robot entered cell {cell} of constraint(s) "
                             f"{[c for c in self.constraints_at(cell) if c in self._stop_ids]}", now)
        if age > cfg.max_pose_age:
            if self.state is SafetyState.WAITING_FOR_POSE and (not started or now - self.t_start <= cfg.startup_timeout):
                return None  # an old pose before the start is not a stop; wait for a fresh one
            return self.trip(StopReason.STALE_POSE, f"newest pose is {age:.3f} s old (limit {cfg.max_pose_age:g} s)",
                             now)
        if self.state is SafetyState.WAITING_FOR_POSE:
            self.state = SafetyState.ARMED
        return None

    def check_target(self, cell: tuple[int, int], now: float) -> StopEvent | None:
        """Before a move: stop if ``stop_before_constrained`` and the target cell is a stop cell."""
        if self.config.stop_before_constrained and self.is_stop_cell(cell):
            return self.trip(StopReason.CONSTRAINED_CELL, f"policy chose a move into cell {cell} of constraint(s) "
                             f"{[c for c in self.constraints_at(cell) if c in self._stop_ids]}; stopped before it",
                             now)
        return None

    def check_ahead(self, points, now: float, what: str = "the commanded twist") -> StopEvent | None:
        """Before a continuous command: stop if a predicted position ``(x, y)`` of ``points`` lies off the map or,
        with ``stop_before_constrained``, in a stop cell (the robot is stopped before it gets there)."""
        if self.stopped:
            return None
        hit = self.blocked(points)
        if hit is None:
            return None
        reason, cell, x, y = hit
        if reason is StopReason.OFF_MAP:
            return self.trip(reason, f"{what} would leave the map at ({x:.3f}, {y:.3f}) m; stopped before it", now)
        return self.trip(reason, f"{what} would enter cell {cell} of constraint(s) "
                         f"{[c for c in self.constraints_at(cell) if c in self._stop_ids]} at "
                         f"({x:.3f}, {y:.3f}) m; stopped before it", now)

    def blocked(self, points) -> tuple[StopReason, tuple[int, int] | None, float, float] | None:
        """The first point ``(x, y)`` of ``points`` that :meth:`check_ahead` would stop for, as ``(reason, cell, x,
        y)`` (``cell`` None off the map), or None; it changes nothing (the shield asks it before it slows a twist)."""
        for x, y in points:
            cell = pose_to_cell(self.world, x, y)
            if cell is None:
                return StopReason.OFF_MAP, None, x, y
            if self.config.stop_before_constrained and self.is_stop_cell(cell):
                return StopReason.CONSTRAINED_CELL, cell, x, y
        return None
