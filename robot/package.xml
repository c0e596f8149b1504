<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cirl_rl_robot</name>
  <version>0.1.0</version>
  <description>
    ROS 2 Jazzy overlay of cirl-rl: rolls learned gridworld policies out on the lab's Jetbots
    (SycaBots) through the MPC action or the wheel topic, with safety stops, trajectory
    harvesting and a projector display (thesis sections 3.3.8 and 3.4.10).
  </description>
  <maintainer email="cirl-rl@example.org">cirl-rl maintainers</maintainer>
  <license>MIT</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sycabot_interfaces</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rmw_fastrtps_cpp</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- torch, tensordict and cirl-rl itself come from pip (see docs/robot.md): no rosdep keys -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
