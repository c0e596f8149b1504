"""Poses and cells: pose -> cell, cell -> waypoint, and the one-cell move of the MPC.

The world frame is the motion-capture frame (metres, x and y on the floor, yaw about z). A
:class:`~cirl_rl.model.world.World` maps it to cells; this module adds headings and the move pattern
of ``robot/config/lab_interface.json``::

    path = [current pose at t=0,
            same position facing the next cell at t=0.5,
            next cell centre with that heading at t=2.0]

"Facing the next cell" is the heading from the robot's *measured* position to the next cell's
centre, so a robot that drifted off a cell centre drives back onto the grid with every move.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cirl_rl.model.world import World

from .messages import ControlGoal, Pose2D

__all__ = [
    "MoveTiming",
    "angle_diff",
    "cell_to_waypoint",
    "heading_to",
    "one_cell_move",
    "pose_to_cell",
    "pose_to_state",
    "reference_at",
    "target_cell",
    "wrap_angle",
]


def wrap_angle(a: float) -> float:
    """Angle in ``(-pi, pi]``."""
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def angle_diff(a: float, b: float) -> float:
    """Signed shortest rotation from ``b`` to ``a``, in ``(-pi, pi]``."""
    return wrap_angle(a - b)


def pose_to_cell(world: World, x: float, y: float) -> tuple[int, int] | None:
    """The cell ``(i, j)`` containing the world-frame position, or None when it is off the map."""
    if not (math.isfinite(x) and math.isfinite(y)):
        return None
    return world.metres_to_cell(x, y)


def pose_to_state(world: World, x: float, y: float) -> int | None:
    c = pose_to_cell(world, x, y)
    return None if c is None else world.state_index(*c)


def cell_to_waypoint(world: World, cell: tuple[int, int], theta: float = 0.0) -> Pose2D:
    """The centre of ``cell`` as a ``Pose2D`` waypoint with heading ``theta``."""
    x, y = world.cell_to_metres(*cell)
    return Pose2D(float(x), float(y), float(wrap_angle(theta)))


def target_cell(world: World, cell: tuple[int, int], action: int) -> tuple[int, int] | None:
    """The cell that ``action`` moves to from ``cell``; None when the move leaves the grid.

    (The CMDP makes such a move a stay, ``World.move``; on the robot it is not driven at all.)
    """
    dx, dy = (int(v) for v in world.actions[int(action)])
    i, j = cell[0] + dx, cell[1] + dy
    if 0 <= i < world.shape[0] and 0 <= j < world.shape[1]:
        return (i, j)
    return None


def heading_to(x: float, y: float, tx: float, ty: float, default: float) -> float:
    """Heading from ``(x, y)`` to ``(tx, ty)``; ``default`` when they coincide."""
    dx, dy = tx - x, ty - y
    if math.hypot(dx, dy) < 1e-9:
        return wrap_angle(default)
    return math.atan2(dy, dx)


@dataclass(frozen=True)
class MoveTiming:
    """Times of the one-cell move (seconds from the goal's start): turn by ``t_turn``, arrive by ``t_arrive``."""

    t_turn: float = 0.5
    t_arrive: float = 2.0

    def __post_init__(self):
        if not (0.0 < self.t_turn < self.t_arrive):
            raise ValueError(f"MoveTiming: need 0 < t_turn < t_arrive, got t_turn={self.t_turn}, "
                             f"t_arrive={self.t_arrive}")


CRUISE_FRACTION = 0.7  # of the top speed left above the dead zones: what the trackers hold in a move


def check_move_drivable(world: World, timing: MoveTiming, input_limit: float, speed_per_input: float,
                        deadzone: float, where: str = "") -> float:
    """Refuse a world whose longest one-cell move cannot be driven in ``t_arrive - t_turn``.

    The move needs ``step / (t_arrive - t_turn)`` m/s, with ``step`` the longest action's length in metres;
    the robot holds about ``CRUISE_FRACTION * (input_limit - deadzone) * speed_per_input``. Returns the
    speed needed. Raises ValueError naming the keys to change (a move that cannot arrive would be recorded
    as whatever cell the robot ends in).
    """
    step = max(math.hypot(dx, dy) for dx, dy in world.actions) * world.gridsize
    window = timing.t_arrive - timing.t_turn
    need = step / window
    cruise = CRUISE_FRACTION * max(0.0, input_limit - deadzone) * speed_per_input
    if need > cruise:
        raise ValueError(f"{where}world {world.source}: a one-cell move of {step:g} m (gridsize {world.gridsize:g}) "
                         f"in t_arrive - t_turn = {window:g} s needs {need:.2f} m/s; the robot holds about "
                         f"{cruise:.2f} m/s at input limit {input_limit:g}. Raise t_arrive to at least "
                         f"{timing.t_turn + step / cruise:.2f} s (-p t_arrive:=...), or use a world with smaller cells")
    return need


def one_cell_move(world: World, x: float, y: float, yaw: float, cell: tuple[int, int],
                  timing: MoveTiming = MoveTiming()) -> ControlGoal:
    """The MPC goal that moves the robot from its pose to the centre of ``cell``.

    Returns ``ControlGoal(path=[(x, y, yaw), (x, y, h), (cx, cy, h)], timestamps=[0, t_turn, t_arrive])``
    with ``h`` the heading from ``(x, y)`` to the cell centre ``(cx, cy)``.
    """
    cx, cy = world.cell_to_metres(*cell)
    h = heading_to(x, y, cx, cy, default=yaw)
    path = (Pose2D(float(x), float(y), float(wrap_angle(yaw))), Pose2D(float(x), float(y), float(h)),
            Pose2D(float(cx), float(cy), float(h)))
    return ControlGoal(path=path, timestamps=(0.0, float(timing.t_turn), float(timing.t_arrive)))


def reference_at(goal: ControlGoal, t: float) -> tuple[Pose2D, float, float]:
    """The reference of a goal at time ``t`` (s from goal start), and its feed-forward velocities.

    Between waypoints the position is linear in time and the heading turns along the shortest arc.
    Before the first timestamp the first waypoint holds, after the last the last one.

    Returns:
        ``(pose, v, omega)``: the reference pose, its forward speed along the heading (m/s) and its
        turn rate (rad/s).
    """
    ts = goal.timestamps
    path = goal.path
    if t <= ts[0]:
        return path[0], 0.0, 0.0
    if t >= ts[-1]:
        return path[-1], 0.0, 0.0
    k = int(np.searchsorted(np.asarray(ts), t, side="right")) - 1
    k = min(max(k, 0), len(ts) - 2)
    a, b = path[k], path[k + 1]
    dt = ts[k + 1] - ts[k]
    if dt <= 0.0:
        return b, 0.0, 0.0
    u = (t - ts[k]) / dt
    dth = angle_diff(b.theta, a.theta)
    theta = wrap_angle(a.theta + u * dth)
    x = a.x + u * (b.x - a.x)
    y = a.y + u * (b.y - a.y)
    vx, vy = (b.x - a.x) / dt, (b.y - a.y) / dt
    v = vx * math.cos(theta) + vy * math.sin(theta)
    return Pose2D(x, y, theta), v, dth / dt
