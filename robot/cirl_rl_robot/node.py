"""The rclpy node: a thin adapter between ROS 2 Jazzy and :class:`~cirl_rl_robot.rollout.RolloutAgent`.

Needs ROS 2 Jazzy (rclpy, geometry_msgs, sensor_msgs, std_msgs, std_srvs) and the lab's
``sycabot_interfaces`` package; everything it decides is in the pure-Python core, which is
tested without ROS. rclpy is imported inside :func:`main` only, so importing this module does
nothing ROS-specific.

Robot ``W{id}`` (parameter ``robot_id``):

* subscribes ``/mocap_node/SycaBot_W{id}/pose`` (``geometry_msgs/PoseStamped``, sensor-data QoS);
* mode ``mpc``: sends one-cell goals to ``/SycaBot_W{id}/MPC_start_control``
  (``sycabot_interfaces/action/Control``) and waits for the result;
  mode ``wheels``: publishes ``/SycaBot_W{id}/cmd_vel`` (``sycabot_interfaces/Motor``) from the
  built-in tracking controller, and its reference on ``/SycaBot_W{id}/visualisation``
  (``geometry_msgs/Pose2D``);
* talks to the Jetbot-side watchdog (``watchdog.py``): publishes ``drive <session>`` / ``halt <session>`` on
  ``/SycaBot_W{id}/cirl_heartbeat`` at ``heartbeat_hz``, listens to ``/SycaBot_W{id}/cirl_watchdog``; in
  ``wheels`` mode it refuses to drive without the watchdog's heartbeat (``allow_no_watchdog:=true``
  overrides, with a warning) and sends its wheel commands on ``/SycaBot_W{id}/cirl_wheels`` for the
  watchdog to relay; it stops (``watchdog_lost``) when the watchdog no longer serves its session;
* stops on the service ``/SycaBot_W{id}/cirl_stop`` (``std_srvs/Trigger``) and on the topics
  ``/SycaBot_W{id}/cirl_stop_request`` and ``/cirl_stop_all`` (``std_msgs/String``, the reason);
* after a stop in mode ``mpc``, holds the wheels: ``Motor(0, 0)`` at ``stop_guard_hz`` and in
  answer to every non-zero ``Motor`` it sees on ``cmd_vel`` (it subscribes to it), until the
  goal's last timestamp plus ``stop_guard_margin`` -- the lab's MPC server rejects cancels;
* Ctrl-C: rclpy's own signal handler is switched off, so the halt goes out before the context
  shuts down (``shutdown.py``); the recording is finished and marked ``interrupted``;
* the start-up timeout counts once the MPC action server is found (``server_timeout`` for that);
* records every rollout as a ROS 2 bag ``<out_dir>/W{id}_<time>/bag`` (``bag.py``);
* publishes the policy, constraints and exits as ``visualization_msgs/MarkerArray`` on
  ``/SycaBot_W{id}/cirl_markers`` (transient local, ``markers.py``);
* publishes the projector image on ``/SycaBot_W{id}/cirl_display`` (``sensor_msgs/Image``,
  transient local) and/or shows it full-screen, and redraws it when the checkpoint changes;
* writes ``<out_dir>/W{id}_<time>/trajectory.pt`` after every step (none without a step) and
  ``summary.json`` once the stop guard has ended (its counts are final);
* a continuous checkpoint (``recipes/sac_cirl.py``) runs :class:`~cirl_rl_robot.continuous.ContinuousAgent`
  instead, in wheel mode whatever ``mode`` says: the same 10 Hz timer ticks it, the actor's
  ``(v, omega)`` goes to ``cmd_vel`` through ``wheels_from_twist``, the MPC server is not used, the
  same stop service, topics, guard and recording apply; ``max_steps`` counts ticks; the
  checkpoint is loaded once (``watch_policy`` applies to tabular checkpoints).

Run it with ``ros2 launch cirl_rl_robot rollout.launch.py checkpoint:=... robot_id:=1`` (see
``docs/robot.md``).
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np

from .controller import RobotParams
from .geometry import MoveTiming
from .messages import ControlGoal, Header, Motor, Point, Pose, Pose2D, PoseStamped, Quaternion, Time
from .rollout import RolloutAgent, RolloutConfig
from .safety import SafetyConfig, StopReason

__all__ = ["PARAMETERS", "main"]

# name -> default; the launch file and docs/robot.md list the same
PARAMETERS = {
    "robot_id": 1,
    "checkpoint": "",
    "run": 0,
    "world": "",
    "greedy": True,
    "mode": "mpc",
    "max_steps": 100,
    "max_pose_age": 0.5,
    "use_header_stamp": True,
    "startup_timeout": 5.0,
    "stop_before_constrained": True,
    "t_turn": 0.5,
    "t_arrive": 2.0,
    "move_timeout": 3.0,
    "rate_hz": 10.0,
    "stop_guard_hz": 100.0,
    "stop_guard_margin": 0.5,
    "settle_timeout": 1.5,
    "server_timeout": 10.0,
    "max_clock_offset": 0.25,
    "seed": 0,
    "out_dir": "robot_runs",
    "display": "topic",  # topic | fullscreen | both | off
    "display_height": 720,
    "watch_policy": True,
    "watch_period": 2.0,
    "record_bag": True,
    "markers": True,
    "allow_no_watchdog": False,
    "heartbeat_hz": 20.0,
    "watchdog_timeout": 1.0,
}

DISPLAY_MODES = ("topic", "fullscreen", "both", "off")
EXECUTOR_STALL = 0.5  # s: the heartbeat thread stops beating when the executor's timer has not run for this long


def display_mode(value) -> str:
    """The ``display`` parameter: ROS reads ``display:=off`` as the boolean false (and ``on`` as true)."""
    if value is False:
        return "off"
    if value is True:
        return "topic"
    if str(value) not in DISPLAY_MODES:
        raise ValueError(f"parameter 'display' is {value!r}; choose one of {list(DISPLAY_MODES)}")
    return str(value)


def _pose_from_ros(msg) -> PoseStamped:
    h, p = msg.header, msg.pose
    return PoseStamped(Header(Time(int(h.stamp.sec), int(h.stamp.nanosec)), h.frame_id),
                       Pose(Point(p.position.x, p.position.y, p.position.z),
                            Quaternion(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)))


def _build_node_class():
    import rclpy
    from geometry_msgs.msg import Pose2D as GeoPose2D
    from geometry_msgs.msg import PoseStamped as RosPoseStamped
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.action import ActionClient
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, qos_profile_sensor_data
    from sensor_msgs.msg import Image
    from std_msgs.msg import String
    from std_srvs.srv import Trigger
    from sycabot_interfaces.action import Control
    from sycabot_interfaces.msg import Motor as RosMotor
    from sycabot_interfaces.msg import Pose2D as SycaPose2D
    from visualization_msgs.msg import Marker, MarkerArray

    from cirl_rl.continuous.policy_io import is_continuous_checkpoint, load_continuous_policy
    from cirl_rl.world import load_world

    from .bag import RolloutBag
    from .continuous import ContinuousAgent, continuous_config_from_parameters
    from .display import ProjectorDisplay, image_message_fields, show_fullscreen
    from .markers import fill_marker, world_markers
    from .policy import PolicyWatcher, load_robot_policy
    from .topics import STOP_ALL, robot_topics
    from .watchdog import heartbeat_text, parse_heartbeat

    class RolloutNode(Node):
        def __init__(self):
            super().__init__("cirl_rollout")
            for name, default in PARAMETERS.items():  # display:=off arrives as a boolean: typed on read
                self.declare_parameter(name, default, ParameterDescriptor(dynamic_typing=name == "display"))
            P = {name: self.get_parameter(name).value for name in PARAMETERS}
            P["display"] = display_mode(P["display"])
            self.P = P
            rid = int(P["robot_id"])
            if not P["checkpoint"]:
                raise ValueError("parameter 'checkpoint' is empty; pass checkpoint:=/path/to/checkpoint.pt")
            world = load_world(P["world"]) if P["world"] else None
            # a continuous (SAC-CIRL) checkpoint runs in wheel mode (continuous.py); a tabular one as before
            self.continuous = is_continuous_checkpoint(P["checkpoint"])
            if self.continuous:
                pol = load_continuous_policy(P["checkpoint"], world, run=int(P["run"]))
                self.world = world or pol.world
                cfg = continuous_config_from_parameters(P)
                source, probs = pol.source, None
                if str(P["mode"]) != "wheels":
                    self.get_logger().info("continuous checkpoint: wheel mode (the actor's (v, omega) on cmd_vel); "
                                           f"parameter mode:={P['mode']} and the MPC action server are not used")
            else:
                lp = load_robot_policy(P["checkpoint"], world, run=int(P["run"]))
                self.world = world or lp.world
                source, probs = lp.source, lp.probs
                cfg = RolloutConfig(
                    mode=str(P["mode"]), greedy=bool(P["greedy"]), max_steps=int(P["max_steps"]),
                    timing=MoveTiming(float(P["t_turn"]), float(P["t_arrive"])),
                    move_timeout=float(P["move_timeout"]),
                    safety=SafetyConfig(max_pose_age=float(P["max_pose_age"]),
                                        use_header_stamp=bool(P["use_header_stamp"]),
                                        startup_timeout=float(P["startup_timeout"]),
                                        stop_before_constrained=bool(P["stop_before_constrained"]),
                                        max_clock_offset=float(P["max_clock_offset"])),
                    params=RobotParams(rate_hz=float(P["rate_hz"])), stop_guard_hz=float(P["stop_guard_hz"]),
                    stop_guard_margin=float(P["stop_guard_margin"]), settle_timeout=float(P["settle_timeout"]))
            stamp = time.strftime("%Y%m%d-%H%M%S")
            self.out_dir = Path(P["out_dir"]) / f"W{rid}_{stamp}"
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self._created = self._now()
            self.bag = (RolloutBag(self.out_dir / "bag", rid, t0=self._created, meta={"fingerprint": self.world.fingerprint(),
                                                               "world": self.world.source, "policy": source,
                                                               "robot_id": rid, "mode": cfg.mode,
                                                               "policy_kind": "continuous" if self.continuous
                                                               else "tabular"})
                        if P["record_bag"] else None)
            meta = {"robot_id": rid, "transport": "ros2", "policy_source": source,
                    "world_source": self.world.source, "parameters": {k: P[k] for k in PARAMETERS}}
            if self.continuous:  # the same tick, on the same timer; the stop guard and stop handling as below
                self.agent = ContinuousAgent(self.world, pol, self, cfg, t_start=None,
                                             out_path=self.out_dir / "trajectory.pt", bag=self.bag, meta=meta)
            else:
                self.agent = RolloutAgent(  # t_start None: the start-up timeout counts once the server is found
                    self.world, probs, self, cfg, t_start=None, rng=np.random.default_rng(int(P["seed"])),
                    out_path=self.out_dir / "trajectory.pt", bag=self.bag, meta=meta)
            self.agent.recorder.writes.start_background()  # the executor never waits on the disk (recorder.SaveQueue)
            self._goal_seq = 0
            self._goal_handle = None

            T = self.topics = robot_topics(rid)
            self.create_subscription(RosPoseStamped, T.pose, self._on_pose, qos_profile_sensor_data)
            self.motor_pub = self.create_publisher(RosMotor, T.cmd_vel, 10)
            self.wheels_pub = self.create_publisher(RosMotor, T.wheels, 10)  # relayed by the watchdog
            self.ref_pub = self.create_publisher(GeoPose2D, T.reference, 10)
            self.action = ActionClient(self, Control, T.action)
            self.create_service(Trigger, T.stop_service, self._on_stop_service)
            self.create_subscription(String, T.stop_request, self._on_stop_topic, 10)
            self.create_subscription(String, STOP_ALL, self._on_stop_topic, 10)
            self.create_subscription(RosMotor, T.cmd_vel, self._on_motor, 50)  # the MPC's and ours
            # the Jetbot-side watchdog (watchdog.py): our heartbeat out, its heartbeat in
            self.String = String
            self.session = f"{os.getpid()}-{int(self._created * 1000) % 10**9}"
            self.heartbeat_pub = self.create_publisher(String, T.heartbeat, 10)
            self.create_subscription(String, T.watchdog, self._on_watchdog, 10)
            self.create_timer(1.0 / float(P["heartbeat_hz"]), self._alive)
            self.watchdog_seen: float | None = None
            self.allow_no_watchdog = bool(P["allow_no_watchdog"])
            self.watchdog_timeout = float(P["watchdog_timeout"])
            self._watchdog_armed = False
            self.max_beat_gap = 0.0
            self._last_beat = self._now()
            self._ready_at: float | None = None
            self.use_watchdog = False  # decided at start: wheel commands on cirl_wheels (relayed) or on cmd_vel
            self.closed = False
            self.SycaPose2D, self.Control, self.RosMotor, self.GeoPose2D = SycaPose2D, Control, RosMotor, GeoPose2D
            self.timer = self.create_timer(1.0 / float(P["rate_hz"]), self._on_tick)
            self.guard_timer = self.create_timer(1.0 / float(P["stop_guard_hz"]), self._on_guard)
            self.guard_timer.cancel()  # runs once a stop is enforced (_beat resets it): 100 Hz of idle callbacks cost
            self.rid, self.server_timeout = rid, float(P["server_timeout"])
            self.marker_pub = None
            if P["markers"]:
                latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
                self.marker_pub = self.create_publisher(MarkerArray, T.markers, latched)
                self.Marker, self.MarkerArray = Marker, MarkerArray
                self._publish_markers(probs)

            self.display_mode = P["display"]
            self.display = None
            self._fig = None
            if self.display_mode != "off":
                latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
                self.image_pub = self.create_publisher(Image, T.display, latched)
                self.Image = Image
                self.display = ProjectorDisplay(self.world, title=f"SycaBot W{rid}: {Path(source).name}",
                                                height_px=int(P["display_height"]))
                self._show(probs)
            # the watcher reloads tabular policies; a continuous actor is loaded once
            self.watcher = (PolicyWatcher(P["checkpoint"], self.world, int(P["run"]))
                            if P["watch_policy"] and not self.continuous else None)
            if self.watcher is not None:
                self.watcher.poll()  # the policy loaded above
                self.create_timer(float(P["watch_period"]), self._on_watch)
            threading.Thread(target=self._heartbeat_loop, args=(1.0 / float(P["heartbeat_hz"]),), daemon=True,
                             name="cirl-heartbeat").start()
            self.get_logger().info(f"rollout of {source} on SycaBot_W{rid} ({cfg.mode}, "
                                   f"{'greedy' if cfg.greedy else 'sampled'}), recording to {self.out_dir}")

        # ---------------------------------------------------------- clock and inputs
        def _now(self) -> float:
            return self.get_clock().now().nanoseconds * 1e-9

        def _on_pose(self, msg) -> None:
            self.agent.on_pose(_pose_from_ros(msg), self._now())

        def _on_stop_service(self, request, response):
            was_done = self.agent.done
            self.agent.request_stop("stop service called", self._now())
            response.success = True
            response.message = (f"rollout had already finished ({self.agent.outcome})" if was_done else
                                f"stopped: {self.agent.stop_event.detail if self.agent.stop_event else self.agent.outcome}")
            return response

        def _on_watchdog(self, msg) -> None:
            now = self._now()
            self.watchdog_seen = now
            hb = parse_heartbeat(msg.data)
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
                                f"this node (it reports {msg.data!r}): it missed our heartbeat for longer than its "
                                f"timeout and holds the wheels at zero", now)

        def _alive(self) -> None:
            """The executor's own timer (``heartbeat_hz``): marks it alive for the heartbeat thread, starts the guard
            timer while a stop is enforced, and ends the spin once the episode and its guard are over."""
            now = self._now()
            if self._last_beat is not None:
                self.max_beat_gap = max(self.max_beat_gap, now - self._last_beat)
            self._last_beat = now
            if self.agent.halting(now) and self.guard_timer.is_canceled():
                self.guard_timer.reset()
            fut = getattr(self, "finished_future", None)
            if fut is not None and not fut.done() and self.agent.finished(now):
                fut.set_result(True)

        def _beat(self) -> None:
            """The heartbeat the watchdog listens to: ``drive`` while the episode runs, ``halt`` once stopped."""
            state = "halt" if (self.agent.done or self.agent.halt_started is not None) else "drive"
            try:
                self.heartbeat_pub.publish(self.String(data=heartbeat_text(state, self.session)))
            except Exception:  # the context is going; the watchdog's timeout takes over
                pass

        def _heartbeat_loop(self, period: float) -> None:
            """A thread of its own, so a slow callback (a first import, a disk write) does not silence the heartbeat
            and stop the robot. It beats only while the executor is alive (its ``_alive`` timer ran within
            ``EXECUTOR_STALL`` s): a dead process, a frozen PC or a lost link go silent within the watchdog's
            timeout, a stuck executor within ``EXECUTOR_STALL`` plus that."""
            while not self.closed:
                t = time.monotonic()
                last = self._last_beat
                if last is not None and self._now() - last <= EXECUTOR_STALL:
                    self._beat()
                time.sleep(max(0.0, period - (time.monotonic() - t)))

        def _watchdog_fresh(self, now: float) -> bool:
            return self.watchdog_seen is not None and now - self.watchdog_seen <= self.watchdog_timeout

        def _wheel_mode(self) -> bool:
            return self.continuous or self.agent.config.mode == "wheels"

        def _on_stop_topic(self, msg) -> None:
            self.agent.request_stop(f"stop request: {msg.data}", self._now())

        def _on_motor(self, msg) -> None:
            self.agent.on_motor_observed(Motor(float(msg.right), float(msg.left)), self._now())

        def _on_guard(self) -> None:
            self.agent.guard(self._now())

        def _on_tick(self) -> None:
            now = self._now()
            if self.agent.safety.t_start is None and not self.agent.done:
                if self._wheel_mode() and not self._watchdog_fresh(now) and not self.allow_no_watchdog:
                    if now - self._created > self.server_timeout:
                        self.agent.trip(StopReason.NO_WATCHDOG, f"no heartbeat of the watchdog on "
                                        f"{self.topics.watchdog} within server_timeout {self.server_timeout:g} s: "
                                        f"wheels mode does not drive without it. Start it on the Jetbot "
                                        f"(ros2 run cirl_rl_robot watchdog --ros-args -p robot_id:={self.rid}), "
                                        f"or pass allow_no_watchdog:=true", now)
                        self._finish()
                    return
                ready = self.agent.config.mode != "mpc" or self.continuous or self.action.server_is_ready()
                if ready and self._ready_at is None:
                    self._ready_at = now
                # mpc mode: give the watchdog's heartbeat (10 Hz) a second to arrive before starting without it
                if ready and not self._watchdog_fresh(now) and now - self._ready_at < self.watchdog_timeout:
                    return
                if ready:
                    self.use_watchdog = self._watchdog_fresh(now)
                    if not self.use_watchdog:
                        self.get_logger().warn(
                            f"no watchdog heartbeat on {self.topics.watchdog}: if this node dies, "
                            + ("the robot keeps its last wheel command (allow_no_watchdog:=true)"
                               if self._wheel_mode() else "the MPC runs its goal to the end"))
                    self.agent.start(now)  # the start-up timeout for the first pose counts from here
                elif now - self._created > self.server_timeout:
                    self.agent.trip(StopReason.NO_SERVER, f"MPC action server {self.topics.action} "
                                    f"not found within server_timeout {self.server_timeout:g} s; start the lab's "
                                    f"MPC (and check ROS_DISCOVERY_SERVER / RMW_IMPLEMENTATION)", now)
                else:
                    return
            if (self.use_watchdog and self._wheel_mode() and not self.agent.done
                    and not self._watchdog_fresh(now)):
                self.agent.trip(StopReason.WATCHDOG_LOST, f"the watchdog's heartbeat on {self.topics.watchdog} "
                                f"stopped {now - self.watchdog_seen:.2f} s ago; it no longer relays the wheels", now)
            self.agent.tick(now)
            if self.agent.done:
                self._finish()

        def halt_now(self, why: str) -> None:
            """Ctrl-C / SIGTERM (``shutdown.py``): stop and finish the recording while the context lives."""
            if self.closed:  # a context shutdown after a normal end: nothing left to stop
                return
            now = self._now()
            if not self.agent.done:
                self.agent.interrupt(why, now)
            else:
                self.send_wheels(Motor())
            self._beat()  # "halt" to the watchdog at once, not at the next heartbeat
            self._finish()

        def _publish_markers(self, probs) -> None:
            if self.marker_pub is None:
                return
            t = self.get_clock().now().to_msg()
            arr = self.MarkerArray()
            arr.markers = [fill_marker(self.Marker(), d) for d in
                           world_markers(self.world, probs, frame_id="world", stamp=(t.sec, t.nanosec))]
            self.marker_pub.publish(arr)

        def _on_watch(self) -> None:
            lp = self.watcher.poll()
            if lp is None:
                return
            self.agent.set_policy(lp.probs)
            self.get_logger().info(f"policy reloaded from {lp.source}")
            self._publish_markers(lp.probs)
            if self.display is not None:
                self._show(lp.probs)

        def _show(self, probs) -> None:
            img = self.display.update(policy=probs)
            if img is None:
                return
            if self.display_mode in ("topic", "both"):
                f = image_message_fields(img)
                msg = self.Image()
                msg.header.stamp = self.get_clock().now().to_msg()
                msg.header.frame_id = "projector"
                msg.height, msg.width, msg.encoding = f["height"], f["width"], f["encoding"]
                msg.is_bigendian, msg.step, msg.data = f["is_bigendian"], f["step"], f["data"]
                self.image_pub.publish(msg)
            if self.display_mode in ("fullscreen", "both"):
                self._fig = show_fullscreen(img, self._fig)

        # ---------------------------------------------------------- the Actuator port
        def send_goal(self, goal: ControlGoal) -> None:
            self._goal_seq += 1
            seq = self._goal_seq
            if not self.action.server_is_ready():
                self.get_logger().error("MPC action server not ready")
                self.agent.on_move_result(False, self._now())
                return
            msg = self.Control.Goal()
            msg.path = [self.SycaPose2D(x=float(p.x), y=float(p.y), theta=float(p.theta)) for p in goal.path]
            msg.timestamps = [float(t) for t in goal.timestamps]
            fut = self.action.send_goal_async(msg)
            fut.add_done_callback(lambda f: self._on_goal_response(f, seq))

        def _on_goal_response(self, fut, seq: int) -> None:
            handle = fut.result()
            if seq != self._goal_seq:
                return
            if handle is None or not handle.accepted:
                self.get_logger().error("MPC goal rejected")
                self.agent.on_move_result(False, self._now())
                return
            self._goal_handle = handle
            handle.get_result_async().add_done_callback(lambda f: self._on_result(f, seq))

        def _on_result(self, fut, seq: int) -> None:
            if seq != self._goal_seq:
                return
            res = fut.result()
            self._goal_handle = None
            ok = bool(res is not None and res.result.success)
            self.agent.on_move_result(ok, self._now())

        def cancel_goal(self) -> bool | None:
            """Ask for the cancel; the answer comes later (the lab's server rejects it, the guard holds)."""
            self._goal_seq += 1  # results of the cancelled goal are ignored
            if self._goal_handle is not None:
                fut = self._goal_handle.cancel_goal_async()
                fut.add_done_callback(self._on_cancel_response)
                self._goal_handle = None
            return None

        def _on_cancel_response(self, fut) -> None:
            res = fut.result()
            ok = bool(res is not None and len(res.goals_canceling) > 0)
            self.agent.cancel_accepted = ok
            if not ok:
                self.get_logger().warn("the MPC server rejected the cancel; the wheels are held at zero until "
                                       "the goal's last timestamp")

        def send_wheels(self, motor: Motor) -> None:
            """Wheel commands go through the watchdog when it runs (it relays them to cmd_vel); a zero goes on
            cmd_vel as well, straight away."""
            msg = self.RosMotor(right=float(motor.right), left=float(motor.left))
            if self.use_watchdog:
                self.wheels_pub.publish(msg)
                if not motor.is_zero:
                    return
            self.motor_pub.publish(msg)

        def publish_reference(self, ref: Pose2D) -> None:
            self.ref_pub.publish(self.GeoPose2D(x=float(ref.x), y=float(ref.y), theta=float(ref.theta)))

        # ---------------------------------------------------------- the end
        def _finish(self) -> None:
            if getattr(self, "_finished", False):
                return
            self._finished = True
            try:
                self.send_wheels(Motor())
            except Exception as e:  # the context may already be shut down after Ctrl-C
                self.get_logger().warn(f"could not publish the final zero-wheel command: {e}")
            s = self.agent.summary()
            self.get_logger().info(f"rollout finished: {s['outcome']} after {s['steps']} steps"
                                   f"{'; stop: ' + s['stop']['reason'] + ' (' + s['stop']['detail'] + ')' if s['stop'] else ''}"
                                   f"; trajectory {s['file']}")

        def write_summary(self) -> None:
            """``summary.json``, once the stop guard has ended (or the node is going): its counts are final."""
            from cirl_rl.io import atomic_write_json

            self.agent.recorder.writes.flush()  # the trajectory file is complete before the summary names it
            s = self.agent.summary()
            s["bag"] = None if self.bag is None else str(self.bag.path)
            s["watchdog"] = {"used": self.use_watchdog, "seen": self.watchdog_seen is not None,
                             "allowed_without": self.allow_no_watchdog,
                             "max_executor_gap_s": round(self.max_beat_gap, 4)}
            atomic_write_json(self.out_dir / "summary.json", s)

        def shutdown(self, why: str) -> None:
            if self.closed:
                return
            if not self.agent.done:
                self.agent.interrupt(why, self._now())
            self._finish()
            self.closed = True
            self.write_summary()
            if self.bag is not None:
                self.bag.close()

    return rclpy, RolloutNode


def main(args=None) -> int:
    """Entry point of ``ros2 run cirl_rl_robot rollout`` (and of the launch file)."""
    from .shutdown import ShutdownHalt

    rclpy, RolloutNode = _build_node_class()
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.task import Future

    try:  # Humble and later: keep rclpy's SIGINT handler from shutting the context down first
        from rclpy.signals import SignalHandlerOptions

        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except ImportError:  # pragma: no cover - Foxy / Galactic
        rclpy.init(args=args)
    node = None
    code = 0
    halt = None
    try:
        node = RolloutNode()
        halt = ShutdownHalt(node.halt_now, log=node.get_logger().warn)
        halt.install()
        rclpy.get_default_context().on_shutdown(halt.on_context_shutdown)
        # spin until the episode is over *and* the stop guard has let go (the MPC may still publish): one executor,
        # one future that _beat completes (rclpy.spin_once per loop rebuilt the wait set and a timer every 10 ms,
        # which on a loaded PC starved the heartbeat)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        node.finished_future = Future()
        executor.spin_until_future_complete(node.finished_future)
        for _ in range(5):  # let the last zero-wheel command and cancel go out
            executor.spin_once(timeout_sec=0.02)
    except (KeyboardInterrupt, ExternalShutdownException):  # a second Ctrl-C: the halt went out with the first one
        pass
    except Exception as e:  # bad parameters, unreadable checkpoint: one sentence, not a traceback
        print(f"cirl_rollout: {type(e).__name__}: {e}")
        code = 1
    finally:
        if halt is not None:
            halt.uninstall()
        if node is not None:
            node.shutdown("node shut down (Ctrl-C or rclpy shutdown)")
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    raise SystemExit(main())
