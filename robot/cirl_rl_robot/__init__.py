"""cirl_rl_robot: the ROS 2 overlay of cirl-rl for Jetbot rollouts (thesis §3.3.8, §3.4.10).

Pure-Python core (never imports rclpy): ``messages``, ``geometry``, ``safety``, ``controller``,
``recorder``, ``rollout``, ``continuous`` (``continuous_recorder``, ``continuous_sim``), ``sim``
(``sim_robot``, ``sim_lab``), ``harvest``, ``display``, ``policy``, and the rollout node's logic
``node_logic`` with its parameters ``node_config``; the raw-DDS transport ``dds`` (``dds_types``,
``dds_links``; needs the ``cyclonedds`` package); the rclpy node ``ros_node``, started by ``node``
(needs ROS 2 Jazzy and ``sycabot_interfaces``); the Jetbot-side watchdog ``watchdog`` / ``watchdog_node``
and the names in ``topics`` (Python 3.6, for the Jetbot's Foxy); ``lab_graph``, a lab graph on real ROS 2
for tests and dry runs. See ``docs/robot.md``.
"""

__version__ = "0.1.0"
