"""Differential-drive kinematics and the tracking controller that stands in for the MPC.

The Jetbot (``robot/config/lab_interface.json``, ``robot``) has a wheel base of 0.1016 m,
wheels of 0.060325 m diameter, normalised wheel inputs in ``[-1, 1]`` limited to 0.6 in use,
and a controller rate of 10 Hz. The map from a normalised input to a wheel speed is the lab's
identification (``identified`` in the same file, from the lab stack's
``config/params_identification.yaml``): rim speed ``= f * d / 2 * input`` with ``f`` = 40.64
(right) and 40.44 (left), i.e. about 1.22 m/s at input 1, and dead zones of about 0.1 below which
a wheel does not turn. :class:`RobotParams` defaults to the mean gain
(:attr:`RobotParams.max_wheel_rps` = ``f / 2 pi`` = 6.45 rev/s) and to those dead zones; the
simulator's earlier assumption, 3.3 rev/s and no dead zone, is :meth:`RobotParams.assumed`.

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

__all__ = ["LAB_DEADZONES", "LAB_F_COEFS", "RobotParams", "TrackingController", "TrackingGains", "deadzone",
           "spin_wheels", "twist_from_wheels", "wheels_from_twist"]


LAB_F_COEFS = (40.63955132219712, 40.44475559695126)  # right, left: rim speed = f * d / 2 * input
LAB_DEADZONES = (0.100, 0.090, -0.110, -0.140)       # right +, left +, right -, left -
LAB_MAX_WHEEL_RPS = sum(LAB_F_COEFS) / 2.0 / (2.0 * math.pi)
LAB_MPC_INPUT_LIMIT = 0.6  # the lab MPC bounds its wheel inputs at 0.6 (sycabot_control/MPC.py)


@dataclass(frozen=True)
class RobotParams:
    """Jetbot geometry, limits and wheel calibration (the lab's identified values by default).

    Attributes:
        max_wheel_rps: wheel revolutions per second at input 1 (``f / 2 pi``).
        deadzones: ``(right +, left +, right -, left -)`` inputs below which a wheel does not turn;
            :func:`wheels_from_twist` adds them to non-zero commands (dead-zone compensation).
    """

    wheel_base: float = 0.1016
    wheel_diameter: float = 0.060325
    input_limit: float = 0.6
    max_wheel_rps: float = LAB_MAX_WHEEL_RPS
    rate_hz: float = 10.0
    deadzones: tuple[float, float, float, float] = LAB_DEADZONES

    @classmethod
    def assumed(cls, **overrides) -> RobotParams:
        """The simulator's earlier, unidentified calibration: 3.3 rev/s at input 1, no dead zone."""
        return cls(**{"max_wheel_rps": 3.3, "deadzones": (0.0, 0.0, 0.0, 0.0), **overrides})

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
        ident = data.get("identified")
        if ident:
            kw.update(max_wheel_rps=sum(ident["f_coefs"]) / 2.0 / (2.0 * math.pi),
                      deadzones=tuple(float(v) for v in ident["deadzones"]))
        kw.update(overrides)
        return cls(**kw)


def deadzone(u: float, pos: float, neg: float) -> float:
    """The input a wheel acts on: 0 inside its dead zone ``(neg, pos)``, else ``u`` (the identified model)."""
    return 0.0 if neg < u < pos else u


def _lift(u: float, pos: float, neg: float) -> float:
    if 0.25 * pos < u < pos:
        return pos
    if neg < u < 0.25 * neg:
        return neg
    return u


def wheels_from_twist(v: float, omega: float, params: RobotParams) -> Motor:
    """Forward speed (m/s) and turn rate (rad/s) -> normalised wheel inputs, within ``input_limit``."""
    half = params.wheel_base / 2.0
    ur = (v + omega * half) / params.speed_per_input
    ul = (v - omega * half) / params.speed_per_input
    dz_rp, dz_lp, dz_rn, dz_ln = params.deadzones
    # dead-zone compensation: a wheel asked to turn gets at least its dead zone, so it does turn;
    # requests below a quarter of it stay as they are (no chatter around zero)
    ur = _lift(ur, dz_rp, dz_rn)
    ul = _lift(ul, dz_lp, dz_ln)
    m = max(abs(ur), abs(ul))
    if m > params.input_limit:
        ur, ul = ur * params.input_limit / m, ul * params.input_limit / m
    return Motor(right=float(ur), left=float(ul))


def spin_wheels(omega: float, params: RobotParams) -> Motor:
    """A turn on the spot at about ``omega`` (rad/s) that the wheels really make: equal and opposite inputs, so
    :func:`twist_from_wheels` gives ``v = 0``. ``wheels_from_twist(0, omega)`` lifts each wheel to its own dead zone,
    and with the lab's unequal ones (right +0.10, left -0.14) a slow turn pivots about one wheel and creeps at
    -0.02 m/s, which the supervisor's look-ahead (plus its margin) may stop next to a wall. Here both inputs are at
    least the larger dead zone of the direction they turn in, however slow the request (a request below a quarter of
    it, which ``wheels_from_twist`` leaves in the dead zone, would not turn the robot at all, and the shield's robot
    would wait for good), and within ``input_limit``; ``omega = 0`` stays 0. The stop shield's last resort on the
    robot, so it turns faster than asked (at least 2.6-3.4 rad/s with the lab's dead zones) and then re-decides."""
    u = omega * (params.wheel_base / 2.0) / params.speed_per_input        # the right wheel's input; the left's is -u
    dz_rp, dz_lp, dz_rn, dz_ln = params.deadzones
    need = max(dz_rp, -dz_ln) if u > 0 else max(-dz_rn, dz_lp)           # right forward + left back, or the reverse
    a = math.copysign(min(max(abs(u), need), params.input_limit), u) if u != 0.0 else 0.0
    return Motor(right=float(a), left=float(-a))


def twist_from_wheels(motor: Motor, params: RobotParams) -> tuple[float, float]:
    """Normalised wheel inputs -> ``(v, omega)`` of an ideal differential drive (dead zones removed)."""
    dz_rp, dz_lp, dz_rn, dz_ln = params.deadzones

    vr = deadzone(motor.right, dz_rp, dz_rn) * params.speed_per_input
    vl = deadzone(motor.left, dz_lp, dz_ln) * params.speed_per_input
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
