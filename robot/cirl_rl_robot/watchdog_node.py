"""ROS 2 node of the Jetbot-side watchdog (:mod:`cirl_rl_robot.watchdog`). Runs on the Jetbot, beside the motor node:

    ros2 run cirl_rl_robot watchdog --ros-args -p robot_id:=1

Topics (robot ``W{id}``): subscribes ``/SycaBot_W{id}/cirl_heartbeat`` (``std_msgs/String``),
``/SycaBot_W{id}/cirl_wheels`` and ``/SycaBot_W{id}/cmd_vel`` (``sycabot_interfaces/Motor``); publishes
``/SycaBot_W{id}/cmd_vel`` and its heartbeat ``/SycaBot_W{id}/cirl_watchdog`` (``std_msgs/String``).
Importing this module imports rclpy; the logic is in ``watchdog.py``. Python 3.6 (the Jetbot's Foxy).
"""

import rclpy
from rclpy.node import Node
from std_msgs.msg import String
from sycabot_interfaces.msg import Motor as RosMotor

from .topics import WATCHDOG_NODE, robot_topics
from .watchdog import WatchdogConfig, WheelWatchdog

__all__ = ["WatchdogNode", "main"]

PARAMETERS = {"robot_id": 1, "timeout": 0.25, "guard_hz": 100.0, "hold": 1.0, "heartbeat_hz": 10.0}


class WatchdogNode(Node):
    """:class:`~cirl_rl_robot.watchdog.WheelWatchdog` on rclpy topics and timers."""

    def __init__(self):
        super().__init__(WATCHDOG_NODE)
        for name, default in PARAMETERS.items():
            self.declare_parameter(name, default)
        P = {name: self.get_parameter(name).value for name in PARAMETERS}
        cfg = WatchdogConfig(timeout=float(P["timeout"]), guard_hz=float(P["guard_hz"]), hold=float(P["hold"]),
                             heartbeat_hz=float(P["heartbeat_hz"]))
        t = robot_topics(int(P["robot_id"]))
        self.motor_pub = self.create_publisher(RosMotor, t.cmd_vel, 10)
        self.beat_pub = self.create_publisher(String, t.watchdog, 10)
        self.dog = WheelWatchdog(self._send, cfg, log=self.get_logger().info)
        self.create_subscription(String, t.heartbeat, lambda m: self.dog.on_heartbeat(m.data, self._now()), 10)
        self.create_subscription(RosMotor, t.wheels, lambda m: self.dog.on_pc_wheels(m, self._now()), 10)
        self.create_subscription(RosMotor, t.cmd_vel, lambda m: self.dog.on_motor_observed(m, self._now()), 50)
        self.create_timer(1.0 / cfg.guard_hz, lambda: self.dog.tick(self._now()))
        self.create_timer(1.0 / cfg.heartbeat_hz, lambda: self.beat_pub.publish(String(data=self.dog.heartbeat())))
        self.get_logger().info("watchdog on {}: zero after {:g} s of silence from {}".format(t.cmd_vel, cfg.timeout,
                                                                                              t.heartbeat))

    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def _send(self, right, left):
        self.motor_pub.publish(RosMotor(right=float(right), left=float(left)))


def main(args=None):
    """Entry point of ``ros2 run cirl_rl_robot watchdog``."""
    rclpy.init(args=args)
    node = WatchdogNode()
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
