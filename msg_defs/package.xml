<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>marsupial_deploy_msgs</name>
  <version>0.1.0</version>
  <description>Messages and services of marsupial_deploy_ros: DecisionPoint (a carrier's deployment opportunity), DeployCommand (the planner's decision), MissionStatus and CarrierStatus (the planner's latched mission state), FleetState (what a carrier tells its teammates) and GetThresholds (a carrier's SSAP thresholds).</description>
  <maintainer email="maintainers@marsupial-deploy.org">marsupial_deploy_ros maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
