<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>avo_ismc</name>
  <version>0.1.0</version>
  <description>
    Robust position guidance and control of fully actuated multirotors among moving obstacles:
    3-D acceleration-velocity obstacles (AVO) guidance with a first-order velocity reference filter
    and an integral sliding mode velocity controller (Ricardo Jr and Santos), plus the original AVO
    proportional baseline, a 3-DOF plant simulator and an obstacle publisher.
  </description>
  <maintainer email="maintainers@avo-ismc.org">avo_ismc maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- reading any rosbag2 bag (analyze): a pip key of rosdep's python.yaml -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- pip only, no rosdep key (README): mcap (the recorder's MCAP writer), dask and
       distributed (campaigns) -->

  <test_depend>mcap-ros2-support</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
