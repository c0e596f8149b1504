"""The rclpy node: a thin adapter between ROS 2 Jazzy and :class:`~cirl_rl_robot.rollout.RolloutAgent`.

Needs ROS 2 Jazzy (rclpy, geometry_msgs, sensor_msgs, std_msgs, std_srvs) and the lab's
``sycabot_interfaces`` package. The node is three modules: ``node_config.py`` (the parameters),
``node_logic.py`` (:class:`~cirl_rl_robot.node_logic.PolicyNodeCore`, everything the node decides, tested
without ROS through a fake port) and ``ros_node.py`` (:class:`~cirl_rl_robot.ros_node.RolloutNode`, the
rclpy ``Node`` that wires the core to publishers, subscriptions and timers). This module is the entry
point; it imports rclpy inside :func:`main` only, so importing it does nothing ROS-specific.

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

from .node_config import DISPLAY_MODES, EXECUTOR_STALL, PARAMETERS, display_mode
from .node_logic import pose_from_ros as _pose_from_ros  # noqa: F401  (the old private name)

__all__ = ["DISPLAY_MODES", "EXECUTOR_STALL", "PARAMETERS", "display_mode", "main"]


def main(args=None) -> int:
    """Entry point of ``ros2 run cirl_rl_robot rollout`` (and of the launch file): :func:`cirl_rl_robot.ros_node.main`."""
    from .ros_node import main as ros_main

    return ros_main(args)


if __name__ == "__main__":
    raise SystemExit(main())
