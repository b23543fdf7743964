"""marsupial_deploy_ros: online deployment planning for marsupial robot teams.

`marsupial_deploy_ros.planning` is the ROS-free decision engine (priors, SSAP, conflicts,
planners, scenarios, evaluation). `marsupial_deploy_ros.mission` is the ROS-free mission
bookkeeping the planner node runs (stage aggregation, validation, journal). The modules at
this level are the thin rclpy nodes and the rosbag2 recording format.
"""

__version__ = "0.1.0"
