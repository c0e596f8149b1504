"""The ROS 2 names of one SycaBot, in one place: the lab's (``robot/config/lab_interface.json``) and ours.

The rollout node, the watchdog, the bag writer and the lab graph read them from :func:`robot_topics`, so a
rename is one edit. Runs on the Jetbot too (the watchdog): Python 3.6, no dataclasses.
"""

__all__ = ["STOP_ALL", "RobotTopics", "robot_topics"]

STOP_ALL = "/cirl_stop_all"  # std_msgs/String: every rollout node stops


class RobotTopics:
    """Topic, action and service names of robot ``W{robot_id}``."""

    def __init__(self, robot_id):
        self.robot_id = int(robot_id)
        ns = "/SycaBot_W{}".format(self.robot_id)
        self.ns = ns
        # the lab's
        self.pose = "/mocap_node/SycaBot_W{}/pose".format(self.robot_id)  # geometry_msgs/PoseStamped
        self.cmd_vel = ns + "/cmd_vel"  # sycabot_interfaces/Motor, the motor node's input
        self.reference = ns + "/visualisation"  # geometry_msgs/Pose2D
        self.action = ns + "/MPC_start_control"  # sycabot_interfaces/action/Control, the MPC
        # ours
        self.wheels = ns + "/cirl_wheels"  # sycabot_interfaces/Motor: the PC's wheel commands, relayed by the watchdog
        self.heartbeat = ns + "/cirl_heartbeat"  # std_msgs/String: the rollout node's "drive|halt <session>"
        self.watchdog = ns + "/cirl_watchdog"  # std_msgs/String: the watchdog's "<state> <session>"
        self.stop_service = ns + "/cirl_stop"  # std_srvs/Trigger
        self.stop_request = ns + "/cirl_stop_request"  # std_msgs/String
        self.markers = ns + "/cirl_markers"  # visualization_msgs/MarkerArray
        self.display = ns + "/cirl_display"  # sensor_msgs/Image

    def __eq__(self, other):
        return isinstance(other, RobotTopics) and other.robot_id == self.robot_id

    def __repr__(self):
        return "RobotTopics({})".format(self.robot_id)


def robot_topics(robot_id):
    return RobotTopics(robot_id)
