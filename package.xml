<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>marsupial_deploy_ros</name>
  <version>0.1.0</version>
  <description>Online deployment planning (SSAP, MCTS-SSAP, closed-loop) for marsupial robot teams: a centralized deploy_planner node, a rosbag2 decision-point replay node and a carrier simulator.</description>
  <maintainer email="maintainers@marsupial-deploy.org">marsupial_deploy_ros maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <!-- One key per third-party module the code imports (test/packaging/test_package_xml.py walks
       the imports). The python3-*-pip keys and python3-dask-distributed are not in rosdistro:
       rosdep/marsupial_deploy.yaml defines them (see docs/ros_interface.md). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>marsupial_deploy_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-dask-distributed</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-catkin-pkg-modules</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
