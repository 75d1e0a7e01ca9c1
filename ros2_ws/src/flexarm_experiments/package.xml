<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flexarm_experiments</name>
  <version>0.1.0</version>
  <description>Experiments on the whole rig in one process: the deployed loop (rig_loop), planner x controller evaluation, the paper's results reproduced, model-uncertainty sweeps.</description>
  <maintainer email="dev@flexarm.local">flexarm developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>flexarm_model</exec_depend>
  <exec_depend>flexarm_node</exec_depend>
  <exec_depend>flexarm_driver</exec_depend>
  <exec_depend>flexarm_sim</exec_depend>
  <exec_depend>flexarm_control</exec_depend>
  <exec_depend>flexarm_planner</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
