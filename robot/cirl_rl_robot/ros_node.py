"""The rclpy side of the rollout node: :class:`RolloutNode` wires :class:`~cirl_rl_robot.node_logic.PolicyNodeCore`
to real publishers, subscriptions, timers and the ``Control`` action client (:class:`RclpyPort`).

Importing this module imports rclpy, the lab's ``sycabot_interfaces`` and the ROS message packages; the
decisions are in ``node_logic.py`` (tested without ROS), the entry point is :func:`main` (``node.py``'s
``main``, ``ros2 run cirl_rl_robot rollout``). The topics are those of ``node.py``'s docstring, named in
``topics.py``.
"""

from __future__ import annotations

import rclpy
from geometry_msgs.msg import Pose2D as GeoPose2D
from geometry_msgs.msg import PoseStamped as RosPoseStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.action import ActionClient
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, qos_profile_sensor_data
from rclpy.task import Future
from sensor_msgs.msg import Image
from std_msgs.msg import String
from std_srvs.srv import Trigger
from sycabot_interfaces.action import Control
from sycabot_interfaces.msg import Motor as RosMotor
from sycabot_interfaces.msg import Pose2D as SycaPose2D
from visualization_msgs.msg import Marker, MarkerArray

from .markers import fill_marker
from .messages import Motor
from .node_config import PARAMETERS, display_mode
from .node_logic import PolicyNodeCore, pose_from_ros
from .shutdown import ShutdownHalt
from .topics import ROLLOUT_NODE, STOP_ALL, robot_topics

__all__ = ["RclpyPort", "RolloutNode", "main"]


class RclpyPort:
    """:class:`~cirl_rl_robot.node_logic.NodePort` on an rclpy node: its clock, logger, publishers and action
    client. ``guard_timer`` is set by the node once the core exists."""

    def __init__(self, node: Node, P: dict):
        self.node = node
        T = robot_topics(int(P["robot_id"]))
        self.motor_pub = node.create_publisher(RosMotor, T.cmd_vel, 10)
        self.wheels_pub = node.create_publisher(RosMotor, T.wheels, 10)  # relayed by the watchdog
        self.ref_pub = node.create_publisher(GeoPose2D, T.reference, 10)
        self.heartbeat_pub = node.create_publisher(String, T.heartbeat, 10)
        self.action = ActionClient(node, Control, T.action)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.marker_pub = node.create_publisher(MarkerArray, T.markers, latched) if P["markers"] else None
        self.image_pub = (node.create_publisher(Image, T.display, latched)
                          if display_mode(P["display"]) != "off" else None)
        self.guard_timer = None

    # clock and logger
    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def stamp(self) -> tuple[int, int]:
        t = self.node.get_clock().now().to_msg()
        return int(t.sec), int(t.nanosec)

    def log_info(self, text: str) -> None:
        self.node.get_logger().info(text)

    def log_warn(self, text: str) -> None:
        self.node.get_logger().warn(text)

    def log_error(self, text: str) -> None:
        self.node.get_logger().error(text)

    # publishers
    def publish_motor(self, motor: Motor) -> None:
        self.motor_pub.publish(RosMotor(right=float(motor.right), left=float(motor.left)))

    def publish_wheels(self, motor: Motor) -> None:
        self.wheels_pub.publish(RosMotor(right=float(motor.right), left=float(motor.left)))

    def publish_reference(self, ref) -> None:
        self.ref_pub.publish(GeoPose2D(x=float(ref.x), y=float(ref.y), theta=float(ref.theta)))

    def publish_heartbeat(self, text: str) -> None:
        self.heartbeat_pub.publish(String(data=text))

    def publish_markers(self, markers: list[dict]) -> None:
        if self.marker_pub is None:
            return
        arr = MarkerArray()
        arr.markers = [fill_marker(Marker(), d) for d in markers]
        self.marker_pub.publish(arr)

    def publish_image(self, fields: dict, frame_id: str) -> None:
        if self.image_pub is None:
            return
        msg = Image()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = frame_id
        msg.height, msg.width, msg.encoding = fields["height"], fields["width"], fields["encoding"]
        msg.is_bigendian, msg.step, msg.data = fields["is_bigendian"], fields["step"], fields["data"]
        self.image_pub.publish(msg)

    # the Control action
    def goal_server_ready(self) -> bool:
        return self.action.server_is_ready()

    def send_goal_async(self, goal, done) -> None:
        msg = Control.Goal()
        msg.path = [SycaPose2D(x=float(p.x), y=float(p.y), theta=float(p.theta)) for p in goal.path]
        msg.timestamps = [float(t) for t in goal.timestamps]

        def response(fut) -> None:
            handle = fut.result()
            done(handle if handle is not None and handle.accepted else None)

        self.action.send_goal_async(msg).add_done_callback(response)

    def goal_result_async(self, handle, done) -> None:
        def result(fut) -> None:
            res = fut.result()
            done(bool(res is not None and res.result.success))

        handle.get_result_async().add_done_callback(result)

    def cancel_goal_async(self, handle, done) -> None:
        def response(fut) -> None:
            res = fut.result()
            done(bool(res is not None and len(res.goals_canceling) > 0))

        handle.cancel_goal_async().add_done_callback(response)

    # the guard timer: runs once a stop is enforced; 100 Hz of idle callbacks cost
    def start_guard_timer(self) -> None:
        if self.guard_timer is not None and self.guard_timer.is_canceled():
            self.guard_timer.reset()


