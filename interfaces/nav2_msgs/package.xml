<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>nav2_msgs</name>
  <version>1.3.0</version>
  <description>
    nav2_msgs/msg/Particle and ParticleCloud only, verbatim from Nav2's Jazzy nav2_msgs (same type
    names and type hashes), so rclpy can publish AMCL's particle cloud where Nav2 is not installed.
  </description>
  <maintainer email="maintainers@rewag-ros.invalid">rewag_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>geometry_msgs</depend>
  <depend>std_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
