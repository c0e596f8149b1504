"""Differential-drive kinematics and the tracking controller that stands in for the MPC.

The Jetbot (``shared/data/sycamore_lab_maze.json``, ``robot``) has a wheel base of 0.1016 m,
wheels of 0.060325 m diameter, normalised wheel inputs in ``[-1, 1]`` limited to 0.6 in use,
and a controller rate of 10 Hz. The map from a normalised input to a wheel speed is a motor
calibration the file does not give; :attr:`RobotParams.max_wheel_rps` (wheel revolutions per
second at input 1, 3.3 by default, i.e. about 0.63 m/s of wheel rim speed) stands in for it.

The controller tracks the time-parametrised reference of a :class:`ControlGoal`
(:func:`~cirl_rl_robot.geometry.reference_at`) with the Kanayama law (Kanayama et al., "A stable
tracking control method for an autonomous mobile robot", ICRA 1990), written in the robot frame::

    e_x =  cos(th) (x_r - x) + sin(th) (y_r - y)
    e_y = -sin(th) (x_r - x) + cos(th) (y_r - y)
    e_th = wrap(th_r - th)
    v     = v_r cos(e_th) + k_x e_x
    omega = omega_r + v_r (k_y e_y + k_th sin(e_th)) + k_turn e_th

(the last term keeps the heading locked during the on-the-spot turn, where ``v_r = 0``), then
maps ``(v, omega)`` to the two wheels and scales both down together when one would exceed the
input limit, so the curvature is kept.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from .geometry import angle_diff, reference_at, wrap_angle
from .messages import ControlGoal, Motor, Pose2D

__all__ = ["RobotParams", "TrackingController", "TrackingGains", "twist_from_wheels", "wheels_from_twist"]


@dataclass(frozen=True)
class RobotParams:
    """Jetbot geometry and limits. :meth:`from_lab_file` reads them from the lab's data file."""

    wheel_base: float = 0.1016
    wheel_diameter: float = 0.060325
    input_limit: float = 0.6
    max_wheel_rps: float = 3.3
    rate_hz: float = 10.0

    @property
    def speed_per_input(self) -> float:
        """Wheel rim speed (m/s) for a normalised input of 1."""
        return math.pi * self.wheel_diameter * self.max_wheel_rps

    @classmethod
    def from_lab_file(cls, path: str | Path, **overrides) -> RobotParams:
        data = json.loads(Path(path).read_text())
        r = data.get("robot", {})
        kw = dict(wheel_base=r.get("wheel_base_m", cls.wheel_base),
                  wheel_diameter=r.get("wheel_diameter_m", cls.wheel_diameter),
                  input_limit=r.get("wheel_input_limit", cls.input_limit),
                  rate_hz=r.get("controller_rate_hz", cls.rate_hz))
        kw.update(overrides)
        return cls(**kw)


def wheels_from_twist(v: float, omega: float, params: RobotParams) -> Motor:
    """Forward speed (m/s) and turn rate (rad/s) -> normalised wheel inputs, within ``input_limit``."""
    half = params.wheel_base / 2.0
    ur = (v + omega * half) / params.speed_per_input
    ul = (v - omega * half) / params.speed_per_input
    m = max(abs(ur), abs(ul))
    if m > params.input_limit:
        ur, ul = ur * params.input_limit / m, ul * params.input_limit / m
    return Motor(right=float(ur), left=float(ul))


def twist_from_wheels(motor: Motor, params: RobotParams) -> tuple[float, float]:
    """Normalised wheel inputs -> ``(v, omega)`` of an ideal differential drive."""
    vr, vl = motor.right * params.speed_per_input, motor.left * params.speed_per_input
    return (vr + vl) / 2.0, (vr - vl) / params.wheel_base


@dataclass(frozen=True)
class TrackingGains:
    k_x: float = 3.0
    k_y: float = 60.0
    k_th: float = 6.0
    k_turn: float = 6.0


