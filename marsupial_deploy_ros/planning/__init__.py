"""ROS-free planning core: priors, SSAP thresholds, conflicts, planners, scenarios, evaluation.

Only numpy and scipy (and PyYAML for scenario files) are imported here, never rclpy.
"""
