"""The simulated Jetbot and its motion capture: a differential drive with wheel noise, a lossy pose link, simulated time.

* :class:`SimJetbot` integrates a differential drive (exact arcs) from the normalised wheel inputs
  of a ``Motor`` message. Each wheel's speed is ``input * speed_per_input * gain * (1 + e) + n``
  with a fixed per-wheel ``gain`` (mismatched motors) and fresh noise ``e``, ``n`` every control
  period; a watchdog zeroes the wheels when no command came for ``watchdog`` seconds, as a motor
  driver does.
* :class:`PoseLink` is the motion-capture topic: it drops a fraction of the messages and delays
  the others by a uniform jitter (so they may arrive out of order).
* :class:`SimClock` is simulated time: tests run fast and deterministic, no wall-clock sleeps.

The lab around it (the MPC server, the ``Motor`` topic) is ``sim_lab.py``; the loops that run it all are
``sim.py``.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .controller import LAB_DEADZONES, LAB_F_COEFS, RobotParams, deadzone
from .geometry import wrap_angle
from .messages import Motor, PoseStamped

__all__ = ["PoseLink", "SimClock", "SimJetbot", "WheelNoise"]


class SimClock:
    """Simulated time in seconds."""

    def __init__(self, t0: float = 0.0):
        self.t = float(t0)

    def now(self) -> float:
        return self.t

    def advance(self, dt: float) -> float:
        self.t += dt
        return self.t


@dataclass(frozen=True)
class WheelNoise:
    """Wheel noise: fixed gains per wheel (relative to ``RobotParams.speed_per_input``), relative noise
    per period, additive noise (m/s), and the wheels' dead zones ``(right +, left +, right -, left -)``."""

    gain_right: float = 1.03
    gain_left: float = 0.97
    relative_std: float = 0.05
    additive_std: float = 0.005
    deadzones: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    @classmethod
    def none(cls) -> WheelNoise:
        return cls(1.0, 1.0, 0.0, 0.0)

    @classmethod
    def lab(cls, relative_std: float = 0.05, additive_std: float = 0.005) -> WheelNoise:
        """The identified wheels: gains ``f_right / f_mean``, ``f_left / f_mean`` and the identified dead zones."""
        mean = sum(LAB_F_COEFS) / 2.0
        return cls(LAB_F_COEFS[0] / mean, LAB_F_COEFS[1] / mean, relative_std, additive_std, LAB_DEADZONES)


class SimJetbot:
    """Differential-drive robot driven by ``Motor`` commands.

    Args:
        x, y, yaw: initial pose (m, m, rad).
        params: robot geometry, input limit, rate.
        noise: wheel noise and dead zones.
        rng: random generator (seeded by the caller for determinism).
        watchdog: seconds without a command after which the wheels stop; None: never (the lab's
            motor node keeps the last command forever).
    """

    def __init__(self, x: float, y: float, yaw: float = 0.0, params: RobotParams = RobotParams(),
                 noise: WheelNoise = WheelNoise(), rng: np.random.Generator | None = None,
                 watchdog: float | None = 0.5, t0: float = 0.0):
        self.t = float(t0)
        self.x, self.y, self.yaw = float(x), float(y), float(wrap_angle(yaw))
        self.params, self.noise = params, noise
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.watchdog = watchdog
        self.motor = Motor()
        self.last_command = -math.inf
        self._wheel_speeds = (0.0, 0.0)
        self._next_noise = -math.inf
        self.n_commands = 0

    def command(self, motor: Motor, now: float) -> None:
        """Apply a wheel command; inputs are clipped to ``[-1, 1]`` like the motor driver does."""
        self.motor = Motor(float(np.clip(motor.right, -1.0, 1.0)), float(np.clip(motor.left, -1.0, 1.0)))
        self.last_command = float(now)
        self.n_commands += 1
        self._next_noise = -math.inf  # a new command gets fresh noise at once

    def _speeds(self, now: float) -> tuple[float, float]:
        if self.watchdog is not None and now - self.last_command > self.watchdog:
            return 0.0, 0.0
        if now >= self._next_noise:
            k, n = self.params.speed_per_input, self.noise
            er, el = self.rng.normal(0.0, 1.0, 2) if (n.relative_std or n.additive_std) else (0.0, 0.0)
            ar, al = self.rng.normal(0.0, 1.0, 2) if n.additive_std else (0.0, 0.0)
            dz_rp, dz_lp, dz_rn, dz_ln = n.deadzones
            ur, ul = deadzone(self.motor.right, dz_rp, dz_rn), deadzone(self.motor.left, dz_lp, dz_ln)
            vr = ur * k * n.gain_right * (1.0 + n.relative_std * er) + (n.additive_std * ar if ur else 0.0)
            vl = ul * k * n.gain_left * (1.0 + n.relative_std * el) + (n.additive_std * al if ul else 0.0)
            self._wheel_speeds = (vr, vl)
            self._next_noise = now + 1.0 / self.params.rate_hz
        return self._wheel_speeds

    def step(self, dt: float, now: float) -> None:
        """Integrate ``dt`` seconds from time ``now`` (exact arc for constant wheel speeds)."""
        vr, vl = self._speeds(now)
        v = (vr + vl) / 2.0
        w = (vr - vl) / self.params.wheel_base
        if abs(w) < 1e-9:
            self.x += v * dt * math.cos(self.yaw)
            self.y += v * dt * math.sin(self.yaw)
        else:
            r = v / w
            th2 = self.yaw + w * dt
            self.x += r * (math.sin(th2) - math.sin(self.yaw))
            self.y -= r * (math.cos(th2) - math.cos(self.yaw))
            self.yaw = th2
        self.yaw = wrap_angle(self.yaw)

    def advance_to(self, t: float) -> None:
        """Integrate from the robot's own time to ``t``, exactly across noise refreshes and the watchdog."""
        while self.t < t - 1e-12:
            self._speeds(self.t)
            end = min(t, self._next_noise if self._next_noise > self.t else t)
            if self.watchdog is not None and self.last_command + self.watchdog > self.t:
                end = min(end, self.last_command + self.watchdog + 1e-9)
            self.step(end - self.t, self.t)
            self.t = end

    def pose_message(self, now: float) -> PoseStamped:
        return PoseStamped.from_xy_yaw(self.x, self.y, self.yaw, now)


class PoseLink:
    """A lossy, jittery topic: each message is dropped with ``drop`` probability, else delayed U(0, jitter)."""

    def __init__(self, drop: float = 0.0, jitter: float = 0.0, rng: np.random.Generator | None = None):
        if not 0.0 <= drop < 1.0:
            raise ValueError(f"PoseLink: drop must be in [0, 1), got {drop}")
        if jitter < 0.0:
            raise ValueError(f"PoseLink: jitter must be >= 0 s, got {jitter}")
        self.drop, self.jitter = drop, jitter
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._queue: list[tuple[float, int, Any]] = []
        self._n = 0
        self.sent = self.dropped = self.delivered = 0

    def send(self, msg: Any, now: float) -> None:
        self.sent += 1
        if self.drop and self.rng.random() < self.drop:
            self.dropped += 1
            return
        delay = self.rng.uniform(0.0, self.jitter) if self.jitter else 0.0
        heapq.heappush(self._queue, (now + delay, self._n, msg))
        self._n += 1

    def deliver(self, now: float) -> list[Any]:
        out = []
        while self._queue and self._queue[0][0] <= now + 1e-12:
            out.append(heapq.heappop(self._queue)[2])
        self.delivered += len(out)
        return out
