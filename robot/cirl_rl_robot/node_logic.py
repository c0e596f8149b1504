"""The rollout node's logic, without rclpy: :class:`PolicyNodeCore` and the :class:`NodePort` it drives.

``ros_node.py`` wraps it in an rclpy ``Node`` (publishers, subscriptions, timers, the action client);
``node.py`` is the entry point. Everything the node decides is here, so the tests drive it with a fake
port and their own clock (``tests/robot/test_robot_node_logic.py``):

* loading: a tabular checkpoint runs :class:`~cirl_rl_robot.rollout.RolloutAgent`, a continuous one
  (``recipes/sac_cirl.py``) :class:`~cirl_rl_robot.continuous.ContinuousAgent` in wheel mode; the recording
  goes to ``<out_dir>/W{id}_<time>/`` (``trajectory.pt``, ``bag``, ``summary.json``);
* the start (:meth:`PolicyNodeCore.on_tick` before the episode runs): wheel mode waits for the watchdog's
  heartbeat (``no_watchdog`` after ``server_timeout``, unless ``allow_no_watchdog``); mode ``mpc`` waits for
  the action server (``no_server`` after ``server_timeout``) and then up to ``watchdog_timeout`` for the
  watchdog; the start-up timeout for the first pose counts from the start;
* the episode: every tick steps the agent; wheel commands go on ``cirl_wheels`` for the watchdog to relay
  while it serves this session (a zero goes on ``cmd_vel`` too), else on ``cmd_vel``; the node stops
  (``watchdog_lost``) when the watchdog's heartbeat goes quiet or it stops serving this session;
* stops: the stop service and topics, the agent's own rules, :meth:`PolicyNodeCore.halt_now` (Ctrl-C,
  SIGTERM); after a stop the guard timer runs while the agent halts;
* the heartbeat (``drive|halt <session>``) beats from a thread of its own while the executor is alive;
* the end: a zero-wheel command, the log line, ``summary.json`` once the guard has ended.

A :class:`NodePort` is the ROS side: the clock, the logger, the publishers, the action client and the guard
timer. Nothing here imports rclpy.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from .messages import ControlGoal, Header, Motor, Point, Pose, Pose2D, PoseStamped, Quaternion, Time
from .node_config import EXECUTOR_STALL, PARAMETERS, display_mode, rollout_config_from_parameters
from .safety import StopReason
from .topics import robot_topics
from .watchdog import heartbeat_text, parse_heartbeat

__all__ = ["NodePort", "PolicyNodeCore", "pose_from_ros"]


class NodePort(Protocol):
    """The ROS side of the rollout node, as :class:`PolicyNodeCore` uses it (``ros_node.RclpyPort`` on rclpy;
    a fake in the tests). Robot ``W{id}``'s names are in ``topics.py``."""

    def now(self) -> float: ...  # the node's clock, s
    def stamp(self) -> tuple[int, int]: ...  # the same clock as (sec, nanosec), for message headers
    def log_info(self, text: str) -> None: ...
    def log_warn(self, text: str) -> None: ...
    def log_error(self, text: str) -> None: ...
    def publish_motor(self, motor: Motor) -> None: ...  # cmd_vel
    def publish_wheels(self, motor: Motor) -> None: ...  # cirl_wheels, relayed by the watchdog
    def publish_reference(self, ref: Pose2D) -> None: ...  # visualisation
    def publish_heartbeat(self, text: str) -> None: ...  # cirl_heartbeat
    def publish_markers(self, markers: list[dict]) -> None: ...  # cirl_markers (markers.world_markers dicts)
    def publish_image(self, fields: dict, frame_id: str) -> None: ...  # cirl_display (display.image_message_fields)
    def goal_server_ready(self) -> bool: ...  # the MPC action server
    # done(handle): the goal handle once the server accepted the goal, None when it rejected it
    def send_goal_async(self, goal: ControlGoal, done: Callable[[Any], None]) -> None: ...
    def goal_result_async(self, handle: Any, done: Callable[[bool], None]) -> None: ...  # done(success)
    def cancel_goal_async(self, handle: Any, done: Callable[[bool], None]) -> None: ...  # done(accepted)
    def start_guard_timer(self) -> None: ...  # the stop_guard_hz timer calls on_guard; no-op while it runs


def pose_from_ros(msg) -> PoseStamped:
    """A ``geometry_msgs/PoseStamped`` (anything with its fields) -> :class:`~cirl_rl_robot.messages.PoseStamped`."""
    h, p = msg.header, msg.pose
    return PoseStamped(Header(Time(int(h.stamp.sec), int(h.stamp.nanosec)), h.frame_id),
                       Pose(Point(p.position.x, p.position.y, p.position.z),
                            Quaternion(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)))


