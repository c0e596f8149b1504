"""The ROS 2 names of one SycaBot, in one place: the lab's (``robot/config/lab_interface.json``) and ours.

The rollout node, the watchdog, the raw-DDS link, the bag writer and the lab-graph tests all read them from
:func:`robot_topics`, so a rename is one edit.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["STOP_ALL", "RobotTopics", "robot_topics"]

STOP_ALL = "/cirl_stop_all"  # std_msgs/String: every rollout node stops


@dataclass(frozen=True)
class RobotTopics:
    robot_id: int

    @property
    def ns(self) -> str:
        return f"/SycaBot_W{self.robot_id}"

    # the lab's
    @property
    def pose(self) -> str:  # geometry_msgs/PoseStamped, the motion capture
        return f"/mocap_node/SycaBot_W{self.robot_id}/pose"

    @property
    def cmd_vel(self) -> str:  # sycabot_interfaces/Motor, the motor node's input
        return f"{self.ns}/cmd_vel"

    @property
    def reference(self) -> str:  # geometry_msgs/Pose2D
        return f"{self.ns}/visualisation"

    @property
    def action(self) -> str:  # sycabot_interfaces/action/Control, the MPC
        return f"{self.ns}/MPC_start_control"

    # ours
    @property
    def wheels(self) -> str:  # sycabot_interfaces/Motor: the PC's wheel commands, relayed by the watchdog
        return f"{self.ns}/cirl_wheels"

    @property
    def heartbeat(self) -> str:  # std_msgs/String: the rollout node's "drive <session>" / "halt <session>"
        return f"{self.ns}/cirl_heartbeat"

    @property
    def watchdog(self) -> str:  # std_msgs/String: the watchdog's "<state> <session>"
        return f"{self.ns}/cirl_watchdog"

    @property
    def stop_service(self) -> str:  # std_srvs/Trigger
        return f"{self.ns}/cirl_stop"

    @property
    def stop_request(self) -> str:  # std_msgs/String
        return f"{self.ns}/cirl_stop_request"

    @property
    def markers(self) -> str:  # visualization_msgs/MarkerArray
        return f"{self.ns}/cirl_markers"

    @property
    def display(self) -> str:  # sensor_msgs/Image
        return f"{self.ns}/cirl_display"


def robot_topics(robot_id: int) -> RobotTopics:
    return RobotTopics(int(robot_id))
