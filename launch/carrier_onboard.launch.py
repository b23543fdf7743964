"""One carrier's on-robot nodes: frontier_value_source and passenger_release in its namespace,
and with carrier_planner:=true its own planner (decentralized or hybrid, docs/decentralized.md).

    ros2 launch marsupial_deploy_ros carrier_onboard.launch.py carrier:=r1
    ros2 launch marsupial_deploy_ros carrier_onboard.launch.py carrier:=r2 params_file:=/path/to/r2.yaml \\
        points:=/r2/ouster/points
    ros2 launch marsupial_deploy_ros carrier_onboard.launch.py carrier:=r3 carrier_planner:=true

Run one per carrier next to the planner (marsupial_deploy.launch.py or your own); the carrier's
relative topics (<carrier>/decision_point, <carrier>/deploy_command) connect them. `points`
remaps the source's lidar/points input. Topics, parameters and the frontier rule:
docs/on_robot.md. With carrier_planner:=true the carrier's carrier_planner writes its
deploy_command (the params file's carrier_planner section describes the mission; a central
planner, if any, publishes on <carrier>/central_command: hybrid mode with command_deadline > 0).
"""

from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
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
        DeclareLaunchArgument(
            "carrier_planner",
            default_value="false",
            choices=["true", "false"],
            description="run the carrier's own planner (dec_rollout; hybrid with command_deadline > 0)",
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
    planner = Node(
        package=PACKAGE,
        executable="carrier_planner",
        name="carrier_planner",
        namespace=carrier,
        parameters=[params, {"use_sim_time": use_sim_time}],
        condition=IfCondition(LaunchConfiguration("carrier_planner")),
        output="screen",
    )
    return LaunchDescription([*arguments, source, release, planner])