class RolloutNode(Node):
    """The ``cirl_rollout`` node: parameters, an :class:`RclpyPort`, a
    :class:`~cirl_rl_robot.node_logic.PolicyNodeCore`, and the subscriptions and timers that feed it."""

    def __init__(self):
        super().__init__(ROLLOUT_NODE)
        for name, default in PARAMETERS.items():  # display:=off arrives as a boolean: typed on read
            self.declare_parameter(name, default, ParameterDescriptor(dynamic_typing=name == "display"))
        P = {name: self.get_parameter(name).value for name in PARAMETERS}
        self.port = RclpyPort(self, P)
        self.core = core = PolicyNodeCore(P, self.port)
        self.agent = core.agent
        self.finished_future: Future | None = None  # main() sets it; completed once the episode and guard end
        T = self.topics = core.topics
        self.create_subscription(RosPoseStamped, T.pose, self._on_pose, qos_profile_sensor_data)
        self.create_service(Trigger, T.stop_service, self._on_stop_service)
        self.create_subscription(String, T.stop_request, self._on_stop_topic, 10)
        self.create_subscription(String, STOP_ALL, self._on_stop_topic, 10)
        self.create_subscription(RosMotor, T.cmd_vel, self._on_motor, 50)  # the MPC's and ours
        self.create_subscription(String, T.watchdog, lambda msg: core.on_watchdog(msg.data), 10)
        self.create_timer(1.0 / float(P["heartbeat_hz"]), self._alive)
        self.timer = self.create_timer(1.0 / float(P["rate_hz"]), core.on_tick)
        self.port.guard_timer = self.create_timer(1.0 / float(P["stop_guard_hz"]), core.on_guard)
        self.port.guard_timer.cancel()  # started by core.on_alive while a stop is enforced
        if core.watcher is not None:
            self.create_timer(float(P["watch_period"]), core.on_watch)
        core.begin()

    def _on_pose(self, msg) -> None:
        self.core.on_pose(pose_from_ros(msg))

    def _on_motor(self, msg) -> None:
        self.core.on_motor(Motor(float(msg.right), float(msg.left)))

    def _on_stop_topic(self, msg) -> None:
        self.core.on_stop_request(msg.data)

    def _on_stop_service(self, request, response):
        response.success, response.message = self.core.on_stop_service()
        return response

    def _alive(self) -> None:
        fut = self.finished_future
        if self.core.on_alive() and fut is not None and not fut.done():
            fut.set_result(True)

    def halt_now(self, why: str) -> None:
        self.core.halt_now(why)

    def shutdown(self, why: str) -> None:
        self.core.shutdown(why)


def main(args=None) -> int:
    """Entry point of ``ros2 run cirl_rl_robot rollout`` (and of the launch file)."""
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
        # one future that _alive completes (rclpy.spin_once per loop rebuilt the wait set and a timer every 10 ms,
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
        print(f"{ROLLOUT_NODE}: {type(e).__name__}: {e}")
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
