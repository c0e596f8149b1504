"""The Jetbot-side watchdog: the wheels stop when the PC side goes silent, whatever the reason.

The lab's motor node keeps its last ``Motor`` command forever (``robot/config/lab_interface.json``), so
a rollout node killed with ``kill -9``, a frozen PC or a dropped WiFi link leaves the robot driving.
:class:`WheelWatchdog` runs *on the Jetbot*, beside the motor node, between the PC's commands and the
motor topic:

* the PC's rollout node publishes a heartbeat ``"drive <session>"`` (or ``"halt <session>"`` once it
  stops) at ``heartbeat_hz`` on ``/SycaBot_W{id}/cirl_heartbeat``, and in ``wheels`` mode its wheel
  commands on ``/SycaBot_W{id}/cirl_wheels``;
* while the heartbeat is fresh and says ``drive``, the watchdog relays the PC's wheel commands to
  ``/SycaBot_W{id}/cmd_vel`` (state ``drive``);
* ``timeout`` seconds without a heartbeat, or a ``halt``, puts it in state ``guard``: ``Motor(0, 0)`` at
  once, again at ``guard_hz``, and in answer to every non-zero command it sees on ``cmd_vel`` (the lab's
  MPC runs its goal to the last timestamp and rejects cancels). The answer is local to the Jetbot, so
  WiFi latency does not open a window for the MPC's commands;
* the guard lets go ``hold`` seconds after the last non-zero command it answered (the MPC's goal is
  over); the session stays latched: a session that went silent is never relayed again, only a new
  session (a new rollout node) arms the watchdog again;
* it publishes its own heartbeat ``"<state> <session>"`` on ``/SycaBot_W{id}/cirl_watchdog`` at
  ``heartbeat_hz``: the rollout node refuses ``wheels`` mode unless it hears it
  (``allow_no_watchdog:=true`` overrides, with a warning).

Nothing here imports rclpy: ``watchdog_node.py`` wraps it for ROS 2, the lab-graph tests and the unit
tests drive it directly with their own clocks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from .messages import Motor

__all__ = ["WatchdogConfig", "WheelWatchdog", "heartbeat_text", "parse_heartbeat"]

STATES = ("idle", "drive", "guard")


@dataclass(frozen=True)
class WatchdogConfig:
    """Attributes:
        timeout: seconds without a PC heartbeat before the wheels are zeroed (the target is 0.3 s from
            the last message to the zero; the check runs at ``guard_hz``).
        guard_hz: rate of the zero commands while guarding, and of the silence check.
        hold: seconds the guard goes on after the last non-zero command it answered.
        heartbeat_hz: rate of the watchdog's own heartbeat.
    """

    timeout: float = 0.2
    guard_hz: float = 100.0
    hold: float = 1.0
    heartbeat_hz: float = 10.0

    def __post_init__(self):
        for name in ("timeout", "guard_hz", "hold", "heartbeat_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0):
                raise ValueError(f"WatchdogConfig: {name} must be > 0, got {v!r}")
        if self.timeout + 1.0 / self.guard_hz > 0.3:
            raise ValueError(f"WatchdogConfig: timeout {self.timeout:g} s + one guard period "
                             f"{1.0 / self.guard_hz:g} s exceeds 0.3 s; lower timeout or raise guard_hz")


def heartbeat_text(state: str, session: str) -> str:
    return f"{state} {session}"


def parse_heartbeat(text: str) -> tuple[str, str] | None:
    """``"drive 1234"`` -> ``("drive", "1234")``; None for anything else."""
    parts = str(text).split()
    if len(parts) != 2 or parts[0] not in ("drive", "halt", *STATES):
        return None
    return parts[0], parts[1]


class WheelWatchdog:
    """The watchdog's logic. See the module docstring.

    Args:
        send: ``send(motor)`` publishes on the motor topic.
        config: timing.
        log: ``log(text)`` for state changes.
    """

    def __init__(self, send: Callable[[Motor], None], config: WatchdogConfig = WatchdogConfig(),
                 log: Callable[[str], None] = lambda text: None):
        self.send, self.config, self.log = send, config, log
        self.state = "idle"
        self.session: str | None = None
        self.latched: set[str] = set()
        self.last_beat = -float("inf")
        self.guard_since: float | None = None
        self.last_override = -float("inf")
        self._next_zero = -float("inf")
        self.relayed = self.zeros = self.overrides = 0
        self.reasons: list[tuple[float, str]] = []

    # ------------------------------------------------------------------ inputs
    def on_heartbeat(self, text: str, now: float) -> None:
        hb = parse_heartbeat(text)
        if hb is None:
            return
        state, session = hb
        if session in self.latched:
            return  # a session that went silent or halted is never relayed again
        if state == "halt":
            if self.state == "drive" and session == self.session:
                self._guard(f"the rollout node halted (session {session})", now)
            return
        if state != "drive":
            return
        if self.state == "guard":
            return  # the guard of the previous session finishes first
        if self.state == "idle" or session != self.session:
            self.session = session
            self.log(f"armed by session {session}")
        self.state = "drive"
        self.last_beat = float(now)

    def on_pc_wheels(self, motor: Motor, now: float) -> None:
        """A wheel command of the PC (``cirl_wheels``): relayed while driving, dropped otherwise."""
        if self.state == "drive" and now - self.last_beat <= self.config.timeout:
            self.send(motor)
            self.relayed += 1

    def on_motor_observed(self, motor: Motor, now: float) -> None:
        """A command seen on the motor topic (the MPC's, the PC's, ours): while guarding, a non-zero one is
        answered with ``Motor(0, 0)`` at once."""
        if self.state == "guard" and not motor.is_zero:
            self.overrides += 1
            self.last_override = float(now)
            self._zero(now)

    def tick(self, now: float) -> None:
        """Call at ``guard_hz``: the silence check, the guard's zeros, the guard's end."""
        if self.state == "drive" and now - self.last_beat > self.config.timeout:
            self._guard(f"no heartbeat for {now - self.last_beat:.3f} s (timeout {self.config.timeout:g} s)", now)
        if self.state != "guard":
            return
        if now >= self._next_zero:
            self._zero(now)
        quiet_since = max(self.guard_since, self.last_override)
        if now - quiet_since >= self.config.hold:
            self.state = "idle"
            self.log(f"guard released after {now - self.guard_since:.2f} s "
                     f"({self.overrides} commands answered)")

    # ------------------------------------------------------------------ internals
    def _zero(self, now: float) -> None:
        self.send(Motor())
        self.zeros += 1
        self._next_zero = now + 1.0 / self.config.guard_hz

    def _guard(self, why: str, now: float) -> None:
        self.state = "guard"
        self.guard_since = float(now)
        if self.session is not None:
            self.latched.add(self.session)
        self.reasons.append((float(now), why))
        self.log(f"guard: {why}; the wheels are held at zero")
        self._zero(now)

    def heartbeat(self) -> str:
        return heartbeat_text(self.state, self.session or "-")
