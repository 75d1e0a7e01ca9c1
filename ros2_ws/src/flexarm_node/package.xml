<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flexarm_node</name>
  <version>0.1.0</version>
  <description>The ground floor of every flexarm node (rclpy and message types only): parameters derived from a core's config dataclass or declared from a table, /diagnostics, managed (lifecycle) nodes, main(), the stop race, foreign-publisher checks, real-time scheduling, the safe-state console log.</description>
  <maintainer email="dev@flexarm.local">flexarm developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
