"""ROS-free planning core: priors, SSAP thresholds, conflicts, planners, scenarios, evaluation.

Only numpy and scipy are imported here, never rclpy; files and YAML text are read by io.specs.
"""
