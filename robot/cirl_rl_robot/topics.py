"""The ROS 2 names of one SycaBot, in one place: the lab's (``robot/config/lab_interface.json``) and ours.

The rollout node, the watchdog, the bag writer, the raw-DDS links and the lab graph read them from
:func:`robot_topics` (and the node names below), so a rename is one edit; no other module of the package
spells a topic, service, action or node name. Runs on the Jetbot too (the watchdog): Python 3.6, no
dataclasses.
"""

__all__ = ["LAB_GRAPH_NODE", "ROLLOUT_NODE", "STOP_ALL", "WATCHDOG_NODE", "RobotTopics", "robot_topics"]

STOP_ALL = "/cirl_stop_all"  # std_msgs/String: every rollout node stops

# node names
ROLLOUT_NODE = "cirl_rollout"  # the rollout node (ros_node.py; the launch file names it the same)
WATCHDOG_NODE = "cirl_watchdog"  # the Jetbot-side watchdog (watchdog_node.py)
LAB_GRAPH_NODE = "lab_graph"  # the lab graph of the tests and dry runs (lab_graph.py)


class RobotTopics:
    """Topic, action and service names of robot ``W{robot_id}``."""

    def __init__(self, robot_id):
        self.robot_id = int(robot_id)
        self.name = "SycaBot_W{}".format(self.robot_id)  # the lab's name of the robot
        ns = "/" + self.name
        self.ns = ns
        # the lab's
        self.pose = "/mocap_node/" + self.name + "/pose"  # geometry_msgs/PoseStamped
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
        # the rollout node's namespace (the launch file's) and the topics only its bag has (bag.py)
        self.node_ns = "/cirl_W{}".format(self.robot_id)
        self.bag_goal = self.node_ns + "/goal"  # sycabot_interfaces/action/Control_Goal: every MPC goal sent
        self.bag_events = self.node_ns + "/events"  # std_msgs/String: safety events, JSON
        self.bag_meta = self.node_ns + "/meta"  # std_msgs/String: world fingerprint, JSON

    def __eq__(self, other):
        return isinstance(other, RobotTopics) and other.robot_id == self.robot_id

    def __hash__(self):
        return hash(("RobotTopics", self.robot_id))

    def __repr__(self):
        return "{}({})".format(type(self).__name__, self.robot_id)


def robot_topics(robot_id):
    return RobotTopics(robot_id)