class TrackingController:
    """Tracks a :class:`ControlGoal` and says when the move is over.

    Call :meth:`start` with the goal, then :meth:`update` at the controller rate with the newest
    measured pose. The move *succeeds* once ``t >= t_arrive`` and the robot is within ``pos_tol``
    of the last waypoint; it *fails* if that has not happened ``settle_timeout`` seconds after
    ``t_arrive`` and the robot is still further than ``fail_tol`` (it succeeds then if closer).

    Args:
        params: robot geometry and limits.
        gains: control gains.
        pos_tol, fail_tol: metres.
        settle_timeout: seconds after the last timestamp.
        predict: extrapolate the measured pose to ``now`` with the last command (latency of the
            pose stream, e.g. 100 ms of jitter).
    """

    def __init__(self, params: RobotParams = RobotParams(), gains: TrackingGains = TrackingGains(),
                 pos_tol: float = 0.02, fail_tol: float = 0.06, settle_timeout: float = 1.5, predict: bool = True):
        self.params, self.gains = params, gains
        self.pos_tol, self.fail_tol, self.settle_timeout, self.predict = pos_tol, fail_tol, settle_timeout, predict
        self.goal: ControlGoal | None = None
        self.t0 = 0.0
        self.status = "idle"  # idle | running | succeeded | failed | cancelled
        self.last_motor = Motor()
        self.last_reference: Pose2D | None = None
        self.error = float("nan")

    @property
    def active(self) -> bool:
        return self.status == "running"

    def start(self, goal: ControlGoal, now: float) -> None:
        self.goal, self.t0, self.status = goal, float(now), "running"
        self.last_motor = Motor()

    def cancel(self) -> None:
        if self.status == "running":
            self.status = "cancelled"
        self.last_motor = Motor()

    def _predict(self, x: float, y: float, th: float, dt: float) -> tuple[float, float, float]:
        if not self.predict or dt <= 0.0:
            return x, y, th
        dt = min(dt, 0.3)
        v, w = twist_from_wheels(self.last_motor, self.params)
        th_mid = th + 0.5 * w * dt
        return x + v * dt * math.cos(th_mid), y + v * dt * math.sin(th_mid), wrap_angle(th + w * dt)

    def update(self, x: float, y: float, yaw: float, now: float, stamp: float | None = None) -> Motor:
        """Wheel command for the pose ``(x, y, yaw)`` measured at ``stamp`` (default ``now``)."""
        if self.status != "running" or self.goal is None:
            self.last_motor = Motor()
            return self.last_motor
        x, y, yaw = self._predict(x, y, yaw, now - (now if stamp is None else stamp))
        t = now - self.t0
        ref, v_r, w_r = reference_at(self.goal, t)
        self.last_reference = ref
        end = self.goal.path[-1]
        self.error = math.hypot(end.x - x, end.y - y)
        t_end = self.goal.duration
        if t >= t_end and self.error <= self.pos_tol:
            self.status = "succeeded"
        elif t >= t_end + self.settle_timeout:
            self.status = "succeeded" if self.error <= self.fail_tol else "failed"
        if self.status != "running":
            self.last_motor = Motor()
            return self.last_motor
        g = self.gains
        dx, dy = ref.x - x, ref.y - y
        c, s = math.cos(yaw), math.sin(yaw)
        e_x, e_y = c * dx + s * dy, -s * dx + c * dy
        e_th = angle_diff(ref.theta, yaw)
        v = v_r * math.cos(e_th) + g.k_x * e_x
        w = w_r + v_r * (g.k_y * e_y + g.k_th * math.sin(e_th)) + g.k_turn * e_th
        if t >= t_end:  # final approach: creep onto the point, never spin on a lateral error
            v = g.k_x * e_x
            w = g.k_turn * e_th
        self.last_motor = wheels_from_twist(v, w, self.params)
        return self.last_motor