class PolicyNodeCore:
    """The rollout node without ROS. See the module docstring.

    Args:
        parameters: the node's parameter values (the names of :data:`~cirl_rl_robot.node_config.PARAMETERS`).
        port: the ROS side.

    Raises:
        ValueError: no checkpoint, a bad ``display`` value, a checkpoint of another world (and what the
            loaders raise).
    """

    def __init__(self, parameters: dict[str, Any], port: NodePort):
        P = {name: parameters[name] for name in PARAMETERS}
        P["display"] = display_mode(P["display"])
        self.P, self.port = P, port
        self.rid = int(P["robot_id"])
        self.topics = robot_topics(self.rid)
        if not P["checkpoint"]:
            raise ValueError("parameter 'checkpoint' is empty; pass checkpoint:=/path/to/checkpoint.pt")
        cfg = self._load_policy()
        self.out_dir = Path(P["out_dir"]) / f"W{self.rid}_{time.strftime('%Y%m%d-%H%M%S')}"
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._created = self.now()
        self.bag = self._make_bag(cfg) if P["record_bag"] else None
        self.agent = self._make_agent(cfg)
        self.agent.recorder.writes.start_background()  # the executor never waits on the disk (recorder.SaveQueue)
        self._goal_seq = 0
        self._goal_handle = None
        # the Jetbot-side watchdog (watchdog.py): our heartbeat out, its heartbeat in
        self.session = f"{os.getpid()}-{int(self._created * 1000) % 10**9}"
        self.watchdog_seen: float | None = None
        self.allow_no_watchdog = bool(P["allow_no_watchdog"])
        self.watchdog_timeout = float(P["watchdog_timeout"])
        self.server_timeout = float(P["server_timeout"])
        self._watchdog_armed = False
        self.max_beat_gap = 0.0
        self._last_beat = self.now()
        self._ready_at: float | None = None
        self.use_watchdog = False  # decided at start: wheel commands on cirl_wheels (relayed) or on cmd_vel
        self.closed = False
        self._finished = False
        self.display_mode = P["display"]
        self.display = None
        self._fig = None
        # the watcher reloads tabular policies; a continuous actor is loaded once
        self.watcher = None
        if P["watch_policy"] and not self.continuous:
            from .policy import PolicyWatcher

            self.watcher = PolicyWatcher(P["checkpoint"], self.world, int(P["run"]))
            self.watcher.poll()  # the policy loaded above

    # ---------------------------------------------------------- making it
    def _load_policy(self):
        """The world, the policy and the agent's config; a continuous checkpoint runs in wheel mode."""
        from cirl_rl.continuous.policy_io import is_continuous_checkpoint, load_continuous_policy
        from cirl_rl.model.world import load_world

        from .continuous import continuous_config_from_parameters
        from .policy import load_robot_policy

        P = self.P
        world = load_world(P["world"]) if P["world"] else None
        self.continuous = is_continuous_checkpoint(P["checkpoint"])
        if self.continuous:
            self.policy = load_continuous_policy(P["checkpoint"], world, run=int(P["run"]))
            self.probs = None
            cfg = continuous_config_from_parameters(P)
            if str(P["mode"]) != "wheels":
                self.port.log_info("continuous checkpoint: wheel mode (the actor's (v, omega) on cmd_vel); "
                                   f"parameter mode:={P['mode']} and the MPC action server are not used")
        else:
            self.policy = load_robot_policy(P["checkpoint"], world, run=int(P["run"]))
            self.probs = self.policy.probs
            cfg = rollout_config_from_parameters(P)
        self.world = world or self.policy.world
        self.source = self.policy.source
        return cfg

    def _make_bag(self, cfg):
        from .bag import RolloutBag

        return RolloutBag(self.out_dir / "bag", self.rid, t0=self._created,
                          meta={"fingerprint": self.world.fingerprint(), "world": self.world.source,
                                "policy": self.source, "robot_id": self.rid, "mode": cfg.mode,
                                "policy_kind": "continuous" if self.continuous else "tabular"})

    def _make_agent(self, cfg):
        """t_start None: the start-up timeout counts once the start conditions hold (:meth:`on_tick`)."""
        meta = {"robot_id": self.rid, "transport": "ros2", "policy_source": self.source,
                "world_source": self.world.source, "parameters": {k: self.P[k] for k in PARAMETERS}}
        out = self.out_dir / "trajectory.pt"
        if self.continuous:  # the same tick, on the same timer; the stop guard and stop handling as below
            from .continuous import ContinuousAgent

            return ContinuousAgent(self.world, self.policy, self, cfg, t_start=None, out_path=out, bag=self.bag,
                                   meta=meta)
        from .rollout import RolloutAgent

        return RolloutAgent(self.world, self.probs, self, cfg, t_start=None,
                            rng=np.random.default_rng(int(self.P["seed"])), out_path=out, bag=self.bag, meta=meta)

    def begin(self, heartbeat_thread: bool = True) -> None:
        """Once the port's publishers exist: the markers, the projector image, the heartbeat thread, the log."""
        self.publish_markers(self.probs)
        if self.display_mode != "off":
            from .display import ProjectorDisplay

            self.display = ProjectorDisplay(self.world, title=f"{self.topics.name.replace('_', ' ')}: {Path(self.source).name}",
                                            height_px=int(self.P["display_height"]))
            self._show(self.probs)
        if heartbeat_thread:
            threading.Thread(target=self.heartbeat_loop, args=(1.0 / float(self.P["heartbeat_hz"]),), daemon=True,
                             name="cirl-heartbeat").start()
        cfg = self.agent.config
        self.port.log_info(f"rollout of {self.source} on {self.topics.name} ({cfg.mode}, "
                           f"{'greedy' if cfg.greedy else 'sampled'}), recording to {self.out_dir}")

    # ---------------------------------------------------------- clock and inputs
    def now(self) -> float:
        return self.port.now()

    def on_pose(self, msg: PoseStamped) -> None:
        self.agent.on_pose(msg, self.now())

    def on_motor(self, motor: Motor) -> None:
        """A ``Motor`` seen on ``cmd_vel`` (the MPC's and ours)."""
        self.agent.on_motor_observed(motor, self.now())

    def on_stop_request(self, text: str) -> None:
        """The stop topics (``cirl_stop_request``, ``/cirl_stop_all``): ``text`` is the reason."""
        self.agent.request_stop(f"stop request: {text}", self.now())

    def on_stop_service(self) -> tuple[bool, str]:
        """The stop service (``std_srvs/Trigger``): its ``(success, message)``."""
        was_done = self.agent.done
        self.agent.request_stop("stop service called", self.now())
        a = self.agent
        return True, (f"rollout had already finished ({a.outcome})" if was_done else
                      f"stopped: {a.stop_event.detail if a.stop_event else a.outcome}")

    def on_watchdog(self, text: str) -> None:
        """The watchdog's heartbeat ``"<state> <session>"``."""
        now = self.now()
        self.watchdog_seen = now
        hb = parse_heartbeat(text)
        # armed for this session, then not driving it: the watchdog went to its guard (it heard no heartbeat in
        # time, or saw our halt) and no longer relays -- the episode cannot go on honestly
        if hb is None:
            return
        if hb == ("drive", self.session):
            self._watchdog_armed = True
            return
        # it knows this session and does not drive it (latched), or another session took it over
        lost = hb[1] == self.session or self._watchdog_armed
        if lost and not self.agent.done and self.agent.halt_started is None:
            self.agent.trip(StopReason.WATCHDOG_LOST, f"the watchdog on {self.topics.watchdog} stopped serving "
                            f"this node (it reports {text!r}): it missed our heartbeat for longer than its "
                            f"timeout and holds the wheels at zero", now)

    # ---------------------------------------------------------- timers
    def on_alive(self) -> bool:
        """The executor's own timer (``heartbeat_hz``): marks it alive for the heartbeat thread, starts the guard
        timer while a stop is enforced. True once the episode and its guard are over (the spin may end)."""
        now = self.now()
        if self._last_beat is not None:
            self.max_beat_gap = max(self.max_beat_gap, now - self._last_beat)
        self._last_beat = now
        if self.agent.halting(now):
            self.port.start_guard_timer()
        return self.agent.finished(now)

    def on_guard(self) -> None:
        """The guard timer (``stop_guard_hz``): ``Motor(0, 0)`` while the agent halts."""
        self.agent.guard(self.now())

    def on_watch(self) -> None:
        """The policy watcher's timer (``watch_period``): a changed checkpoint is the policy from the next step."""
        lp = self.watcher.poll()
        if lp is None:
            return
        self.agent.set_policy(lp.probs)
        self.port.log_info(f"policy reloaded from {lp.source}")
        self.publish_markers(lp.probs)
        if self.display is not None:
            self._show(lp.probs)

    def on_tick(self) -> None:
        """The control timer (``rate_hz``): start when the start conditions hold, check the watchdog, step."""
        now = self.now()
        if self.agent.safety.t_start is None and not self.agent.done and not self._try_start(now):
            return
        if (self.use_watchdog and self._wheel_mode() and not self.agent.done
                and not self._watchdog_fresh(now)):
            self.agent.trip(StopReason.WATCHDOG_LOST, f"the watchdog's heartbeat on {self.topics.watchdog} "
                            f"stopped {now - self.watchdog_seen:.2f} s ago; it no longer relays the wheels", now)
        self.agent.tick(now)
        if self.agent.done:
            self._finish()

    def _try_start(self, now: float) -> bool:
        """Before the episode: start it once the watchdog (wheel mode) and the MPC server (mode ``mpc``) are
        there; stop when they do not come within ``server_timeout``. False: wait for the next tick."""
        fresh = self._watchdog_fresh(now)
        if self._wheel_mode() and not fresh and not self.allow_no_watchdog:
            if now - self._created > self.server_timeout:
                self.agent.trip(StopReason.NO_WATCHDOG, f"no heartbeat of the watchdog on {self.topics.watchdog} "
                                f"within server_timeout {self.server_timeout:g} s: wheels mode does not drive "
                                f"without it. Start it on the Jetbot (ros2 run cirl_rl_robot watchdog --ros-args "
                                f"-p robot_id:={self.rid}), or pass allow_no_watchdog:=true", now)
                self._finish()
            return False
        ready = self.agent.config.mode != "mpc" or self.continuous or self.port.goal_server_ready()
        if ready and self._ready_at is None:
            self._ready_at = now
        # mpc mode: give the watchdog's heartbeat (10 Hz) a second to arrive before starting without it
        if ready and not fresh and now - self._ready_at < self.watchdog_timeout:
            return False
        if ready:
            self.use_watchdog = fresh
            if not self.use_watchdog:
                self.port.log_warn(f"no watchdog heartbeat on {self.topics.watchdog}: if this node dies, "
                                   + ("the robot keeps its last wheel command (allow_no_watchdog:=true)"
                                      if self._wheel_mode() else "the MPC runs its goal to the end"))
            self.agent.start(now)  # the start-up timeout for the first pose counts from here
            return True
        if now - self._created > self.server_timeout:
            self.agent.trip(StopReason.NO_SERVER, f"MPC action server {self.topics.action} not found within "
                            f"server_timeout {self.server_timeout:g} s; start the lab's MPC (and check "
                            f"ROS_DISCOVERY_SERVER / RMW_IMPLEMENTATION)", now)
            return True
        return False

    def _watchdog_fresh(self, now: float) -> bool:
        return self.watchdog_seen is not None and now - self.watchdog_seen <= self.watchdog_timeout

    def _wheel_mode(self) -> bool:
        return self.continuous or self.agent.config.mode == "wheels"

    # ---------------------------------------------------------- the heartbeat
    def heartbeat_state(self) -> str:
        """``drive`` while the episode runs, ``halt`` once stopped."""
        return "halt" if (self.agent.done or self.agent.halt_started is not None) else "drive"

    def beat(self) -> None:
        """The heartbeat the watchdog listens to."""
        try:
            self.port.publish_heartbeat(heartbeat_text(self.heartbeat_state(), self.session))
        except Exception:  # the context is going; the watchdog's timeout takes over
            pass

    def beat_if_alive(self) -> bool:
        """Beat if the executor's timer (:meth:`on_alive`) ran within ``EXECUTOR_STALL`` s; whether it beat."""
        last = self._last_beat
        if last is not None and self.now() - last <= EXECUTOR_STALL:
            self.beat()
            return True
        return False

    def heartbeat_loop(self, period: float) -> None:
        """A thread of its own, so a slow callback (a first import, a disk write) does not silence the heartbeat
        and stop the robot. It beats only while the executor is alive: a dead process, a frozen PC or a lost link
        go silent within the watchdog's timeout, a stuck executor within ``EXECUTOR_STALL`` plus that."""
        while not self.closed:
            t = time.monotonic()
            self.beat_if_alive()
            time.sleep(max(0.0, period - (time.monotonic() - t)))

    # ---------------------------------------------------------- markers and the projector
    def publish_markers(self, probs) -> None:
        if not self.P["markers"]:
            return
        from .markers import world_markers

        self.port.publish_markers(world_markers(self.world, probs, frame_id="world", stamp=self.port.stamp()))

    def _show(self, probs) -> None:
        from .display import image_message_fields, show_fullscreen

        img = self.display.update(policy=probs)
        if img is None:
            return
        if self.display_mode in ("topic", "both"):
            self.port.publish_image(image_message_fields(img), "projector")
        if self.display_mode in ("fullscreen", "both"):
            self._fig = show_fullscreen(img, self._fig)

    # ---------------------------------------------------------- the Actuator port of the agent
    def send_goal(self, goal: ControlGoal) -> None:
        self._goal_seq += 1
        seq = self._goal_seq
        if not self.port.goal_server_ready():
            self.port.log_error("MPC action server not ready")
            self.agent.on_move_result(False, self.now())
            return
        self.port.send_goal_async(goal, lambda handle: self._on_goal_response(handle, seq))

    def _on_goal_response(self, handle, seq: int) -> None:
        if seq != self._goal_seq:
            return
        if handle is None:
            self.port.log_error("MPC goal rejected")
            self.agent.on_move_result(False, self.now())
            return
        self._goal_handle = handle
        self.port.goal_result_async(handle, lambda ok: self._on_result(ok, seq))

    def _on_result(self, ok: bool, seq: int) -> None:
        if seq != self._goal_seq:
            return
        self._goal_handle = None
        self.agent.on_move_result(bool(ok), self.now())

    def cancel_goal(self) -> bool | None:
        """Ask for the cancel; the answer comes later (the lab's server rejects it, the guard holds)."""
        self._goal_seq += 1  # results of the cancelled goal are ignored
        if self._goal_handle is not None:
            self.port.cancel_goal_async(self._goal_handle, self._on_cancel_response)
            self._goal_handle = None
        return None

    def _on_cancel_response(self, ok: bool) -> None:
        self.agent.cancel_accepted = bool(ok)
        if not ok:
            self.port.log_warn("the MPC server rejected the cancel; the wheels are held at zero until the goal's "
                               "last timestamp")

    def send_wheels(self, motor: Motor) -> None:
        """Wheel commands go through the watchdog when it runs (it relays them to cmd_vel); a zero goes on
        cmd_vel as well, straight away."""
        if self.use_watchdog:
            self.port.publish_wheels(motor)
            if not motor.is_zero:
                return
        self.port.publish_motor(motor)

    def publish_reference(self, ref: Pose2D) -> None:
        self.port.publish_reference(ref)

    # ---------------------------------------------------------- the end
    def halt_now(self, why: str) -> None:
        """Ctrl-C / SIGTERM (``shutdown.py``): stop and finish the recording while the context lives."""
        if self.closed:  # a context shutdown after a normal end: nothing left to stop
            return
        now = self.now()
        if not self.agent.done:
            self.agent.interrupt(why, now)
        else:
            self.send_wheels(Motor())
        self.beat()  # "halt" to the watchdog at once, not at the next heartbeat
        self._finish()

    def _finish(self) -> None:
        if self._finished:
            return
        self._finished = True
        try:
            self.send_wheels(Motor())
        except Exception as e:  # the context may already be shut down after Ctrl-C
            self.port.log_warn(f"could not publish the final zero-wheel command: {e}")
        s = self.agent.summary()
        stop = f"; stop: {s['stop']['reason']} ({s['stop']['detail']})" if s["stop"] else ""
        self.port.log_info(f"rollout finished: {s['outcome']} after {s['steps']} steps{stop}; trajectory {s['file']}")

    def summary(self) -> dict[str, Any]:
        """What ``summary.json`` holds: the agent's summary, the bag, the watchdog's use."""
        s = self.agent.summary()
        s["bag"] = None if self.bag is None else str(self.bag.path)
        s["watchdog"] = {"used": self.use_watchdog, "seen": self.watchdog_seen is not None,
                         "allowed_without": self.allow_no_watchdog,
                         "max_executor_gap_s": round(self.max_beat_gap, 4)}
        return s

    def write_summary(self) -> None:
        """``summary.json``, once the stop guard has ended (or the node is going): its counts are final."""
        from cirl_rl import atomic_write_json

        self.agent.recorder.writes.flush()  # the trajectory file is complete before the summary names it
        atomic_write_json(self.out_dir / "summary.json", self.summary())

    def shutdown(self, why: str) -> None:
        """The node is going: interrupt a running episode, finish, write ``summary.json``, close the bag."""
        if self.closed:
            return
        if not self.agent.done:
            self.agent.interrupt(why, self.now())
        self._finish()
        self.closed = True
        self.write_summary()
        if self.bag is not None:
            self.bag.close()
