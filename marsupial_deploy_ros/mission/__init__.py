"""ROS-free mission bookkeeping for the deploy_planner node.

`config` turns the node's parameters into a validated `PlannerConfig`; `coordinator` aggregates
decision points per stage, rejects bad ones with a `Report`, handles carrier timeouts and rejoins,
decides each stage with `planning.evaluation.decide_stage` and returns idempotent commands;
`journal` is the append-only, fsync'd record of published commands that a restarted planner
recovers from. Nothing here imports rclpy.
"""
