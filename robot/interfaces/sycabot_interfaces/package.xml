<?xml version="1.0"?>
<package format="3">
  <name>sycabot_interfaces</name>
  <version>0.0.1</version>
  <description>The lab's interfaces (Motor, Pose2D, the Control action), as the robot layer needs them</description>
  <maintainer email="cirl-rl@users.noreply.github.com">cirl-rl</maintainer>
  <license>Apache-2.0</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export><build_type>ament_cmake</build_type></export>
</package>
