"""SubT Alpha pipeline: survey scan -> voxel grid -> carrier paths -> simulated LiDAR bag ->
frontier counts -> DecisionPoint recordings, plus the thesis's SubT comparisons on them.

Modules: grid (scan I/O, voxel occupancy), paths (traversable floor, shortest paths), lidar
(vectorised ray casting), frontiers (knowledge map, frontier values), bags (raw PointCloud2 /
Odometry rosbag2), pipeline (the whole run), compare (chapter 3 and 4 tables, map figure).
"""
