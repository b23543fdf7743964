"""One carrier's on-robot nodes: frontier_value_source and passenger_release in its namespace.

    ros2 launch marsupial_deploy_ros carrier_onboard.launch.py carrier:=r1
    ros2 launch marsupial_deploy_ros carrier_onboard.launch.py carrier:=r2 params_file:=/path/to/r2.yaml \\
        points:=/r2/ouster/points

Run one per carrier next to the planner (marsupial_deploy.launch.py or your own); the carrier's
relative topics (<carrier>/decision_point, <carrier>/deploy_command) connect them. `points`
remaps the source's lidar/points input. Topics, parameters and the frontier rule:
docs/on_robot.md.
"""

from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription

PACKAGE = "marsupial_deploy_ros"


def generate_launch_description() -> LaunchDescription:
    share = FindPackageShare(PACKAGE)
    carrier = LaunchConfiguration("carrier")
    params = LaunchConfiguration("params_file")
    use_sim_time = LaunchConfiguration("use_sim_time")
    arguments = [
        DeclareLaunchArgument("carrier", description="carrier id (its namespace)"),
        DeclareLaunchArgument(
            "params_file",
            default_value=PathJoinSubstitution([share, "config", "onboard.yaml"]),
            description="parameters of frontier_value_source and passenger_release",
        ),
        DeclareLaunchArgument(
            "points", default_value="lidar/points", description="the LiDAR's PointCloud2 topic"
        ),
        DeclareLaunchArgument(
            "use_sim_time", default_value="false", choices=["true", "false"], description="nodes on /clock"
        ),
    ]
    source = Node(
        package=PACKAGE,
        executable="frontier_value_source",
        name="frontier_value_source",
        namespace=carrier,
        parameters=[params, {"use_sim_time": use_sim_time}],
        remappings=[("lidar/points", LaunchConfiguration("points"))],
        output="screen",
    )
    release = Node(
        package=PACKAGE,
        executable="passenger_release",
        name="passenger_release",
        namespace=carrier,
        parameters=[params, {"use_sim_time": use_sim_time}],
        output="screen",
    )
    return LaunchDescription([*arguments, source, release])
