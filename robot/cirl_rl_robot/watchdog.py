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

It runs on the Jetbot, whose ROS 2 Foxy has Python 3.6: this module, ``watchdog_node.py`` and ``topics.py``
use nothing newer (no dataclasses, no ``from __future__ import annotations``; ``test_robot_watchdog.py``
parses them as Python 3.6). A command is anything with ``right`` and ``left`` (``sycabot_interfaces/Motor``,
``messages.Motor``); ``send(right, left)`` publishes.
"""

__all__ = ["WatchdogConfig", "WheelWatchdog", "heartbeat_text", "parse_heartbeat"]

STATES = ("idle", "drive", "guard")


class WatchdogConfig:
    """Attributes:
        timeout: seconds without a PC heartbeat before the wheels are zeroed (the target is 0.3 s from
            the last message to the zero; the check runs at ``guard_hz``).
        guard_hz: rate of the zero commands while guarding, and of the silence check.
        hold: seconds the guard goes on after the last non-zero command it answered.
        heartbeat_hz: rate of the watchdog's own heartbeat.
    """

    def __init__(self, timeout=0.25, guard_hz=100.0, hold=1.0, heartbeat_hz=10.0):
        self.timeout, self.guard_hz, self.hold, self.heartbeat_hz = timeout, guard_hz, hold, heartbeat_hz
        for name in ("timeout", "guard_hz", "hold", "heartbeat_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0):
                raise ValueError("WatchdogConfig: {} must be > 0, got {!r}".format(name, v))
        if self.timeout + 1.0 / self.guard_hz > 0.3:
            raise ValueError("WatchdogConfig: timeout {:g} s + one guard period {:g} s exceeds 0.3 s; lower timeout "
                             "or raise guard_hz".format(self.timeout, 1.0 / self.guard_hz))


def heartbeat_text(state, session):
    return "{} {}".format(state, session)


def _is_zero(motor):
    return float(motor.right) == 0.0 and float(motor.left) == 0.0


def parse_heartbeat(text):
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

    def __init__(self, send, config=None, log=None):
        self.send, self.config = send, config or WatchdogConfig()
        self.log = log or (lambda text: None)
        self.state = "idle"
        self.session = None  # the armed rollout node's session
        self.latched = set()  # sessions never relayed again
        self.last_beat = -float("inf")
        self.guard_since = None  # when the guard began
        self.last_override = -float("inf")
        self._next_zero = -float("inf")
        self.relayed = self.zeros = self.overrides = 0
        self.reasons = []  # (time, why) of each guard

    # ------------------------------------------------------------------ inputs
    def on_heartbeat(self, text, now):
        hb = parse_heartbeat(text)
        if hb is None:
            return
        state, session = hb
        if session in self.latched:
            return  # a session that went silent or halted is never relayed again
        if state == "halt":
            if self.state == "drive" and session == self.session:
                self._guard("the rollout node halted (session {})".format(session), now)
            return
        if state != "drive":
            return
        if self.state == "guard":
            return  # the guard of the previous session finishes first
        if self.state == "idle" or session != self.session:
            self.session = session
            self.log("armed by session {}".format(session))
        self.state = "drive"
        self.last_beat = float(now)

    def on_pc_wheels(self, motor, now):
        """A wheel command of the PC (``cirl_wheels``): relayed while driving, dropped otherwise."""
        if self.state == "drive" and now - self.last_beat <= self.config.timeout:
            self.send(float(motor.right), float(motor.left))
            self.relayed += 1

    def on_motor_observed(self, motor, now):
        """A command seen on the motor topic (the MPC's, the PC's, ours): while guarding, a non-zero one is
        answered with ``Motor(0, 0)`` at once."""
        if self.state == "guard" and not _is_zero(motor):
            self.overrides += 1
            self.last_override = float(now)
            self._zero(now)

    def tick(self, now):
        """Call at ``guard_hz``: the silence check, the guard's zeros, the guard's end."""
        if self.state == "drive" and now - self.last_beat > self.config.timeout:
            self._guard("no heartbeat for {:.3f} s (timeout {:g} s)".format(now - self.last_beat, self.config.timeout), now)
        if self.state != "guard":
            return
        if now >= self._next_zero:
            self._zero(now)
        quiet_since = max(self.guard_since, self.last_override)
        if now - quiet_since >= self.config.hold:
            self.state = "idle"
            self.log("guard released after {:.2f} s ({} commands answered)".format(now - self.guard_since,
                                                                                   self.overrides))

    # ------------------------------------------------------------------ internals
    def _zero(self, now):
        self.send(0.0, 0.0)
        self.zeros += 1
        self._next_zero = now + 1.0 / self.config.guard_hz

    def _guard(self, why, now):
        self.state = "guard"
        self.guard_since = float(now)
        if self.session is not None:
            self.latched.add(self.session)
        self.reasons.append((float(now), why))
        self.log("guard: {}; the wheels are held at zero".format(why))
        self._zero(now)

    def heartbeat(self):
        return heartbeat_text(self.state, self.session or "-")
